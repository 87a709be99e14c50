"""In-process numeric residuals over sampled signals (the "lambdified" route).

:func:`numeric_residuals` turns a :class:`~bgc.bondgraph.diagnosis.Diagnosis` into
numpy callables for ARRs, EARRs (exact and linear) and IEARRs (absolute time and
sliding window). Signals are sampled at a constant step ``dt``; arrays have one
row per sample.

Derivatives, integrals and J_L come from :mod:`bgc.codegen.runtime` (the same code is copied
into the generated residual modules): one causal estimator everywhere, the backward finite
difference on the last ``order + 2`` samples (error O(dt²)), applied to y and u for ARRs and
to e_y for EARRs; cumulative trapezoids; trapezoid-weighted sliding windows.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.model import TIME
from bgc.bondgraph.residuals import SIGMA, WINDOW
from bgc.codegen.kernels import signal_atoms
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
    function: Callable[..., np.ndarray]
    slots: tuple[tuple[str, int], ...]  # (signal name, derivative order) per argument
    integrals: tuple[Callable[..., np.ndarray], ...]
    integral_slots: tuple[tuple[tuple[str, int], ...], ...]


def _compile(
    expressions: Sequence[sympy.Expr], numbers: Mapping[sympy.Symbol, sympy.Float]
) -> _Compiled:
    """Lambdify expressions in signals f(t) and their derivatives (and integrals of them).

    ``numbers`` maps the parameters to their values as sympy numbers; it is built once by the
    caller, so that each call costs what its expressions cost, whatever the number of
    parameters.
    """
    integrals = sorted(
        {i for e in expressions for i in e.atoms(sympy.Integral)}, key=sympy.default_sort_key
    )
    placeholders = {i: sympy.Symbol(f"_integral{k}") for k, i in enumerate(integrals)}
    expressions = [e.xreplace(placeholders).xreplace(numbers) for e in expressions]
    atoms: dict[tuple[str, int], sympy.Expr] = {}
    for e in expressions:
        atoms.update(signal_atoms(e))
    slots = tuple(sorted(atoms))
    symbols = [sympy.Symbol(f"_{name}_{k}") for name, k in slots]
    mapping = {atoms[s]: sym for s, sym in zip(slots, symbols, strict=True)}
    body = [e.xreplace(mapping) for e in expressions]
    function = sympy.lambdify([TIME, *symbols, *placeholders.values()], body, "numpy")
    integrands = []
    integrand_slots = []
    for integral in integrals:
        inner = integral.function.xreplace(numbers)
        inner_atoms = signal_atoms(inner)
        keys = tuple(sorted(inner_atoms))
        inner_symbols = [sympy.Symbol(f"_{n}_{k}") for n, k in keys]
        integrands.append(
            sympy.lambdify(
                [TIME, *inner_symbols],
                inner.xreplace(
                    {inner_atoms[k]: s for k, s in zip(keys, inner_symbols, strict=True)}
                ),
                "numpy",
            )
        )
        integrand_slots.append(keys)
    return _Compiled(function, slots, tuple(integrands), tuple(integrand_slots))


def _evaluate(
    compiled: _Compiled, t: np.ndarray, signals: Mapping[str, np.ndarray], dt: float
) -> np.ndarray:
    cache: dict[tuple[str, int], np.ndarray] = {}

    def slot(key: tuple[str, int]) -> np.ndarray:
        if key not in cache:
            samples = (key[0], 0)
            if samples not in cache:  # one contiguous copy of the column per signal
                cache[samples] = causal_derivative(np.ascontiguousarray(signals[key[0]]), dt, 0)
            cache[key] = causal_derivative(cache[samples], dt, key[1])
        return cache[key]

    integral_values = []
    for integrand, keys in zip(compiled.integrals, compiled.integral_slots, strict=True):
        values = np.broadcast_to(integrand(t, *(slot(k) for k in keys)), t.shape)
        integral_values.append(cumulative_integral(values, dt))
    rows = compiled.function(t, *(slot(k) for k in compiled.slots), *integral_values)
    return np.column_stack([np.broadcast_to(np.asarray(r, dtype=float), t.shape) for r in rows])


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
    _arr: _Compiled
    _earr_exact: _Compiled | None
    _earr_linear: _Compiled | None
    _absolute: tuple[tuple[tuple[int, float, int, int], ...], ...]
    _window: tuple[tuple[tuple[_Weight, _Weight], ...], ...]  # (boundary, weight) per output
    _exact_window: tuple[tuple[tuple[_Weight, _Weight], ...], ...]
    _nonlinear: tuple[tuple[_Weight, _Compiled], ...]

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
        t = np.asarray(t, dtype=float)
        return _evaluate(self._arr, t, self._signals(y, u), _step(t))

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
        return _evaluate(compiled, t, self._signals(y, u, e), _step(t))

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
        if form == "exact":
            if y is None:
                raise ValueError("the exact IEARR needs y")
            signals = self._signals(y, u, e)
            for i, (kernel, compiled) in enumerate(self._nonlinear):
                difference = _evaluate(compiled, t, signals, dt)[:, 0]
                out[:, i] += window_integral(difference, _on_grid(kernel, T, window, dt), dt)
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
    arr = _compile([a.expression for a in diagnosis.arrs.arrs], numbers)
    exact = linear = None
    absolute: list = []
    window: list = []
    exact_window: list = []
    nonlinear: list = []
    if diagnosis.earr is not None and diagnosis.iearr is not None:
        exact = _compile(diagnosis.earr.exact, numbers)
        linear = _compile(diagnosis.earr.linear, numbers)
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
        nonlinear = [
            (_weight(kernel.xreplace(numbers)), _compile([difference], numbers))
            for kernel, difference in zip(
                integral.kernels, diagnosis.earr.psi_difference, strict=True
            )
        ]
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
