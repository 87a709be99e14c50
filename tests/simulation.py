"""Simulating compiled plants to check ARRs numerically (an independent reference).

The plant's state equations (from integral causality) are integrated with scipy at
tight tolerances; outputs and their exact time derivatives come from the state
equations (Lie derivatives), so evaluating an ARR (from derivative causality) on
the trajectory checks two independent derivations against each other.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy
from scipy.integrate import solve_ivp

from bgc.bondgraph.arr import signal
from bgc.bondgraph.model import TIME
from bgc.bondgraph.plant import Plant


@dataclass(frozen=True)
class Trajectory:
    times: np.ndarray
    states: np.ndarray  # (n_states + n_integrals, n_times)
    symbols: tuple[sympy.Symbol, ...]
    outputs: Mapping[str, Sequence[sympy.Expr]]  # output -> [h, h', h'', ...] in (t, x)
    integrals: Mapping[sympy.Expr, sympy.Symbol]  # Integral atom -> its state symbol
    inputs: Mapping[str, sympy.Expr]

    def sampled(self, names: Sequence[str]) -> np.ndarray:
        """The outputs ``names`` at every sample, one column each."""
        columns = sympy.lambdify((TIME, self.symbols), [self.outputs[n][0] for n in names], "numpy")
        values = columns(self.times, self.states)
        return np.column_stack(
            [np.broadcast_to(np.asarray(v, float), self.times.shape) for v in values]
        )


def _input_values(plant: Plant, inputs: Mapping[str, sympy.Expr]) -> dict:
    eqs = plant.equations
    values = {eqs.model.symbols[u]: inputs[u] for u in eqs.model.inputs}
    for d in eqs.input_derivatives:
        values[d.symbol] = sympy.diff(inputs[d.input], TIME, d.order)
    return values


def simulate(
    plant: Plant,
    inputs: Mapping[str, sympy.Expr],
    t_end: float,
    order: int = 3,
    integrals: Sequence[sympy.Expr] = (),
    biases: Mapping[str, sympy.Expr] | None = None,
    samples: int = 41,
) -> Trajectory:
    """Integrate the plant from a zero state; prepare outputs and derivatives up to ``order``.

    ``integrals`` are Integral atoms of ARRs (in output and input functions of t): each
    is integrated along as an extra state from 0. ``biases`` adds a function of t to an
    output (a sensor fault).
    """
    eqs = plant.equations
    numbers = {s: sympy.Float(v) for s, v in eqs.model.parameter_values.items()}
    u_values = _input_values(plant, inputs)
    xs = eqs.state_symbols
    rates = [eqs.rates[x].xreplace(numbers).xreplace(u_values) for x in xs]
    outputs: dict[str, list[sympy.Expr]] = {}
    for name, h in eqs.outputs.items():
        h = h.xreplace(numbers).xreplace(u_values) + (biases or {}).get(name, 0)
        chain = [h]
        for _ in range(order):
            last = chain[-1]
            chain.append(
                sympy.diff(last, TIME)
                + sum(sympy.diff(last, x) * r for x, r in zip(xs, rates, strict=True))
            )
        outputs[name] = chain
    extra = {atom: sympy.Symbol(f"z{k}") for k, atom in enumerate(integrals)}
    extra_rates = [_to_state_space(atom.function, outputs, inputs, numbers) for atom in integrals]
    all_symbols = (*xs, *extra.values())
    rhs = sympy.lambdify((TIME, all_symbols), [*rates, *extra_rates], "numpy")
    times = np.linspace(0.0, t_end, samples)
    solution = solve_ivp(
        lambda t, y: np.asarray(rhs(t, y), dtype=float),
        (0.0, t_end),
        np.zeros(len(all_symbols)),
        method="DOP853",
        rtol=1e-12,
        atol=1e-13,
        t_eval=times,
    )
    assert solution.success, solution.message
    return Trajectory(times, solution.y, all_symbols, outputs, extra, dict(inputs))


def _to_state_space(expression: sympy.Expr, outputs, inputs, numbers) -> sympy.Expr:
    """An expression in y_j(t), u(t) and derivatives -> in (t, x), along the trajectory."""
    mapping = {}
    for d in expression.atoms(sympy.Derivative):
        name = d.expr.func.__name__
        if name in outputs:
            mapping[d] = outputs[name][d.derivative_count]
        else:
            mapping[d] = sympy.diff(inputs[name], TIME, d.derivative_count)
    for f in expression.atoms(sympy.Function):
        if isinstance(f, sympy.Derivative) or f.args != (TIME,):
            continue
        name = f.func.__name__
        if name in outputs:
            mapping[f] = outputs[name][0]
        elif name in inputs:
            mapping[f] = inputs[name]
    return expression.xreplace(mapping).xreplace(numbers)


def residual(
    expression: sympy.Expr, trajectory: Trajectory, numbers: Mapping
) -> tuple[np.ndarray, np.ndarray]:
    """(value, sum of the magnitudes of its terms) of an ARR along the trajectory."""
    expression = expression.xreplace(dict(trajectory.integrals))
    terms = [
        _to_state_space(term, trajectory.outputs, trajectory.inputs, numbers)
        for term in sympy.Add.make_args(expression)
    ]
    # every term at every sample at once (a constant term comes back as a scalar)
    function = sympy.lambdify((TIME, trajectory.symbols), terms, "numpy")
    times = trajectory.times
    stacked = np.vstack(
        [
            np.broadcast_to(np.asarray(value, dtype=float), times.shape)
            for value in function(times, trajectory.states)
        ]
    )
    return stacked.sum(axis=0), np.abs(stacked).sum(axis=0)


def derivative_order(expressions: Sequence[sympy.Expr]) -> int:
    """The highest order of a time derivative in the expressions (0 without any): the
    ``order`` that :func:`simulate` needs for :func:`residual` to evaluate them."""
    return max(
        (d.derivative_count for e in expressions for d in e.atoms(sympy.Derivative)), default=0
    )


__all__ = ["Trajectory", "derivative_order", "residual", "signal", "simulate"]
