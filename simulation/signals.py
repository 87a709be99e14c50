"""A scenario bound to a compiled plant: its signals as numeric functions of time.

:func:`bind` checks what a scenario asks against the plant (the initial states' lengths,
input derivatives a file input cannot give, fault directions that depend on the state) and
returns a :class:`Bound` scenario: the plant inputs ``u(t)`` (the model's inputs, then the
input derivatives the equations read, differentiated symbolically for expression inputs),
the disturbance signals ``d(t)``, each fault event's ``f(t)`` with its constant directions
or its parameter, and the breakpoints where a signal jumps (where the integrator restarts).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy

from bgc.bondgraph.errors import ModelError, Problem
from bgc.bondgraph.model import TIME
from bgc.bondgraph.scenarios import FaultEvent, Scenario, Signal
from bgc.pipeline import Compiled

Function = Callable[[np.ndarray], np.ndarray]
#: The same at one instant: t (float) -> value (float); the integrator calls these.
Scalar = Callable[[float], float]


def _of_time(expression: sympy.Expr) -> Function:
    """``t`` (k,) -> values (k,) of an expression in t (parsed by the model's safe parser,
    so its tree holds only the allowed functions)."""
    compiled = sympy.lambdify(TIME, expression, "numpy")
    return lambda t: np.broadcast_to(np.asarray(compiled(t), dtype=float), np.shape(t)).copy()


def signal_function(signal: Signal, order: int = 0) -> Function:
    """The signal's ``order``-th time derivative as a function of ``t`` (k,) -> (k,)."""
    if signal.expression is not None:
        return _of_time(sympy.diff(signal.expression, TIME, order) if order else signal.expression)
    assert signal.times is not None and signal.values is not None and order == 0
    times, values = signal.times, signal.values
    if signal.interpolate == "linear":
        return lambda t: np.interp(t, times, values)
    # hold: the last sample at or before t (the first before the first sample)
    return lambda t: values[np.clip(np.searchsorted(times, t, side="right") - 1, 0, None)]


def scalar_function(signal: Signal, order: int = 0) -> Scalar:
    """:func:`signal_function` at one instant (no arrays: what the integrator calls)."""
    if signal.expression is not None:
        expression = sympy.diff(signal.expression, TIME, order) if order else signal.expression
        if not expression.free_symbols:
            value = float(expression)
            return lambda t: value
        compiled = sympy.lambdify(TIME, expression, "numpy")
        return lambda t: float(compiled(t))
    vector = signal_function(signal, order)
    return lambda t: float(vector(np.array([t]))[0])


def profile_at(event: FaultEvent) -> Scalar:
    """The fault signal ``f(t)`` of an event at one instant: zero before its start."""
    start, size = event.start, float(event.size or 0.0)
    if event.profile == "step":
        return lambda t: size if t >= start else 0.0
    if event.profile == "pulse":
        assert event.width is not None
        stop = start + event.width
        return lambda t: size if start <= t < stop else 0.0
    if event.profile == "ramp":
        assert event.end is not None
        span = event.end - start
        return lambda t: size * min(max((t - start) / span, 0.0), 1.0)
    if event.profile == "drift":
        rate = float(event.rate or 0.0)
        return lambda t: rate * (t - start) if t >= start else 0.0
    assert event.expression is not None
    compiled = sympy.lambdify(TIME, event.expression, "numpy")
    return lambda t: float(compiled(t)) if t >= start else 0.0


def profile(event: FaultEvent) -> Function:
    """:func:`profile_at` over the samples ``t`` (k,) -> (k,)."""
    if event.profile != "expression":
        return np.vectorize(profile_at(event), otypes=[float])
    assert event.expression is not None
    wave, start = _of_time(event.expression), event.start
    return lambda t: np.where(np.asarray(t) >= start, wave(np.asarray(t, dtype=float)), 0.0)


@dataclass(frozen=True)
class Injected:
    """One fault event as the simulation applies it: ``f(t)``, and either the constant
    directions in the state and output equations or the parameter it changes."""

    event: FaultEvent
    f: Function
    state: np.ndarray | None = None
    output: np.ndarray | None = None
    parameter: str | None = None
    #: ``f`` at one instant.
    f_at: Scalar | None = None

    @property
    def label(self) -> str:
        return f"{self.event.target}" if self.event.kind == "fault" else f"d{self.event.target}"


@dataclass(frozen=True)
class Bound:
    """A scenario bound to the plant."""

    scenario: Scenario
    #: t (k,) -> plant inputs (k, len(plant.inputs)).
    inputs: Function
    #: t (k,) -> the model's inputs (k, len(model.inputs)): what the residuals read.
    signal_inputs: Function
    #: The plant inputs and the disturbances at one instant, t -> list of floats.
    inputs_at: Callable[[float], list[float]]
    disturbances_at: Callable[[float], list[float]]
    #: Disturbance column names, t (k,) -> (k, columns), and the directions (n x m, p x m).
    disturbance_names: tuple[str, ...]
    disturbances: Function
    D1: np.ndarray
    D2: np.ndarray
    faults: tuple[Injected, ...]
    x0: np.ndarray
    x_hat0: np.ndarray
    breakpoints: tuple[float, ...]

    @property
    def times(self) -> np.ndarray:
        """The sample times: ``samples + 1`` of them, from 0 to the duration."""
        s = self.scenario
        return np.arange(s.samples + 1) * s.dt


def _columns(compiled: Compiled):
    """The fault and disturbance columns of the design sections (the observer's setup, with
    constant directions, or without any observer section: the setup alone)."""
    from bgc.synthesis.setup import observer_setup

    sections = compiled.model.sections
    if sections.faults is None and sections.disturbances is None:
        return (), ()
    result = compiled.observer if compiled.has("observer") else None
    setup = result.setup if result is not None and result.setup is not None else None
    if setup is None:
        setup = observer_setup(compiled.plant)
    # a parameter's uncertainty columns are design disturbances, not signals a run drives
    named = {c.name for c in setup.disturbances if c.kind != "uncertainty"}
    return setup.faults, tuple(c for c in setup.disturbances if c.name in named)


def bind(scenario: Scenario, compiled: Compiled) -> Bound:
    """Bind a scenario to the compiled plant.

    Raises
    ------
    ModelError
        What the scenario asks that the plant cannot give, every problem with its line.
    """
    plant, model = compiled.plant, compiled.model
    problems: list[Problem] = []
    where = f"scenario {scenario.name}"

    def add(line: int | None, at: str, message: str) -> None:
        problems.append(Problem(model.file, line, at, message))

    n, p = len(plant.states), len(plant.outputs)
    x0 = np.zeros(n)
    x_hat0 = np.zeros(n)
    for key, vector in (("x", scenario.x0), ("x_hat", scenario.x_hat0)):
        if vector is not None and len(vector) != n:
            states = ", ".join(map(str, plant.states))
            add(
                scenario.lines.get("initial", scenario.line),
                f"{where}: initial.{key}",
                f"expected {n} values, one per state ({states}), found {len(vector)}",
            )
        elif vector is not None:
            (x0 if key == "x" else x_hat0)[:] = vector
    zero = Signal("0", sympy.Integer(0))
    given = {name: scenario.inputs.get(name, zero) for name in model.inputs}
    derivatives = {d.symbol: d for d in plant.equations.input_derivatives}
    columns: list[Function] = []
    scalars: list[Scalar] = []
    for symbol in plant.inputs:
        if symbol in derivatives:
            d = derivatives[symbol]
            signal = given[d.input]
            if signal.expression is None:
                add(
                    signal.line,
                    f"{where}: inputs.{d.input}",
                    f"the equations need d^{d.order}{d.input}/dt^{d.order} (derivative "
                    f"causality), which samples of a file do not give: write {d.input} as an "
                    f"expression in t",
                )
                continue
            columns.append(signal_function(signal, d.order))
            scalars.append(scalar_function(signal, d.order))
        else:
            columns.append(signal_function(given[str(symbol)]))
            scalars.append(scalar_function(given[str(symbol)]))
    signal_columns = [signal_function(given[name]) for name in model.inputs]
    fault_columns, disturbance_columns = _columns(compiled)
    by_name = {c.name: c for c in fault_columns}
    injected = []
    for event in scenario.faults:
        f, f_at = profile(event), profile_at(event)
        if event.kind == "parameter":
            injected.append(Injected(event, f, parameter=event.target, f_at=f_at))
            continue
        column = by_name[event.target]
        if column.kind == "parameter" and column.target is not None:
            # a component fault acts where it physically does: the parameter changes
            injected.append(Injected(event, f, parameter=column.target, f_at=f_at))
        elif column.evaluated_at is not None:
            add(
                event.line,
                f"{where}: fault {event.target}",
                f"the direction of {event.target} depends on the state or inputs "
                f"({', '.join(map(str, column.direction))}); a simulation injects faults "
                f"with constant directions, parameters or matrix columns only",
            )
        else:
            state, output = np.array(column.state, float), np.array(column.output, float)
            injected.append(Injected(event, f, state, output, f_at=f_at))
    names = tuple(c.name for c in disturbance_columns)
    drivers = [
        signal_function(scenario.disturbances[name]) if name in scenario.disturbances else None
        for name in names
    ]
    driver_scalars = [
        scalar_function(scenario.disturbances[name])
        if name in scenario.disturbances
        else (lambda t: 0.0)
        for name in names
    ]
    if problems:
        raise ModelError(sorted(problems, key=lambda q: (q.line or 0, q.where)))
    D1 = np.array([c.state for c in disturbance_columns], float).reshape(-1, n).T
    D2 = np.array([c.output for c in disturbance_columns], float).reshape(-1, p).T
    breakpoints = {t for e in scenario.faults for t in e.breakpoints}
    for signal in (*scenario.inputs.values(), *scenario.disturbances.values()):
        breakpoints |= set(signal.breakpoints)
    inside = tuple(sorted(t for t in breakpoints if 0 < t < scenario.duration))
    return Bound(
        scenario,
        _stack(columns),
        _stack(signal_columns),
        lambda t: [f(t) for f in scalars],
        lambda t: [f(t) for f in driver_scalars],
        names,
        _stack([d if d is not None else _zero for d in drivers]),
        D1,
        D2,
        tuple(injected),
        x0,
        x_hat0,
        inside,
    )


def _zero(t: np.ndarray) -> np.ndarray:
    return np.zeros(np.shape(t))


def _stack(functions: list[Function]) -> Function:
    def stacked(t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if not functions:
            return np.zeros((len(t), 0))
        return np.column_stack([f(t) for f in functions])

    return stacked


def parameter_values(bound: Bound, base: Mapping[str, float], t: np.ndarray) -> dict[str, Any]:
    """The parameters at the times ``t``: the model's, with each component fault's change
    (an array over ``t`` for a parameter that changes)."""
    values: dict[str, Any] = dict(base)
    for fault in bound.faults:
        if fault.parameter is not None:
            values[fault.parameter] = values[fault.parameter] + fault.f(t)
    return values


def parameter_values_at(bound: Bound, base: Mapping[str, float], t: float) -> dict[str, float]:
    """:func:`parameter_values` at one instant."""
    values = dict(base)
    for fault in bound.faults:
        if fault.parameter is not None and fault.f_at is not None:
            values[fault.parameter] = values[fault.parameter] + fault.f_at(t)
    return values
