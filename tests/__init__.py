"""bgc test suite."""
