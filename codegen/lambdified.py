"""In-process numeric residuals over sampled signals (the "lambdified" route).

:func:`numeric_residuals` turns a :class:`~bgc.bondgraph.diagnosis.Diagnosis` into
numpy callables for ARRs, EARRs (exact and linear) and IEARRs (absolute time and
sliding window). Signals are sampled at a constant step ``dt``; arrays have one
row per sample.

The expressions are those of the code-generation IR (:func:`bgc.codegen.ir.diagnosis_kernels`:
the slot tables of the ARRs, EARRs and Psi differences, the IEARRs' kernels), lambdified at
the parameter values and evaluated by the runtime's functions (the table evaluator, the
window and absolute IEARR sums). Derivatives, integrals and J_L come from
:mod:`bgc.codegen.runtime` (the same code is copied into the generated residual modules): one
causal estimator everywhere, the model's ``detection.derivative`` (by default the backward
finite difference on the last ``order + 2`` samples, error O(dt²); or the causal
Savitzky-Golay estimator), applied to y and u for ARRs and to e_y for EARRs; cumulative
trapezoids; trapezoid-weighted sliding windows.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from bgc.bondgraph.diagnosis import Diagnosis
from bgc.codegen import runtime
from bgc.codegen.ir import SlotTable, diagnosis_kernels
from bgc.codegen.kernels import Kernel
from bgc.codegen.runtime import (
    backward_weights,
    causal_derivative,
    cumulative_integral,
    evaluation_function,
    sample_step,
    savitzky_golay_weights,
    threshold,
    window_integral,
)

#: A kernel of the IR made numeric: f(slots, params) -> (n, outputs), as the runtime takes it.
_Function = Callable[[Sequence[np.ndarray] | np.ndarray, object], np.ndarray]


def _expressions(k: Kernel) -> list[sympy.Expr]:
    """The outputs of a kernel with its common subexpressions substituted back."""
    values: dict[sympy.Symbol, sympy.Expr] = {}
    for symbol, value in (*k.hoisted, *k.shared):  # in dependency order
        values[symbol] = value.xreplace(values)
    return [e.xreplace(values) for e in k.outputs]


def _function(k: Kernel, numbers: Mapping[sympy.Symbol, sympy.Float]) -> _Function:
    """Lambdify a kernel at parameter values ``numbers`` (sympy numbers, built once by the
    caller, so that each call costs what its expressions cost); the slots are given as an
    (n, slots) array or a list of columns, as to the generated kernels."""
    lambdified = sympy.lambdify(k.slots, [e.xreplace(numbers) for e in _expressions(k)], "numpy")

    def function(slots: Sequence[np.ndarray] | np.ndarray, _: object) -> np.ndarray:
        columns = list(slots.T) if isinstance(slots, np.ndarray) else list(slots)
        n = slots.shape[0] if isinstance(slots, np.ndarray) else len(columns[0])
        rows = lambdified(*columns)
        return np.column_stack([np.broadcast_to(np.asarray(r, dtype=float), (n,)) for r in rows])

    return function


@dataclass(frozen=True)
class _Compiled:
    """A slot table of the IR made numeric."""

    function: _Function
    slots: tuple[tuple[str, str, int], ...]
    integrands: tuple[tuple[_Function, tuple[tuple[str, str, int], ...]], ...]
    #: the model's derivative estimator (``detection.derivative``)
    estimator: dict | None = None

    def __call__(self, t: np.ndarray, signals: Mapping[str, np.ndarray], dt: float) -> np.ndarray:
        return runtime._evaluate(
            self.function, self.slots, self.integrands, t, signals, dt, {}, self.estimator
        )


def _compile(
    table: SlotTable, numbers: Mapping[sympy.Symbol, sympy.Float], estimator: dict | None = None
) -> _Compiled:
    integrands = tuple((_compile(i, numbers).function, i.sources) for i in table.integrands)
    return _Compiled(_function(table.kernel, numbers), table.sources, integrands, estimator)


@dataclass(frozen=True)
class NumericResiduals:
    """numpy callables over sampled signals; see the module docstring for conventions.

    ``outputs``, ``inputs`` name the columns of ``y`` and ``u``; rows of every result
    follow ``arr_rows`` (ARRs) or ``rows`` (residual forms), by detector. A residual the
    diagnosis lacks is None, and its method raises ValueError.
    """

    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    arr_rows: tuple[str, ...]
    rows: tuple[str, ...]
    _arr: _Compiled | None
    _earr_exact: _Compiled | None
    _earr_linear: _Compiled | None
    _window: tuple[_Function, _Function] | None  # weights in (sigma, T), boundary in T
    #: weights, boundary, the kernels of the nonlinear terms, their integrands Psi(y) - Psi(y - e)
    _exact_window: tuple[_Function, _Function, _Function, _Compiled] | None
    _absolute: tuple[tuple[tuple[int, int, int, int], ...], np.ndarray] | None  # terms, values

    def _signals(
        self, y: np.ndarray, u: np.ndarray | None, e: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        y = np.atleast_2d(np.asarray(y, dtype=float).T).T
        if y.shape[1] != len(self.outputs):
            raise ValueError(
                f"y needs {len(self.outputs)} columns ({', '.join(self.outputs)}), "
                f"found {y.shape[1]}"
            )
        signals = {name: y[:, j] for j, name in enumerate(self.outputs)}
        if self.inputs:
            if u is None:
                raise ValueError(f"u needs {len(self.inputs)} columns ({', '.join(self.inputs)})")
            u = np.atleast_2d(np.asarray(u, dtype=float).T).T
            if u.shape != (len(y), len(self.inputs)):
                raise ValueError(f"u needs shape ({len(y)}, {len(self.inputs)}), found {u.shape}")
            signals.update({name: u[:, j] for j, name in enumerate(self.inputs)})
        if e is not None:
            e = np.atleast_2d(np.asarray(e, dtype=float).T).T
            if e.shape != y.shape:
                raise ValueError(f"e needs the shape of y {y.shape}, found {e.shape}")
            signals.update({f"e_{name}": e[:, j] for j, name in enumerate(self.outputs)})
        return signals

    def arrs(self, t: np.ndarray, y: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """ARR residuals (n, n_arrs) from sampled outputs and inputs."""
        if self._arr is None:
            raise ValueError("no ARRs for this model")
        t = np.asarray(t, dtype=float)
        return self._arr(t, self._signals(y, u), sample_step(t))

    def earrs(
        self,
        t: np.ndarray,
        e: np.ndarray,
        y: np.ndarray,
        u: np.ndarray | None = None,
        form: str = "linear",
    ) -> np.ndarray:
        """EARR residuals (n, n_rows): ``form`` "linear" (18) or "exact" (16)."""
        compiled = self._earr_linear if form == "linear" else self._earr_exact
        if compiled is None or form not in ("linear", "exact"):
            raise ValueError(f"no {form!r} EARR for this model")
        t = np.asarray(t, dtype=float)
        return compiled(t, self._signals(y, u, e), sample_step(t))

    def iearrs_absolute(self, t: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The paper's IEARRs (47), in time from the first sample (linear form)."""
        if self._absolute is None:
            raise ValueError("no IEARRs for this model")
        t = np.asarray(t, dtype=float)
        e = np.atleast_2d(np.asarray(e, dtype=float).T).T
        terms, coefficients = self._absolute
        return runtime._absolute_iearr(t, sample_step(t), e, terms, coefficients, len(self.rows))

    def iearrs_window(
        self,
        t: np.ndarray,
        e: np.ndarray,
        window: int,
        y: np.ndarray | None = None,
        u: np.ndarray | None = None,
        form: str = "linear",
    ) -> np.ndarray:
        """Sliding-window IEARRs over ``window`` samples (T = window·dt); NaN until full.

        ``form="exact"`` adds the window integral of the nonlinear term and uses M[0];
        it needs ``y`` (and ``u``).
        """
        t = np.asarray(t, dtype=float)
        dt = sample_step(t)
        e = np.atleast_2d(np.asarray(e, dtype=float).T).T
        rows = len(self.rows)
        if form == "linear":
            if self._window is None:
                raise ValueError("no IEARRs for this model")
            return runtime._window_iearr(e, window, dt, *self._window, {}, rows)
        if self._exact_window is None:
            raise ValueError("no exact IEARR for this model")
        if y is None:
            raise ValueError("the exact IEARR needs y")
        weights, boundary, kernels, difference = self._exact_window
        terms = difference(t, self._signals(y, u, e), dt)
        return runtime._window_iearr(e, window, dt, weights, boundary, {}, rows, (kernels, terms))


def numeric_residuals(
    diagnosis: Diagnosis, values: Mapping[str, float] | None = None
) -> NumericResiduals:
    """Numeric callables for a diagnosis, with parameter values (model defaults overridden).

    Raises
    ------
    ValueError
        For an unknown parameter name in ``values``.
    """
    model = diagnosis.arrs.model
    values_of = dict(model.parameter_values)
    names = {p.name for p in model.parameters}
    for name, value in (values or {}).items():
        if name not in names:
            raise ValueError(f"unknown parameter {name!r}")
        values_of[model.symbols[name]] = float(value)
    numbers = {s: sympy.Float(v) for s, v in values_of.items()}  # once for every expression
    ir = diagnosis_kernels(diagnosis)  # the IR's kernels and tables, as generated code has them
    earrs, window, exact, absolute = ir.earrs, ir.window, ir.exact_window, ir.absolute
    detection = model.sections.detection
    estimator = None if detection is None else dict(detection.derivative)

    def f(k: Kernel) -> _Function:
        return _function(k, numbers)

    return NumericResiduals(
        outputs=tuple(y.func.__name__ for y in diagnosis.arrs.outputs),
        inputs=tuple(u.func.__name__ for u in diagnosis.arrs.inputs),
        arr_rows=tuple(a.detector for a in diagnosis.arrs.arrs),
        rows=diagnosis.form.rows,
        _arr=None if ir.arrs is None else _compile(ir.arrs, numbers, estimator),
        _earr_exact=None if earrs is None else _compile(earrs.exact, numbers, estimator),
        _earr_linear=None if earrs is None else _compile(earrs.linear, numbers, estimator),
        _window=None if window is None else (f(window.weights), f(window.boundary)),
        _exact_window=(
            None
            if exact is None
            else (
                f(exact.weights),
                f(exact.boundary),
                f(exact.kernels),
                _compile(exact.psi_difference, numbers, estimator),
            )
        ),
        _absolute=(
            None
            if absolute is None
            else (absolute.terms, f(absolute.coefficients)(np.zeros((1, 0)), {})[0])
        ),
    )


__all__ = [
    "NumericResiduals",
    "backward_weights",
    "causal_derivative",
    "cumulative_integral",
    "evaluation_function",
    "numeric_residuals",
    "savitzky_golay_weights",
    "threshold",
    "window_integral",
]
