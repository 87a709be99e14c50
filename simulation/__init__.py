"""Fault scenarios end to end: the plant simulated, the detectors run on its samples, the
residuals evaluated against thresholds, and the results written (``bgc simulate``).

:mod:`~bgc.simulation.signals` binds a scenario to the plant, :mod:`~bgc.simulation.plant`
integrates it, :mod:`~bgc.simulation.detect` runs the generated detectors and evaluates them,
:mod:`~bgc.simulation.study` chains these over a model's scenarios, and
:mod:`~bgc.simulation.output` and :mod:`~bgc.simulation.figures` write the files.
"""
