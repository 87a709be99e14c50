"""In-process numeric residuals over sampled signals (the "lambdified" route).

:func:`numeric_residuals` turns a :class:`~bgc.bondgraph.diagnosis.Diagnosis` into
numpy callables for ARRs, EARRs (exact and linear) and IEARRs (absolute time and
sliding window). Signals are sampled at a constant step ``dt``; arrays have one
row per sample.

The ARR, EARR and Psi-difference expressions are the slot tables of the code-generation IR
(:func:`bgc.codegen.ir.diagnosis_tables`), lambdified at the parameter values and evaluated
by the runtime's table evaluator. Derivatives, integrals and J_L come from
:mod:`bgc.codegen.runtime` (the same code is copied into the generated residual modules): one
causal estimator everywhere, the backward finite difference on the last ``order + 2`` samples
(error O(dt²)), applied to y and u for ARRs and to e_y for EARRs; cumulative trapezoids;
trapezoid-weighted sliding windows.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.residuals import SIGMA, WINDOW
from bgc.codegen import runtime
from bgc.codegen.ir import SlotTable, diagnosis_tables
from bgc.codegen.kernels import Kernel
from bgc.codegen.runtime import (
    backward_weights,
    causal_derivative,
    cumulative_integral,
    evaluation_function,
    sample_step,
    threshold,
    window_integral,
)


@dataclass(frozen=True)
class _Compiled:
    """A slot table of the IR made numeric: the kernel, its slots and its integrands, in the
    form the runtime's ``_evaluate`` takes."""

    function: Callable[..., np.ndarray]
    slots: tuple[tuple[str, str, int], ...]
    integrands: tuple[tuple[Callable[..., np.ndarray], tuple[tuple[str, str, int], ...]], ...]

    def __call__(self, t: np.ndarray, signals: Mapping[str, np.ndarray], dt: float) -> np.ndarray:
        return runtime._evaluate(self.function, self.slots, self.integrands, t, signals, dt, {})


def _expressions(k: Kernel) -> list[sympy.Expr]:
    """The outputs of a kernel with its common subexpressions substituted back."""
    values: dict[sympy.Symbol, sympy.Expr] = {}
    for symbol, value in (*k.hoisted, *k.shared):  # in dependency order
        values[symbol] = value.xreplace(values)
    return [e.xreplace(values) for e in k.outputs]


def _compile(table: SlotTable, numbers: Mapping[sympy.Symbol, sympy.Float]) -> _Compiled:
    """Lambdify a slot table at parameter values ``numbers`` (sympy numbers, built once by
    the caller, so that each call costs what its expressions cost)."""
    k = table.kernel
    body = [e.xreplace(numbers) for e in _expressions(k)]
    lambdified = sympy.lambdify(k.slots, body, "numpy")

    def function(columns: Sequence[np.ndarray] | np.ndarray, _: object) -> np.ndarray:
        n = columns.shape[0] if isinstance(columns, np.ndarray) else len(columns[0])
        rows = lambdified(*(columns if not isinstance(columns, np.ndarray) else ()))
        return np.column_stack([np.broadcast_to(np.asarray(r, dtype=float), (n,)) for r in rows])

    integrands = tuple((_compile(i, numbers).function, i.sources) for i in table.integrands)
    return _Compiled(function, table.sources, integrands)


#: A window weight or boundary coefficient, compiled once: f(sigma, T) -> values.
_Weight = Callable[..., np.ndarray]


def _weight(expression: sympy.Expr) -> _Weight:
    return sympy.lambdify((SIGMA, WINDOW), expression, "numpy")


@dataclass(frozen=True)
class NumericResiduals:
    """numpy callables over sampled signals; see the module docstring for conventions.

    ``outputs``, ``inputs`` name the columns of ``y`` and ``u``; rows of every result
    follow ``arr_rows`` (ARRs) or ``rows`` (residual forms), by detector.
    """

    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    arr_rows: tuple[str, ...]
    rows: tuple[str, ...]
    _arr: _Compiled | None
    _earr_exact: _Compiled | None
    _earr_linear: _Compiled | None
    _absolute: tuple[tuple[tuple[int, float, int, int], ...], ...]
    _window: tuple[tuple[tuple[_Weight, _Weight], ...], ...]  # (boundary, weight) per output
    _exact_window: tuple[tuple[tuple[_Weight, _Weight], ...], ...]
    _nonlinear: tuple[_Weight, ...]  # the kernel of each row's nonlinear term
    _psi_difference: _Compiled | None  # Psi(y) - Psi(y - e), one column per row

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
        return self._arr(t, self._signals(y, u), _step(t))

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
        return compiled(t, self._signals(y, u, e), _step(t))

    def iearrs_absolute(self, t: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The paper's IEARRs (47), in time from the first sample (linear form)."""
        t = np.asarray(t, dtype=float)
        dt = _step(t)
        e = np.atleast_2d(np.asarray(e, dtype=float).T).T
        local = t - t[0]
        out = np.zeros((len(t), len(self._absolute)))
        for i, terms in enumerate(self._absolute):
            for output, coefficient, integrations, power in terms:
                values = local**power * e[:, output]
                for _ in range(integrations):
                    values = cumulative_integral(values, dt)
                out[:, i] += coefficient * values
        return out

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
        dt = _step(t)
        e = np.atleast_2d(np.asarray(e, dtype=float).T).T
        T = window * dt
        out = np.zeros((len(t), len(self.rows)))
        forms = self._window if form == "linear" else self._exact_window
        for i, per_output in enumerate(forms):
            for j, (boundary, weight) in enumerate(per_output):
                out[:, i] += window_integral(e[:, j], _on_grid(weight, T, window, dt), dt)
                out[:, i] += float(boundary(0.0, T)) * e[:, j]
            out[:window, i] = np.nan
        if form == "exact" and self._nonlinear:
            if y is None:
                raise ValueError("the exact IEARR needs y")
            if self._psi_difference is None:
                raise ValueError("no exact IEARR for this model")
            difference = self._psi_difference(t, self._signals(y, u, e), dt)
            for i, kernel in enumerate(self._nonlinear):
                grid = _on_grid(kernel, T, window, dt)
                out[:, i] += window_integral(difference[:, i], grid, dt)
        return out


def _on_grid(weight: _Weight, T: float, window: int, dt: float) -> np.ndarray:
    """A window weight (in sigma and T) at sigma = 0, dt, ..., window·dt."""
    sigma = np.arange(window + 1) * dt
    return np.broadcast_to(np.asarray(weight(sigma, T), dtype=float), sigma.shape).copy()


def _step(t: np.ndarray) -> float:
    return sample_step(t)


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

    def number(expression: sympy.Expr) -> float:
        return float(expression.xreplace(numbers))

    outputs = tuple(y.func.__name__ for y in diagnosis.arrs.outputs)
    inputs = tuple(u.func.__name__ for u in diagnosis.arrs.inputs)
    tables = diagnosis_tables(diagnosis)  # the IR's tables, as the generated code has them
    arr = None if tables.arrs is None else _compile(tables.arrs, numbers)
    exact = linear = difference = None
    if tables.earrs is not None:
        exact = _compile(tables.earrs.exact, numbers)
        linear = _compile(tables.earrs.linear, numbers)
    if tables.psi_difference is not None:
        difference = _compile(tables.psi_difference, numbers)
    absolute: list = []
    window: list = []
    exact_window: list = []
    nonlinear: list = []
    if diagnosis.earr is not None and diagnosis.iearr is not None:
        integral = diagnosis.iearr
        absolute = [
            tuple((x.output, number(x.coefficient), x.integrations, x.t_power) for x in terms)
            for terms in integral.absolute
        ]
        window = [
            tuple(
                (_weight(b.xreplace(numbers)), _weight(w.xreplace(numbers)))
                for b, w in zip(f.boundary, f.weights, strict=True)
            )
            for f in integral.window
        ]
        exact_window = [
            tuple(
                (_weight(b.xreplace(numbers)), _weight(w.xreplace(numbers)))
                for b, w in zip(f.boundary, f.weights, strict=True)
            )
            for f in integral.exact_window
        ]
        nonlinear = [_weight(kernel.xreplace(numbers)) for kernel in integral.kernels]
    return NumericResiduals(
        outputs,
        inputs,
        tuple(a.detector for a in diagnosis.arrs.arrs),
        diagnosis.form.rows,
        arr,
        exact,
        linear,
        tuple(absolute),
        tuple(window),
        tuple(exact_window),
        tuple(nonlinear),
        difference,
    )


__all__ = [
    "NumericResiduals",
    "backward_weights",
    "causal_derivative",
    "cumulative_integral",
    "evaluation_function",
    "numeric_residuals",
    "threshold",
    "window_integral",
]
