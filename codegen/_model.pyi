"""The names the model's part of a generated ``<name>_residuals.py`` defines.

:mod:`bgc.codegen.runtime` reads them when its functions are called; this stub declares them
for the type checker (the printer, :mod:`bgc.codegen.python_module`, writes their values).
"""

from collections.abc import Callable
from typing import Any

import numpy

Rows = tuple[tuple[float, ...], ...]
Slots = tuple[tuple[str, str, int], ...]
Integrands = tuple[tuple[Callable[..., numpy.ndarray], Slots], ...]
Point = Callable[..., tuple[Any, ...]]

MODEL: str
DIGEST: str
STATES: tuple[str, ...]
INPUTS: tuple[str, ...]
OUTPUTS: tuple[str, ...]
ARR_ROWS: tuple[str, ...]
#: per ARR: how its adaptive threshold bounds ("exact", "interval" or "none")
ARR_METHODS: tuple[str, ...]
ROWS: tuple[str, ...]
SIGNAL_INPUTS: tuple[str, ...]
PARAMETERS: dict[str, float]
UNITS: dict[str, str]
SLOT_UNITS: dict[str, dict[str, str]]
OBSERVER_GAIN: Rows | None
OBSERVER_P: Rows | None
OBSERVER_BETA: float | None
GAIN_PARAMETERS: dict[str, float] | None
GAIN_DIGEST: str | None
WINDOW_DEGREE: int
EXACT_WINDOW_DEGREE: int
DETECTION: dict[str, Any]
REGION: dict[str, Any] | None
#: whether the plant's phi reads a state (else the observer's forcing does not read x_hat)
PHI_READS_STATE: bool
#: what the module offers: "arrs", "earrs", "detector", "iearrs_window",
#: "iearrs_window_exact", "detector_window_exact", "iearrs_absolute", "arr_thresholds"
FEATURES: tuple[str, ...]
_LINEAR_INDEX: tuple[tuple[str, int, int], ...]
_ABSOLUTE_TERMS: tuple[tuple[int, int, int, int], ...]

# kernels: S an (n, slots) array or a list of slot columns, P the parameters -> (n, outputs)
def _state_derivative(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _outputs(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _linear_part(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _arrs(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _arr_thresholds(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _earr_exact(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _earr_linear(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _psi_difference(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _window_weights(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _window_boundary(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _window_poly(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _exact_window_weights(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _exact_window_boundary(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _exact_window_poly(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _nonlinear_kernels(S: Any, P: dict[str, float]) -> numpy.ndarray: ...
def _absolute_coefficients(S: Any, P: dict[str, float]) -> numpy.ndarray: ...

_ARRS_SLOTS: Slots
_ARRS_INTEGRANDS: Integrands
_ARR_THRESHOLDS_SLOTS: Slots
_ARR_THRESHOLDS_INTEGRANDS: Integrands
_EARR_EXACT_SLOTS: Slots
_EARR_EXACT_INTEGRANDS: Integrands
_EARR_LINEAR_SLOTS: Slots
_EARR_LINEAR_INTEGRANDS: Integrands
_PSI_DIFFERENCE_SLOTS: Slots
_PSI_DIFFERENCE_INTEGRANDS: Integrands

# the kernels at one sample, bound to the parameters (the streaming Detector's)
def _state_derivative_point(P: dict[str, float]) -> Point: ...
def _earr_exact_point(P: dict[str, float]) -> Point: ...
def _earr_linear_point(P: dict[str, float]) -> Point: ...
def _psi_difference_point(P: dict[str, float]) -> Point: ...
def _arrs_point(P: dict[str, float]) -> Point: ...
def _arr_thresholds_point(P: dict[str, float]) -> Point: ...
