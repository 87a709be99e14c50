"""The true plant of a scenario, integrated and sampled.

The right-hand side is the generated module's state derivative (the nonlinear state
equations as compiled, with the parameters a component fault changes at each instant), plus
``D1 d(t)`` and the constant fault directions ``Q1 f(t)``; the outputs are the generated
module's, plus ``D2 d(t)`` and ``Q2 f(t)``. scipy's ``solve_ivp`` integrates it with an
adaptive step to the stated tolerances, restarted at every breakpoint of the scenario (pulse
edges, steps, ramp ends, held file samples), and its dense output is read at the samples.
Measurement noise is added afterwards (:func:`add_noise`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType

import numpy as np
from scipy.integrate import solve_ivp

from bgc.bondgraph.errors import NoSolutionError

from .signals import Bound, parameter_values, parameter_values_at

#: The integrator and its default relative tolerance.
METHOD = "LSODA"
RTOL = 1e-8
#: The default absolute tolerances: this fraction of ``rtol`` times each state's largest
#: magnitude, found by a first, loose pass (``PILOT_RTOL``, ``PILOT_ATOL``), and at least
#: ``ATOL_FLOOR``.
ATOL_FRACTION = 1e-3
PILOT_RTOL = 1e-5
PILOT_ATOL = 1e-12
ATOL_FLOOR = 1e-24


@dataclass(frozen=True, eq=False)
class PlantRun:
    """A sampled run of the true plant: times ``t`` (k,), states ``x`` (k, n), plant inputs
    ``u`` (k, m) and the model's inputs ``u_signal``, disturbances ``d``, each fault's
    ``f`` (k, faults) and the outputs ``y`` (k, p) before noise."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_signal: np.ndarray
    d: np.ndarray
    f: np.ndarray
    y: np.ndarray
    steps: int


def _right_hand_side(module: ModuleType, bound: Bound, params: Mapping[str, float] | None = None):
    """dx/dt at one instant, from the generated per-sample kernel (slots: the states, the
    plant inputs, then t), with the model's parameters or ``params`` in their place."""
    base = {**module._params(None), **(params or {})}
    additive = [
        (f.state, f.f_at) for f in bound.faults if f.state is not None and f.f_at is not None
    ]
    varying = any(f.parameter is not None for f in bound.faults)
    point = module._state_derivative_point(base)
    D1 = bound.D1

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        kernel = (
            module._state_derivative_point(parameter_values_at(bound, base, t))
            if varying
            else point
        )
        dx = np.array(kernel(*x, *bound.inputs_at(t), t), dtype=float)
        if D1.size:
            dx += D1 @ bound.disturbances_at(t)
        for state, f_at in additive:
            dx += state * f_at(t)
        return dx

    return rhs


def _integrate(rhs, bound: Bound, rtol: float, atol, method: str) -> tuple[np.ndarray, int]:
    """The states at every sample, integrating piece by piece between breakpoints."""
    t = bound.times
    edges = [0.0, *bound.breakpoints, bound.scenario.duration]
    x = np.empty((len(t), len(bound.x0)))
    state = bound.x0.astype(float)
    steps = 0
    for a, b in itertools.pairwise(edges):
        # the samples of [a, b), and the last one at the end of the run
        inside = (t >= a) & ((t <= b) if b == edges[-1] else (t < b))
        solution = solve_ivp(
            rhs, (a, b), state, method=method, rtol=rtol, atol=atol, dense_output=True
        )
        if not solution.success:
            raise NoSolutionError(
                f"scenario {bound.scenario.name}: the plant's integration failed between "
                f"t = {a:g} and {b:g} s ({method}): {solution.message}"
            )
        steps += len(solution.t) - 1
        if inside.any():
            x[inside] = solution.sol(t[inside]).T
        state = solution.y[:, -1]
    return x, steps


def state_tolerances(rhs, bound: Bound, rtol: float, method: str = METHOD) -> np.ndarray:
    """Absolute tolerances in each state's own scale: ``rtol`` times :data:`ATOL_FRACTION`
    of the state's largest magnitude over a first, loose pass; a state that stays near zero
    gets :data:`ATOL_FLOOR`."""
    pilot, _ = _integrate(rhs, bound, PILOT_RTOL, PILOT_ATOL, method)
    peaks = np.abs(pilot).max(axis=0)
    return np.maximum(rtol * ATOL_FRACTION * peaks, ATOL_FLOOR)


def simulate_plant(
    module: ModuleType,
    bound: Bound,
    rtol: float = RTOL,
    atol: float | np.ndarray | None = None,
    method: str = METHOD,
    params: Mapping[str, float] | None = None,
) -> PlantRun:
    """Integrate the scenario's plant and sample it at every ``dt``.

    Parameters
    ----------
    module : module
        The model's generated Python module.
    bound : Bound
        The scenario bound to the plant.
    rtol : float
        The integrator's relative tolerance.
    atol : float or ndarray, optional
        Its absolute tolerance in the states' units (one, or one per state); by default
        each state's own (:func:`state_tolerances`), so that a plant in SI units (charges
        of 1e-9 C beside angles of 1 rad) is integrated to ``rtol`` in every state.
    method : str
        A ``solve_ivp`` method.
    params : mapping of str to float, optional
        Parameter values of the true plant in place of the model's (a Monte-Carlo run's
        draw); the others keep the model's.

    Returns
    -------
    PlantRun

    Raises
    ------
    NoSolutionError
        When the integrator fails (a state that grows without bound, a stiff plant that
        an explicit method cannot follow), with the time and the solver's message.
    """
    t = bound.times
    rhs = _right_hand_side(module, bound, params)
    tolerance = state_tolerances(rhs, bound, rtol, method) if atol is None else atol
    x, steps = _integrate(rhs, bound, rtol, tolerance, method)
    u = bound.inputs(t)
    d = bound.disturbances(t)
    f = (
        np.column_stack([fault.f(t) for fault in bound.faults])
        if bound.faults
        else (np.zeros((len(t), 0)))
    )
    # the parameters a component fault changes, at every sample (arrays broadcast in the
    # generated kernels)
    values = parameter_values(bound, {**module._params(None), **(params or {})}, t)
    y = np.asarray(module._outputs(module._plant_slots(x, u, t), values), dtype=float)
    if bound.D2.size:
        y = y + d @ bound.D2.T
    for j, fault in enumerate(bound.faults):
        if fault.output is not None:
            y = y + np.outer(f[:, j], fault.output)
    return PlantRun(t, x, u, bound.signal_inputs(t), d, f, y, steps)


def add_noise(y: np.ndarray, std: np.ndarray, seed: int) -> np.ndarray:
    """``y`` plus Gaussian noise of standard deviation ``std`` (one per column), from a
    generator seeded with ``seed`` (the same seed, the same noise)."""
    if not np.any(std):
        return y
    rng = np.random.default_rng(seed)
    return y + rng.standard_normal(y.shape) * std
