"""The observer in any units: balanced coordinates, honest statuses, the least-norm gain and
the sampled-detector figure.

References: hand-written user-unit LMIs evaluated from the returned P and L (not through
bgc's block functions), a simulation of the error system, the exact congruence of a change of
the user's units (a linear plant rescaled by a known diagonal factor gives the same LMI, so
the same mu and verdict), and PBH on hand-built matrices.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import mpmath
import numpy as np
import pytest
import scipy.linalg

from bgc.bondgraph.errors import ModelError
from bgc.codegen import load_python, runtime
from bgc.codegen.c_loader import load_c
from bgc.synthesis import observer as obs
from bgc.synthesis.lmi import PlantData
from bgc.synthesis.lti import unobservable_modes
from bgc.synthesis.observer import CERTIFIED, SOLVER_FAILED, UNDETECTABLE, Design, design
from bgc.synthesis.scaling import balance
from bgc.synthesis.setup import observer_setup
from bgc.synthesis.stage import observer_stage

from .conftest import MODELS, compile_cli, compile_text, document, linear_plant, lmi_38, needs_cc
from .conftest import rc_circuit as rc

# --- models -------------------------------------------------------------------------------

#: A two-state plant: a chamber of compliance 7e-14 and leakage 1e11 driving a piston
#: through a transformer of modulus 1e-3 (both states measured).
TWO_STATE = """bgc: 1
name: two_state
parameters:
  Ch: {value: 7.0e-14}
  Rl: {value: 1.0e11}
  a: {value: 1.0e-3}
  m: {value: 2.0}
  b: {value: 50.0}
inputs: [Q]
elements:
  pump: {type: Sf, flow: Q}
  chamber: {type: "0"}
  fluid: {type: C, capacitance: Ch}
  leak: {type: R, resistance: Rl}
  p: {type: De, measures: effort}
  piston: {type: TF, modulus: a}
  rod: {type: "1"}
  mass: {type: I, inertance: m}
  friction: {type: R, resistance: b}
  v: {type: Df, measures: flow}
bonds: [pump -> chamber, chamber -> fluid, chamber -> leak, chamber -> p, chamber -> piston,
        piston -> rod, rod -> mass, rod -> friction, rod -> v]
observer: {}
"""

#: The zoo's hydraulic cylinder in SI units (C = diag(1.49e13, 0.2, 1), every state
#: measured), with an observer and a detection sample time.
HYDRAULIC = (
    (MODELS / "hydraulic_cylinder.yaml").read_text(encoding="utf-8")
    + """
observer: {form: structured}
detection: {dt: 1.0e-4}
"""
)


# --- independent references ---------------------------------------------------------------


def negative_definite_by_equilibration(matrix: np.ndarray) -> bool:
    """Negative definiteness of a badly scaled symmetric matrix: equilibrate it with its own
    diagonal (a congruence, ``D^-1/2 M D^-1/2``) and factor ``-M`` by Cholesky."""
    diagonal = np.abs(np.diag(matrix))
    if np.any(diagonal == 0):
        return False
    scale = 1 / np.sqrt(diagonal)
    try:
        np.linalg.cholesky(-(matrix * scale[:, None] * scale[None, :]))
    except np.linalg.LinAlgError:
        return False
    return True


def error_decays(data: PlantData, found: Design) -> bool:
    """The error system's flow ``e(t) = exp((A - L C) t) e0`` (scipy's expm, not bgc's)
    from the unit vectors, at times from the fastest mode's time constant to ``3/beta``,
    against the certified decay ``V(t) <= exp(-2 beta t) V(0)`` in the norm of P. (An ODE
    integrator would need 1e10 steps on the two-state plant's 2.7e9 rad/s oscillation.)"""
    a_cl, P, beta = data.A - found.L @ data.C, found.variables["P"], found.settings.beta
    fastest = float(np.abs(np.linalg.eigvals(a_cl)).max())
    for t in (1 / fastest, 10 / fastest, 1 / beta, 3 / beta):
        flow = scipy.linalg.expm(a_cl * t)
        for e0 in np.eye(data.n):
            e = flow @ e0
            if e @ P @ e > np.exp(-2 * beta * t) * (e0 @ P @ e0) * (1 + 1e-6):
                return False
    return True


# --- the RC circuit -----------------------------------------------------------------------


@pytest.mark.parametrize("form", ["dilated", "direct", "structured"])
def test_rc_circuit_in_si_units_certifies_every_form(form):
    """Was: dilated `infeasible` (a scaling failure reported as a proof), structured a
    TypeError on the empty G of a linear plant."""
    setup = observer_setup(compile_text(rc(observer=f"form: {form}")))
    found = design(setup.data, setup.settings)
    assert found.status == CERTIFIED, found.reason
    assert negative_definite_by_equilibration(lmi_38(setup.data, found))
    assert error_decays(setup.data, found)


@pytest.mark.parametrize("form", ["dilated", "direct", "structured"])
def test_rc_circuit_in_other_units_gives_the_same_mu_and_verdict(form):
    """Charge in microcoulombs, current in microamperes: Cv = 1e-6 F -> 1 uC/V, Rl = 1e3 V/A
    -> 1e-3 V/uA; the voltage and its disturbance keep their units. The state is multiplied
    by 1e6 and the user's LMI is congruent to the SI one, so mu is the same."""
    results = []
    for cv, rl in ((1e-6, 1e3), (1.0, 1e-3)):
        setup = observer_setup(compile_text(rc(cv, rl, f"form: {form}", disturbance=True)))
        found = design(setup.data, setup.settings)
        assert found.status == CERTIFIED, found.reason
        assert negative_definite_by_equilibration(lmi_38(setup.data, found))
        results.append(found)
    si, micro = results
    assert si.mu == pytest.approx(micro.mu, rel=1e-4, abs=1e-6)
    assert si.gamma == micro.gamma


# --- SI-versus-rescaled pairs over the zoo ------------------------------------------------


def rescaled(data: PlantData, factors: np.ndarray) -> PlantData:
    """The plant with its states in other units, ``x_new = S x``: what changing the units of
    the parameters does to the linear part (``A -> S A S^-1``, ``C -> C S^-1``, ``D1 -> S
    D1``, ``G -> S G``); ``H`` reads the rescaled states, so psi's bound in ``H x`` is divided
    by the factor of the state it reads."""
    s = np.asarray(factors, dtype=float)
    reads = [int(np.flatnonzero(row)[0]) for row in data.H]
    psi = data.psi_lipschitz / s[reads[0]] if reads else data.psi_lipschitz
    return replace(
        data,
        A=s[:, None] * data.A / s[None, :],
        C=data.C / s[None, :],
        D1=s[:, None] * data.D1,
        Q1=s[:, None] * data.Q1,
        G=s[:, None] * data.G,
        H=data.H,
        psi_lipschitz=psi,
        lipschitz=data.lipschitz,
    )


def _zoo_with_observers() -> list[str]:
    return sorted(p.stem for p in MODELS.glob("*.yaml") if "\nobserver:" in p.read_text())


def _factors(n: int, reads: list[int]) -> np.ndarray:
    """Deterministic, wide, not powers of two; the states psi reads share one factor (so that
    psi's bound in the new 2-norm is the old one divided by it)."""
    exponents = np.array([(-1) ** i * (3 + 2 * i) for i in range(n)], dtype=float)
    factors = 10.0**exponents * (1 + 0.37 * np.arange(n))
    if reads:
        factors[reads] = factors[reads[0]]
    return factors


@pytest.mark.parametrize("name", _zoo_with_observers())
def test_zoo_models_rescaled_give_the_same_mu_and_verdict(name):
    """A model's states in other units. The user's LMI is then an exact congruence of the
    original for every linear plant, and for the structured form with min-mu (its S-procedure
    multiplier absorbs the rescaling of psi's argument): compare mu and the verdict, never L.
    The full-state forms of a nonlinear plant are not compared: their Lipschitz condition in
    the 2-norm of the states and Lemma 2's identity weight depend on the units (docs)."""
    setup = observer_setup(compile_text((MODELS / f"{name}.yaml").read_text()))
    data = setup.data
    if not data.disturbances:  # a disturbance on the measurements, so that mu has a value
        data = replace(data, D1=np.zeros((data.n, 1)), D2=np.ones((data.outputs, 1)))
    # the states psi reads share one factor (so that psi's bound scales by it exactly)
    reads = sorted({int(j) for row in data.H for j in np.flatnonzero(row)})
    other = rescaled(data, _factors(data.n, reads))
    linear = data.G.shape[1] == 0
    forms = ("dilated", "direct", "structured") if linear else ("structured",)
    for form in forms:
        settings = replace(setup.settings, form=form, objective="min-mu")
        first, second = design(data, settings), design(other, settings)
        assert first.status == second.status, (form, first.reason, second.reason)
        if first.certified:
            assert first.mu == pytest.approx(second.mu, rel=1e-3)
            assert negative_definite_by_equilibration(
                lmi_38(other, second, structured=form == "structured")
            )


def test_rescaling_a_linear_zoo_plant_changes_nothing_but_units():
    """The RLC of the zoo with a disturbance on its measurement, states rescaled by 1e-9 and
    1e7: the same verdict and mu in every form (the zoo's linear models have no observer
    section, so one is built here)."""
    text = (MODELS / "series_rlc.yaml").read_text()
    setup = observer_setup(compile_text(text + "\nobserver: {}\n"))
    data = replace(setup.data, D2=np.ones((setup.data.outputs, 1)), D1=np.zeros((setup.data.n, 1)))
    factors = np.array([1e-9 * 3.0**i if i % 2 == 0 else 1e7 for i in range(data.n)])
    for form in ("dilated", "direct", "structured"):
        settings = replace(setup.settings, form=form)
        first, second = design(data, settings), design(rescaled(data, factors), settings)
        assert first.status == second.status == CERTIFIED, (first.reason, second.reason)
        assert first.mu == pytest.approx(second.mu, rel=1e-3)


# --- the two-state plant with 7e-14 and 1e11 ------------------------------------------------


@pytest.mark.parametrize("form", ["dilated", "direct", "structured"])
def test_two_state_plant_gives_an_honest_status_never_a_traceback(form, tmp_path: Path, capsys):
    """Was: numpy.linalg.LinAlgError (singular X) for dilated and structured, exit 1."""
    text = TWO_STATE.replace("observer: {}", f"observer: {{form: {form}}}")
    setup = observer_setup(compile_text(text))
    found = design(setup.data, setup.settings)
    if form in ("direct", "structured"):
        assert found.status == CERTIFIED, found.reason
        assert negative_definite_by_equilibration(lmi_38(setup.data, found))
        assert error_decays(setup.data, found)
    else:  # Clarabel: numerical trouble, said as such (cvxopt certifies it)
        assert found.status in (CERTIFIED, SOLVER_FAILED), found.reason
    out = compile_cli(tmp_path, text, status=0 if found.certified else 3)
    assert document(out)["observer"]["status"] == found.status
    assert "Traceback" not in capsys.readouterr().err


def test_dilated_two_state_plant_certifies_with_cvxopt():
    setup = observer_setup(compile_text(TWO_STATE))
    found = design(setup.data, replace(setup.settings, solver="cvxopt"))
    assert found.status == CERTIFIED, found.reason
    assert negative_definite_by_equilibration(lmi_38(setup.data, found))


def test_a_singular_gain_recovery_is_solver_failed_not_a_traceback():
    """The gain L = X^-T N from an X that is singular: a status with a reason."""
    setup = observer_setup(compile_text(TWO_STATE))
    scaled, scaling = balance(setup.data)
    context = obs._Context(setup.data, scaled, scaling, setup.settings, False)
    n, p = scaled.n, scaled.outputs
    values = obs.forms.Values(
        P=np.eye(n), gamma=0.0, eps=0.0, X=np.zeros((n, n)), N=np.ones((n, p))
    )
    found = obs._checked(context, values, dict(lipschitz=0.0, scaling=scaling))
    assert found.status == SOLVER_FAILED and "singular" in (found.reason or "")


# --- the hydraulic plant, every state measured --------------------------------------------


def test_pbh_has_a_scale():
    """A mode seen only through an output of gain 1e13 is seen: was `undetectable`."""
    a = np.array([[-0.1, 0.0], [0.0, -50.0]])
    c = np.array([[1.4e13, 0.0], [0.0, 1.0]])
    data = linear_plant(a, c)
    assert unobservable_modes(a, c)  # without a scale: the slow mode is "invisible"
    scaled, _ = balance(data)
    assert not unobservable_modes(scaled.A, scaled.C)
    assert design(data, obs.Settings(beta=0.05)).status == CERTIFIED
    # and a truly unseen mode is still found
    blind = replace(data, C=np.array([[0.0, 1.0]]), D2=np.zeros((1, 0)), Q2=np.zeros((1, 0)))
    assert design(blind, obs.Settings(beta=0.5)).status == UNDETECTABLE


def test_hydraulic_plant_in_si_units_certifies_and_warns_about_sampling():
    result = observer_stage(compile_text(HYDRAULIC))
    found, data = result.design, result.setup.data
    assert found is not None and found.status == CERTIFIED, found.reason
    assert negative_definite_by_equilibration(lmi_38(data, found, structured=True))
    assert error_decays(data, found)
    fastest = float(np.abs(np.linalg.eigvals(data.A - found.L @ data.C)).max())
    assert found.sampling["dt"] == 1e-4
    assert found.sampling["max_abs_eig_dt"] == pytest.approx(fastest * 1e-4, rel=1e-6)
    assert (fastest * 1e-4 > obs.SAMPLED_LIMIT) == any(
        "max|eig(A - L C)| * dt" in w for w in result.warnings
    )


#: The SI hydraulic cylinder's parameters (models/hydraulic_cylinder.yaml).
M_MASS, C_H, K_SPRING, F_C = 5.0, 6.7e-14, 1.0e4, 50.0


def _hand_certificate(gamma: float, beta: float) -> SimpleNamespace:
    """A certifying observer of the SI hydraulic cylinder written by hand (user's units).

    With ``P = s diag(m / C_h, 1, k m)`` the couplings of ``P A`` are skew (``p1 A/m = p2
    A/C_h``, ``p2 k = p3 / m``), so with a diagonal ``L = diag(l1, l2, l3)`` the structured
    LMI is diagonal: row 1 ``2 p1 (-1/(C_h R_l) - l1/C_h + beta) + 1/C_h^2``, row 2 ``2
    p2 (beta - (b + l2)/m) + 1/m^2 + p2^2 F_c^2 / tau + tau gamma^2`` (least at ``tau = s F_c
    / gamma``: ``s (2 (beta - (b + l2)/m) + 2 F_c gamma) + 1/m^2``, negative for ``l2 >
    m (F_c gamma + beta) - b``, 4855 at gamma = 20.2), row 3 ``2 p3 (beta - l3) + 1``. With
    ``s = 1e12`` the constants ``1/C_h^2``, ``1/m^2`` and 1 are beaten by P alone: ``l1 =
    0``, ``l2 = 5000``, ``l3 = 1.5``."""
    s = 1e12
    return SimpleNamespace(
        L=np.diag([0.0, 5000.0, 1.5]),
        variables={
            "P": s * np.diag([M_MASS / C_H, 1.0, K_SPRING * M_MASS]),
            "tau": s * F_C / gamma,
        },
        settings=SimpleNamespace(beta=beta),
        gamma=gamma,
        mu=None,
    )


def test_hydraulic_least_norm_gain_is_below_a_certificate_by_hand():
    """The solve's gain on this plant (no disturbances: a feasibility problem) was 6.2e10 in
    balanced coordinates, observer modes of -4.9e10 rad/s, max|eig| dt = 4.9e6; the
    least-norm step gives a gain no larger than a certifying gain written by hand, which the
    LMI (by hand, checked by equilibrated Cholesky) and the error flow confirm, and the
    sampled detector's figure is below the warning limit."""
    result = observer_stage(compile_text(HYDRAULIC))
    found, data = result.design, result.setup.data
    assert found is not None and found.status == CERTIFIED, found.reason
    hand = _hand_certificate(found.gamma, found.settings.beta)
    assert negative_definite_by_equilibration(lmi_38(data, hand, structured=True))
    assert negative_definite_by_equilibration(lmi_38(data, found, structured=True))
    assert error_decays(data, found)
    to_balanced = found.scaling.gain_to_balanced
    norm = float(np.linalg.norm(to_balanced(found.L), 2))
    assert norm <= float(np.linalg.norm(to_balanced(hand.L), 2))
    assert found.least_norm["balanced_norm"] == pytest.approx(norm)
    assert found.least_norm["steps"]["normalised"] == "applied"
    fastest = float(np.abs(np.linalg.eigvals(data.A - found.L @ data.C)).max())
    assert fastest * 1e-4 < obs.SAMPLED_LIMIT
    assert not any("max|eig(A - L C)| * dt" in w for w in result.warnings)


def _solve_point(monkeypatch):
    """The least-norm step's arguments on the SI hydraulic cylinder (context, the solve's
    design, its balanced values, delta): the step itself is not run."""
    seen: dict[str, Any] = {}

    def capture(c, found, v, delta):
        seen.update(c=c, found=found, v=v, delta=delta)
        return found

    monkeypatch.setattr(obs, "_least_norm", capture)
    observer_stage(compile_text(HYDRAULIC))
    monkeypatch.undo()
    return seen["c"], seen["found"], seen["v"], seen["delta"]


@pytest.mark.parametrize("route", ["cvxopt", "picos"])
def test_fixed_p_step_at_the_solves_p_reaches_its_bound_by_hand(monkeypatch, route):
    """At the solve's P (diagonal), the LMI's entry (1, 1) in the user's units, ``2 P11 (A11
    - L11 C11 + beta) + C11^2 < 0`` (G and H do not reach the chamber's state), bounds
    ``L11`` from below, and so ``||Ls|| >= |Ls11|``; the other entries can stay small (rows
    2 and 3 need about 1e3), so the least norm is that bound to a fraction of 1e-3. Both
    fixed-P routes reported this problem infeasible (an LMI whose rows differ by ten
    orders)."""
    c, found, v, delta = _solve_point(monkeypatch)
    data = c.plant
    P = found.variables["P"]
    assert np.count_nonzero(P - np.diag(np.diag(P))) == 0
    beta, a11, c11 = found.settings.beta, data.A[0, 0], data.C[0, 0]
    least_l11 = (P[0, 0] * (a11 + beta) + c11**2 / 2) / (P[0, 0] * c11)
    to_balanced = found.scaling.gain_to_balanced
    least = float(to_balanced(np.diag([least_l11, 0.0, 0.0]))[0, 0])
    common = obs.carried(found)
    step = obs._fixed_p_cvxopt if route == "cvxopt" else obs._fixed_p_picos
    ours, _, said = step(c, found, v, delta, common)
    assert ours is not None and ours.certified, said
    assert negative_definite_by_equilibration(lmi_38(data, ours, structured=True))
    norm = float(np.linalg.norm(to_balanced(ours.L), 2))
    assert least <= norm <= least * (1 + 1e-3)
    assert norm < float(np.linalg.norm(to_balanced(found.L), 2)) / 8


def test_runtime_expm_of_an_si_observer_matches_mpmath():
    """exp((A - L C) dt) of the SI hydraulic cylinder with the hand-written gain (entries
    from 4e-4 to 3e10, dt = 1e-4): the runtimes' Pade scheme scaled by the 1-norm took 20
    squarings and lost 2e-4 of relative accuracy; against mpmath at 40 digits."""
    data = observer_setup(compile_text(HYDRAULIC)).data
    hand = _hand_certificate(20.0, 1.0)
    a = (data.A - hand.L @ data.C) * 1e-4
    with mpmath.workdps(40):
        reference = np.array(mpmath.expm(mpmath.matrix(a.tolist())).tolist(), dtype=float)
    ours = runtime.expm(a)
    assert np.all(np.abs(ours - reference) <= 1e-12 * np.abs(reference) + 1e-300)


def test_sampling_warning_reaches_the_compile_warnings(tmp_path: Path):
    text = rc(observer="form: direct, least_norm: false") + "detection: {dt: 0.01}\n"
    compiled = document(compile_cli(tmp_path, text))
    record = compiled["observer"]
    fastest = max(abs(complex(*z)) for z in record["eigenvalues"])
    assert record["sampling"]["max_abs_eig_dt"] == pytest.approx(fastest * 0.01)
    warned = any("max|eig(A - L C)| * dt" in w for w in compiled["warnings"])
    assert warned == (fastest * 0.01 > 0.5)  # the RC's own mode is -1000 rad/s: 10 > 0.5
    assert warned


# --- the least-norm gain ------------------------------------------------------------------


def test_least_norm_gain_is_smaller_and_still_certified(tmp_path: Path):
    """The RC is stable on its own: a least-norm gain is (near) zero; the record has both
    norms and the step is switched off by least_norm: false."""
    on = observer_setup(compile_text(rc(observer="form: direct")))
    off = observer_setup(compile_text(rc(observer="form: direct, least_norm: false")))
    assert on.settings.least_norm and not off.settings.least_norm
    with_step, without = design(on.data, on.settings), design(off.data, off.settings)
    assert with_step.certified and without.certified
    assert not without.least_norm
    record = with_step.least_norm
    assert record["norm"] <= record["norm_solved"]
    assert record["norm"] == pytest.approx(float(np.linalg.norm(with_step.L, 2)))
    assert record["norm_solved"] == pytest.approx(float(np.linalg.norm(without.L, 2)), rel=1e-3)
    assert negative_definite_by_equilibration(lmi_38(on.data, with_step))
    out = compile_cli(tmp_path, rc(observer="form: direct"))
    least = document(out)["observer"]["least_norm"]
    assert set(least) == {
        "applied",
        "norm_solved",
        "norm",
        "balanced_norm_solved",
        "balanced_norm",
        "steps",
        "routes",
    }
    assert "observer_least_norm" in json.loads((out / "timings.json").read_text())["stages_s"]


def test_least_norm_must_be_a_boolean():
    with pytest.raises(ModelError, match=r"least_norm.*true or false"):
        compile_text(rc(observer="least_norm: 3"))


@needs_cc
def test_c_and_python_detectors_agree_on_the_si_hydraulic_plant(tmp_path: Path):
    """The SI plant (outputs from 1 to 1.5e13 in size, A - L C with entries from 4e-4 to
    3e10): the C and Python detectors, each computing Phi and Gamma itself, give the same
    output errors and EARRs to 1e-9 of their size over a run that excites every state. (With
    the solve's gain of 6e10 and, at the least-norm gain, with exponentials scaled by the
    unbalanced 1-norm, the two differed by 1e-4 of e.)"""
    out = compile_cli(tmp_path, HYDRAULIC)
    name = "hydraulic_cylinder"

    py, c = load_python(out, name), load_c(out)
    assert py.OBSERVER_GAIN is not None
    dt = 1e-4
    ours, theirs = py.Detector(dt), c.detector(dt)
    t = np.arange(4000) * dt
    rng = np.random.default_rng(5)
    # outputs of the plant's own size (p in Pa, v in m/s, xpos in m) and the pump flow
    y = np.column_stack([2e6 * np.sin(7 * t), 0.05 * np.cos(11 * t), 0.01 * np.sin(3 * t)])
    y += rng.normal(size=y.shape) * np.array([1e3, 1e-4, 1e-5])
    u = (1e-4 * np.sin(5 * t))[:, None]
    a = [ours.step(y[k], u[k]) for k in range(len(t))]
    b = [theirs.step(y[k], u[k]) for k in range(len(t))]
    for key in ("e", "r"):
        reference = np.array([s[key] for s in a])
        got = np.array([s[key] for s in b])
        scale = np.nanmax(np.abs(reference), axis=0)
        assert np.all(np.isnan(got) == np.isnan(reference))
        np.testing.assert_array_less(np.nanmax(np.abs(got - reference), axis=0), 1e-9 * scale)


def test_a_sixteen_state_plant_in_other_units_gives_the_same_mu_by_the_structured_solver():
    """The benchmark's random plant of n = 16 made linear, its states rescaled over 10^-33 to
    10^33: in every form both designs take the structured KKT solver (the default from about
    13 states, with CVXOPT given the dense coefficient matrix) and give the same verdict and
    mu; the congruence makes them the same LMI."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from observer_plants import BETA, LAMBDA, random_plant

    plant = random_plant(16)
    data = replace(
        plant, G=np.zeros((16, 0)), H=np.zeros((0, 16)), lipschitz=0.0, psi_lipschitz=0.0
    )
    other = rescaled(data, _factors(16, []))
    for form in ("dilated", "direct", "structured"):
        settings = obs.Settings(form=form, beta=BETA, lam=LAMBDA)
        first, second = design(data, settings), design(other, settings)
        assert first.status == second.status == CERTIFIED, (form, first.reason, second.reason)
        assert first.solver["kkt"] == second.solver["kkt"] == "structured"
        # the dilated form's recovered gain needs a strictness retry here (delta 1e-5; whether
        # it does is a matter of round-off, so in one unit or both), whose margin moves mu by
        # about 2e-4; the others certify at 1e-7
        used = max(first.solver["strictness_used"], second.solver["strictness_used"])
        rel = 1e-6 if used <= 1e-7 else 1e-3
        assert first.mu == pytest.approx(second.mu, rel=rel)
