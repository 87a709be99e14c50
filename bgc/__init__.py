"""bgc: a symbolic bond-graph compiler for model-based fault detection."""

__version__ = "0.1.0"
