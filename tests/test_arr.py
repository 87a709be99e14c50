"""ARRs by causality inversion, checked against the paper and against simulation.

References: the paper's (59)-(60) with ERRATA 6's sign, (19)/(64) with ERRATA 8,
Lemma 3's (47) and (65)-(67) with the corrected sign (K + m·g·h), hand-derived
IEARRs for order 3, and numerical simulation of every zoo model (healthy: every
ARR is zero; with a fault in one element: exactly the ARRs whose FSM entry is 1
become non-zero).
"""

from __future__ import annotations

import dataclasses
import textwrap

import numpy as np
import pytest
import sympy
from scipy.integrate import quad

from bgc.bondgraph.arr import ARRSet, derive_arrs, signal
from bgc.bondgraph.diagnosis import diagnose
from bgc.bondgraph.elements import Family
from bgc.bondgraph.errors import ModelError, NoSolutionError
from bgc.bondgraph.fsm import fault_signature
from bgc.bondgraph.loader import load_model_text
from bgc.bondgraph.model import TIME, Model
from bgc.bondgraph.residuals import (
    SIGMA,
    WINDOW,
    integral_terms,
    m3n,
    upsilon,
    window_form,
    window_kernel,
)

from .conftest import MODELS, driven_rl, plant_of, same
from .simulation import Trajectory, derivative_order, residual, simulate
from .test_errors import NONLINEAR_LOOP

t = TIME


@pytest.fixture(scope="module")
def manipulator_diagnosis(zoo):
    return diagnose(zoo["single_link_manipulator"].model)


def test_manipulator_arrs_are_the_paper_59_60_with_errata_6(manipulator_diagnosis):
    n = manipulator_diagnosis.arrs.model.symbols
    y1, y2, u = signal("y1"), signal("y2"), signal("u")
    Jm, Jl, B, K, k, m, g, h = (n[s] for s in ("Jm", "Jl", "B", "K", "k_tau", "m", "g", "h"))
    arr1 = Jm * y1.diff(t, 2) + B * y1.diff(t) + K * (y1 - y2) - k * u
    arr2 = Jl * y2.diff(t, 2) - K * (y1 - y2) + m * g * h * sympy.sin(y2)
    arrs = manipulator_diagnosis.arrs.arrs
    assert [a.detector for a in arrs] == ["y1", "y2"]
    assert same(arrs[0].expression, arr1) and same(arrs[1].expression, arr2)
    (offset,) = manipulator_diagnosis.arrs.offsets
    assert offset.element == "C_s" and offset.exact and same(offset.combination, y1 - y2)


def test_manipulator_residual_form_and_m3n(manipulator_diagnosis):
    form = manipulator_diagnosis.form
    n = manipulator_diagnosis.arrs.model.symbols
    Jm, Jl, B, K, k, m, g, h = (n[s] for s in ("Jm", "Jl", "B", "K", "k_tau", "m", "g", "h"))
    assert form.M[2] == sympy.Matrix([[Jm, 0], [0, Jl]])  # the paper's M1
    assert form.M[1] == sympy.Matrix([[B, 0], [0, 0]])  # M2
    assert form.M[0] == sympy.Matrix([[K, -K], [-K, K]])  # M3
    assert form.N[0] == sympy.Matrix([[-k], [0]]) and len(form.N) == 1  # N1 = N2 = 0
    assert form.Psi[0] == 0 and same(form.Psi[1], m * g * h * sympy.sin(signal("y2")))
    # (19) with Upsilon the Lipschitz bound of Psi (ERRATA 8, 6): K + m g h.
    assert manipulator_diagnosis.m3n == sympy.Matrix([[K, -K], [-K, K + m * g * h]])
    values = manipulator_diagnosis.arrs.model.parameter_values
    gamma = upsilon(form, values, "gamma", 3.6529)  # the paper's (64), sign corrected
    assert m3n(form, gamma)[1, 1] == K + sympy.Float(3.6529)
    uniform = upsilon(form, values, "uniform")  # (19): one bound on each row's own output
    assert [[round(v, 12) for v in row] for row in uniform.numeric] == [[0.3087, 0], [0, 0.3087]]
    with pytest.raises(ValueError, match="positive finite gamma"):
        upsilon(form, values, "gamma", float("nan"))


def test_upsilon_goes_to_the_row_that_depends_on_the_output():
    # Gravity moved onto the motor junction: sin(y2) enters ARR y1, so Upsilon[y1, y2] does.
    text = (
        (MODELS / "single_link_manipulator.yaml")
        .read_text()
        .replace("  - gravity -> link", "  - gravity -> motor")
    )
    diagnosis = diagnose(load_model_text(text))
    n = diagnosis.arrs.model.symbols
    assert diagnosis.form.Psi[1] == 0 and diagnosis.form.Psi[0] != 0
    weights = diagnosis.upsilon.matrix
    assert same(weights[0, 1], n["m"] * n["g"] * n["h"]) and weights[1, 1] == 0


def test_lemma_3_from_the_generic_procedure():
    # (47): ∬(2 M1 e - 2 M2 t e + M3 t² e) + ∫(-4 M1 t e + M2 t² e) + M1 t² e.
    M1, M2, M3 = sympy.symbols("M1 M2 M3")
    terms = integral_terms([sympy.Matrix([[M3]]), sympy.Matrix([[M2]]), sympy.Matrix([[M1]])], 0, 2)
    got = {(term.integrations, term.t_power): term.coefficient for term in terms}
    assert got == {
        (2, 0): 2 * M1,
        (2, 1): -2 * M2,
        (2, 2): M3,
        (1, 1): -4 * M1,
        (1, 2): M2,
        (0, 2): M1,
    }


def test_third_order_integral_form_by_hand():
    # n = 3, EARR = a e''' + b e'' + c e' + d e. s^-3 d³/ds³ of (s³E, s²E, sE, E) gives,
    # term by term (d^m/ds^m <-> (-t)^m, s^-p <-> p-fold integral):
    #   s³E: -t³e + 9∫t²e - 18∬te + 6∭e;  s²E: -∫t³e + 6∬t²e - 6∭te;
    #   sE: -∬t³e + 3∭t²e;                E: -∭t³e.
    a, b, c, d = sympy.symbols("a b c d")
    matrices = [sympy.Matrix([[x]]) for x in (d, c, b, a)]
    got = {
        (term.integrations, term.t_power): term.coefficient
        for term in integral_terms(matrices, 0, 3)
    }
    expected = {
        (0, 3): -a,
        (1, 2): 9 * a,
        (2, 1): -18 * a,
        (3, 0): 6 * a,
        (1, 3): -b,
        (2, 2): 6 * b,
        (3, 1): -6 * b,
        (2, 3): -c,
        (3, 2): 3 * c,
        (3, 3): -d,
    }
    assert set(got) == set(expected)
    assert all(same(got[key], expected[key]) for key in expected)


def test_manipulator_iearr_is_65_to_67_with_k_plus_mgh(manipulator_diagnosis):
    n = manipulator_diagnosis.arrs.model.symbols
    Jm, Jl, B, K, m, g, h = (n[s] for s in ("Jm", "Jl", "B", "K", "m", "g", "h"))
    absolute = manipulator_diagnosis.iearr.absolute
    row1 = {(x.output, x.integrations, x.t_power): x.coefficient for x in absolute[0]}
    row2 = {(x.output, x.integrations, x.t_power): x.coefficient for x in absolute[1]}
    # (66): ∬(2Jm e1 - 2B t e1 + K t² e1 - K t² e2) + ∫(-4 Jm t e1 + B t² e1) + Jm t² e1
    assert row1 == {
        (0, 2, 0): 2 * Jm,
        (0, 2, 1): -2 * B,
        (0, 2, 2): K,
        (1, 2, 2): -K,
        (0, 1, 1): -4 * Jm,
        (0, 1, 2): B,
        (0, 0, 2): Jm,
    }
    # (67) with K + m g h for K - gamma: ∬(2Jl e2 - K t² e1 + (K + mgh) t² e2)
    #   + ∫(-4 Jl t e2) + Jl t² e2
    assert set(row2) == {(1, 2, 0), (0, 2, 2), (1, 2, 2), (1, 1, 1), (1, 0, 2)}
    assert row2[(1, 2, 0)] == 2 * Jl and row2[(0, 2, 2)] == -K
    assert same(row2[(1, 2, 2)], K + m * g * h) and row2[(1, 1, 1)] == -4 * Jl
    assert row2[(1, 0, 2)] == Jl


def _check_absolute_identity(matrices, n):
    """IEARR(t) = ∫_0^t (-1)^n (t - τ)^(n-1)/(n-1)! τ^n EARR(τ) dτ, for a concrete e(t)."""
    tau = sympy.Symbol("tau")
    e = sympy.exp(-t / 3) * (1 + t) + t**2
    earr = sympy.Add(*(matrices[k][0, 0] * sympy.diff(e, t, k) for k in range(len(matrices))))
    kernel = (-1) ** n * (t - tau) ** (n - 1) / sympy.factorial(n - 1) * tau**n
    reference = sympy.integrate(kernel * earr.subs(t, tau), (tau, 0, t))
    total: sympy.Expr = sympy.Integer(0)
    for term in integral_terms(matrices, 0, n):
        integrand = t**term.t_power * e
        for _ in range(term.integrations):
            integrand = sympy.integrate(integrand.subs(t, tau), (tau, 0, t))
        total += term.coefficient * integrand
    for value in (0.3, 1.1, 2.7):
        assert abs(float((total - reference).subs(t, value))) < 1e-10


def test_absolute_iearr_equals_the_weighted_integral_of_the_earr():
    _check_absolute_identity([sympy.Matrix([[x]]) for x in (2, -1, 3)], 2)
    _check_absolute_identity([sympy.Matrix([[x]]) for x in (1, 2, sympy.Rational(1, 2), 4)], 3)


def _quad(integrand: sympy.Expr, s: sympy.Symbol, a: sympy.Expr, b: sympy.Expr) -> float:
    """The integral of a smooth function of ``s`` over [a, b] by adaptive Gauss-Kronrod
    quadrature (scipy), to about 1e-15 of the integrand's size."""
    value, error = quad(
        sympy.lambdify(s, integrand, "math"), float(a), float(b), epsabs=1e-15, epsrel=1e-14
    )
    assert error < 1e-13
    return value


def test_window_iearr_equals_the_kernel_integral_of_the_earr(manipulator_diagnosis):
    # ∫_{t-T}^t K(s - t + T) EARR(s) ds, EARR from concrete e1(s), e2(s); by parts gives
    # boundary·e(t) + ∫ weight·e ds. The integrals by quadrature (the expressions exact).
    s = sympy.Symbol("s")
    form = manipulator_diagnosis.form
    values = {
        k: sympy.Rational(str(v))
        for k, v in manipulator_diagnosis.arrs.model.parameter_values.items()
    }
    matrices = [m.xreplace(values) for m in (manipulator_diagnosis.m3n, *form.M[1:])]
    errors = [sympy.sin(2 * s) + s / 3, sympy.exp(-s) * s**2]
    T_value, t_value = sympy.Rational(7, 10), sympy.Rational(13, 10)
    for row in range(2):
        kernel = window_kernel(2).subs({SIGMA: s - t_value + T_value, WINDOW: T_value})
        earr = sum(
            matrices[k][row, j] * sympy.diff(errors[j], s, k) for k in range(3) for j in range(2)
        )
        reference = _quad(kernel * earr, s, t_value - T_value, t_value)
        window = window_form(matrices, row, 2)
        by_parts = 0.0
        for j in range(2):
            weight = window.weights[j].subs({SIGMA: s - t_value + T_value, WINDOW: T_value})
            by_parts += float(window.boundary[j].subs(WINDOW, T_value) * errors[j].subs(s, t_value))
            by_parts += _quad(weight * errors[j], s, t_value - T_value, t_value)
        assert abs(by_parts - reference) < 1e-12


def test_window_kernel_for_n_2_is_the_issue_kernel():
    s = sympy.Symbol("s")
    kernel = window_kernel(2).subs(SIGMA, s - t + WINDOW)
    assert same(kernel, (t - s) * (s - t + WINDOW) ** 2)


# --- simulation of every zoo model ---------------------------------------------------------

#: The exciting input of each zoo model's simulations (by input name): smooth, several
#: frequencies, so that every mode and every fault direction is excited.
INPUTS = {
    "u": sympy.sin(1.7 * t) + 0.5 * sympy.cos(0.6 * t),
    "V": 2 * sympy.sin(1.3 * t) + 1,
    "F": sympy.cos(2.1 * t),
    "Q": 1e-4 * (1 + 0.5 * sympy.sin(7 * t)),
    "Q1": 1e-4 * (1 + 0.5 * sympy.sin(0.05 * t)),
    "Q2": 5e-5 * (1 + sympy.cos(0.03 * t)),
}

ZOO = [
    "single_link_manipulator",
    "single_link_manipulator_voltage",
    "series_rlc",
    "dc_motor_gearbox",
    "resistive_ladder",
    "chain_5",
    "dc_motor_flexible_shaft",
    "hydraulic_cylinder",
    "three_tank",
]
HORIZON = {
    "resistive_ladder": 0.05,
    "series_rlc": 0.3,
    "hydraulic_cylinder": 0.25,
    "three_tank": 100.0,
}


def _evaluate(model: Model, arrs, faulty_model: Model | None = None, biases=None):
    return _simulated(model, arrs, faulty_model, biases)[0]


def _simulated(model: Model, arrs, faulty_model: Model | None = None, biases=None):
    """The residual of every ARR along a simulation of the (faulty) plant, and the run."""
    plant = plant_of(faulty_model or model)
    integrals = sorted(
        {i for a in arrs.arrs for i in a.expression.atoms(sympy.Integral)},
        key=sympy.default_sort_key,
    )
    trajectory = simulate(
        plant,
        {u: INPUTS[u] for u in model.inputs},
        HORIZON.get(model.name, 2.0),
        order=derivative_order([a.expression for a in arrs.arrs]),
        integrals=integrals,
        biases=biases,
    )
    numbers = {k: sympy.Float(v) for k, v in model.parameter_values.items()}
    residuals = {a.detector: residual(a.expression, trajectory, numbers) for a in arrs.arrs}
    return residuals, trajectory


@dataclasses.dataclass(frozen=True)
class _Healthy:
    """A zoo model, its ARRs, and their residuals along a simulated healthy run."""

    model: Model
    arrs: ARRSet
    residuals: dict
    trajectory: Trajectory


@pytest.fixture(scope="module")
def healthy(zoo):
    """The healthy run of a zoo model by name, simulated once for the tests of this module."""
    runs: dict[str, _Healthy] = {}

    def run(name: str) -> _Healthy:
        if name not in runs:
            model = zoo[name].model
            arrs = derive_arrs(model)
            runs[name] = _Healthy(model, arrs, *_simulated(model, arrs))
        return runs[name]

    return run


@pytest.mark.parametrize("name", ZOO)
def test_arrs_vanish_on_simulated_healthy_runs(name, healthy):
    arrs = healthy(name).arrs
    assert arrs.arrs, name
    for detector, (value, scale) in healthy(name).residuals.items():
        assert np.all(np.abs(value) <= 1e-9 * scale + 1e-12), (name, detector, value)


def _with_fault(
    model: Model, element_id: str, sizes: dict | None = None, factor: float = 1.25
) -> tuple[Model, dict]:
    """The model with one element changed: laws by ``factor``, moduli by 25 %, sources by 25 %
    plus a 20 % oscillation, sensors offset by 5-10 % of their healthy peak (``sizes``)."""
    element = model.by_id[element_id]
    attrs = dict(element.attrs)
    biases = {}
    if element.family in (Family.STORAGE, Family.RESISTOR):
        law = attrs["law"]
        coefficient = law.linear_coefficient
        attrs["law"] = dataclasses.replace(
            law,
            expression=factor * law.expression,
            linear_coefficient=None if coefficient is None else factor * coefficient,
        )
    elif element.family is Family.TWO_PORT:
        attrs["modulus"] = 1.25 * attrs["modulus"]
    elif element.family is Family.SOURCE:
        field = "effort" if element.type.name == "Se" else "flow"
        attrs[field] = attrs[field] * (1.25 + 0.2 * sympy.sin(2 * t))
    else:
        biases[element_id] = (sizes or {}).get(element_id, 1.0) * (0.05 + 0.05 * sympy.sin(3 * t))
    changed = dataclasses.replace(element, attrs=attrs)
    elements = tuple(changed if e.id == element_id else e for e in model.elements)
    return dataclasses.replace(model, elements=elements), biases


#: The zoo models whose fault runs take seconds each (one simulation per FSM column): their
#: fault signatures are checked by the sensitivity rule in test_fsm in every profile, by
#: simulation in the CI profile.
SLOW_FAULT_RUNS = {
    "hydraulic_cylinder",
    "dc_motor_flexible_shaft",
    "chain_5",
    "resistive_ladder",
    "dc_motor_gearbox",
}


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_FAULT_RUNS else n for n in ZOO],
)
def test_a_fault_shows_exactly_in_the_arrs_of_its_fsm_column(name, healthy):
    # A fault of each column (laws and moduli x 1.25, sources and sensors offset) makes
    # the ARRs marked 1 exceed ten times their healthy maximum and leaves the others
    # under twice it.
    run = healthy(name)
    model, arrs, trajectory = run.model, run.arrs, run.trajectory
    fsm = fault_signature(arrs)
    floor = {d: np.max(np.abs(value)) + 1e-15 for d, (value, _) in run.residuals.items()}
    peaks = np.abs(trajectory.sampled(list(trajectory.outputs))).max(axis=0)
    sizes = dict(zip(trajectory.outputs, map(float, peaks), strict=True))
    for j, element in enumerate(fsm.columns):
        faulty, biases = _with_fault(model, element, sizes)
        results = _evaluate(model, arrs, faulty, biases)
        for i, detector in enumerate(fsm.rows):
            peak = np.max(np.abs(results[detector][0]))
            if fsm.matrix[i][j]:
                assert peak > 10 * floor[detector], (name, element, detector, peak)
            else:
                assert peak < 2 * floor[detector], (name, element, detector, peak, floor[detector])


def test_dc_motor_friction_and_stiffness_faults_stay_in_their_arrs(healthy):
    # The issue's reproduction: b_m x 20 leaves ARR w_L at its healthy floor (and moves
    # ARR i_a), K_s x 0.6 leaves ARR i_a at its floor (and moves ARR w_L).
    run = healthy("dc_motor_flexible_shaft")
    model, arrs = run.model, run.arrs
    floor = {d: np.max(np.abs(v)) + 1e-15 for d, (v, _) in run.residuals.items()}
    for element, factor, quiet, loud in (("bm", 20, "w_L", "i_a"), ("Ks", 0.6, "i_a", "w_L")):
        faulty, _ = _with_fault(model, element, factor=factor)
        peaks = {d: np.max(np.abs(v)) for d, (v, _) in _evaluate(model, arrs, faulty).items()}
        assert peaks[quiet] < 2 * floor[quiet], (element, peaks, floor)
        assert peaks[loud] > 10 * floor[loud], (element, peaks, floor)


def test_manipulator_fsm(manipulator_diagnosis):
    fsm = manipulator_diagnosis.fsm
    table = {c: tuple(row[j] for row in fsm.matrix) for j, c in enumerate(fsm.columns)}
    assert fsm.rows == ("y1", "y2")
    assert table == {
        "amp": (1, 0),
        "motor_gy": (1, 0),
        "I_m": (1, 0),
        "R_m": (1, 0),
        "C_s": (1, 1),
        "I_l": (0, 1),
        "gravity": (0, 1),
        "y1": (1, 1),
        "y2": (1, 1),
    }
    assert all(fsm.detectable.values())
    assert fsm.isolable == {c: False for c in fsm.columns}  # two ARRs, three signatures


# --- unknowns, redundancy and form (8) -----------------------------------------------------

DISTURBED = """\
bgc: 1
name: disturbed
parameters: {m1: 1.0, m2: 2.0, b: 0.3, k: 4.0}
inputs: [F]
elements:
  push: {type: Se, effort: F}
  wind: {type: Se, effort: 0, known: false}
  j1: {type: "1"}
  mass1: {type: I, inertance: m1}
  damper: {type: R, resistance: b}
  n: {type: "0"}
  spring: {type: C, capacitance: 1/k}
  j2: {type: "1"}
  mass2: {type: I, inertance: m2}
  v1: {type: Df, measures: flow}
  v2: {type: Df, measures: flow}
  x2: {type: Df, measures: displacement}
bonds: [push -> j1, j1 -> mass1, j1 -> damper, j1 -> n, n -> spring, n -> j2, j2 -> mass2,
        wind -> j2, j1 -> v1, j2 -> v2, j2 -> x2]
"""


def test_unknown_source_is_eliminated_at_the_cost_of_redundancy():
    arrs = derive_arrs(load_model_text(DISTURBED))
    assert all(not a.expression.has(sympy.Function("wind", real=True)(t)) for a in arrs.arrs)
    assert "v2" in arrs.no_arr and "wind" in arrs.no_arr["v2"]
    assert {a.detector for a in arrs.arrs} == {"v1", "x2"}
    assert any("gives no ARR" in w and "v2" in w for w in arrs.warnings)
    x2 = next(a for a in arrs.arrs if a.detector == "x2")
    assert same(x2.expression, signal("x2").diff(t) - signal("v2"))  # static: x2' = v2


def test_model_without_detectors():
    text = textwrap.dedent("""\
    bgc: 1
    name: nothing_measured
    inputs: [V]
    elements:
      src: {type: Se, effort: V}
      j: {type: "1"}
      r: {type: R, resistance: 2}
    bonds: [src -> j, j -> r]
    """)
    model = load_model_text(text)
    with pytest.raises(ModelError) as info:
        derive_arrs(model)
    assert "no detectors" in str(info.value)
    assert diagnose(model) is None


def test_arr_that_is_not_of_form_8_is_reported():
    text = textwrap.dedent("""\
    bgc: 1
    name: cubic_damper
    parameters: {m: 1.0, c: 0.2}
    inputs: [F]
    elements:
      push: {type: Se, effort: F}
      j: {type: "1"}
      mass: {type: I, inertance: m}
      damper: {type: R, law: "e = c*f**3"}
      x: {type: Df, measures: displacement}
    bonds: [push -> j, j -> mass, j -> damper, j -> x]
    """)
    diagnosis = diagnose(load_model_text(text))
    assert "x" in diagnosis.form.not_of_form
    assert "Derivative(x(t), t)**3" in diagnosis.form.not_of_form["x"]
    assert any("not of the form (8)" in w for w in diagnosis.warnings)


def test_nonlinear_loop_of_the_inverted_causality_is_a_clear_error():
    text = NONLINEAR_LOOP.replace(
        "  cap: {type: C, capacitance: C}",
        "  cap: {type: C, capacitance: C}\n  vc: {type: De, measures: effort}",
    )
    text = text.replace("c -> cap]", "c -> cap, c -> vc]")
    with pytest.raises(NoSolutionError) as info:
        derive_arrs(load_model_text(text))
    message = str(info.value)
    assert "nonlinear" in message and all(e in message for e in ("r1", "r2", "r3"))
    assert "e[" not in message  # bond variables in words


def test_known_functions_of_time_are_the_known_part_of_the_residual_form():
    """A source sin(t) gives the term -sin(t) in the ARR (by hand: L y' + R y + b tanh(y) =
    sin(t)); it is a known function of time, so the row is of form (8) plus k(t), and the
    EARR does not contain it (it cancels like N u)."""
    text = driven_rl()
    model = load_model_text(text)
    diagnosis = diagnose(model)
    form = diagnosis.form
    R, L, b = (model.symbols[k] for k in ("R", "L", "b"))
    t, y = sympy.Symbol("t"), signal("y")
    assert form.rows == ("y",) and dict(form.not_of_form) == {}
    assert sympy.simplify(form.known[0] + sympy.sin(t)) == 0
    assert sympy.simplify(form.Psi[0] - b * sympy.tanh(y)) == 0
    recomposed = (
        form.M[0][0, 0] * y + form.M[1][0, 0] * sympy.Derivative(y, t) + form.Psi[0] + form.known[0]
    )
    assert sympy.simplify(recomposed - diagnosis.arrs.arrs[0].expression) == 0
    assert (
        sympy.simplify(
            recomposed - (L * sympy.Derivative(y, t) + R * y + b * sympy.tanh(y) - sympy.sin(t))
        )
        == 0
    )
    assert not any(e.has(sympy.sin) for e in diagnosis.earr.exact)  # k(t) cancelled
