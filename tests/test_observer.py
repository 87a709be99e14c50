"""Observer synthesis: the paper's example with its errata, independent certificates, the
flexible-joint benchmark, the model sections and the command line.

References: the paper's data (section 4) and ERRATA 13-20; the Lyapunov inequality (38)
evaluated directly from P and L (not through the LMI that bgc solved); a simulation of the
nonlinear error dynamics; frequency sweeps for the H-infinity norm.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import sympy
from scipy.integrate import solve_ivp

from bgc.bondgraph.errors import ModelError
from bgc.bondgraph.loader import load_model_text
from bgc.codegen.json_report import parse_back
from bgc.synthesis import farkas
from bgc.synthesis import lmi as forms
from bgc.synthesis import observer as obs
from bgc.synthesis.lmi import PlantData, lmi_rows
from bgc.synthesis.lti import sigma_min_band, unobservable_modes
from bgc.synthesis.observer import (
    INFEASIBLE,
    NOT_COVERED,
    UNDETECTABLE,
    Design,
    Settings,
    design,
)
from bgc.synthesis.setup import observer_setup
from bgc.synthesis.stage import observer_stage

from .conftest import (
    EXAMPLE,
    MGH,
    MODELS,
    bgc,
    compile_cli,
    compile_text,
    document,
    driven_rl,
    lmi_38,
)
from .conftest import linear_plant as plant_data
from .sweeps import singular_values, sweep_peak

#: The example without its observer sections (everything from the comment on).
BARE = EXAMPLE.split("# Observer design")[0]


def condition_38(data: PlantData, found: Design, structured: bool = False) -> float:
    """Largest eigenvalue of the quadratic-form matrix of (38) at the design's P and L."""
    return float(np.linalg.eigvalsh(lmi_38(data, found, structured)).max())


# --- the paper's example ------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["clarabel", "cvxopt"])
def test_printed_form_is_infeasible_with_its_reason_and_a_verified_certificate(paper, solver):
    found = design(paper, Settings(form="printed", objective="paper", solver=solver))
    assert found.status == INFEASIBLE and found.L is None
    assert "C^T C + 2*beta*P" in found.reason and "positive definite" in found.reason
    assert "ERRATA 13" in found.reason
    assert "proven infeasible by a Farkas certificate" in found.reason
    record = found.solver["certificate"]
    assert record["verified"] and record["margin"] > 0 and record["radius"] >= farkas.RADIUS_MIN


def test_dilated_paper_objective_gives_the_papers_gamma(paper):
    found = design(paper, Settings(form="dilated", objective="paper", beta=1, lam=0.2))
    assert found.certified, found.reason
    assert abs(found.gamma - 3.6529) < 0.01  # paper: 3.6529 (ERRATA 14: about 3.65)
    assert found.gamma < 1 / 0.2 - 1  # the dilated form's ceiling 1/lambda - beta
    assert 0.4 < found.mu < 0.55  # ERRATA 20: mu 0.46-0.53, not the printed 0.2328
    assert condition_38(paper, found) <= 1e-9


def test_min_mu_fixes_gamma_and_attenuates_far_better(paper):
    found = design(paper, Settings(form="dilated", objective="min-mu", margin=0.01))
    assert found.certified, found.reason
    assert found.gamma == pytest.approx(MGH * 1.01)
    assert found.mu == pytest.approx(0.024, abs=0.002)  # ERRATA 20: 0.024 at gamma = mgh
    assert found.hinf_disturbance <= found.mu
    assert condition_38(paper, found) <= 1e-9


def test_clarabel_and_cvxopt_agree_on_min_mu(paper):
    ours = design(paper, Settings(form="direct", solver="clarabel"))
    theirs = design(paper, Settings(form="direct", solver="cvxopt"))
    assert ours.certified and theirs.certified
    assert ours.mu == pytest.approx(theirs.mu, rel=1e-4)


@pytest.mark.parametrize("form", ["dilated", "direct", "structured"])
def test_every_form_meets_condition_38_and_its_checks(paper, form):
    found = design(paper, Settings(form=form))
    assert found.certified, found.reason
    assert {c.name for c in found.checks} >= {"lmi", "P", "decay", "hinf", "covers"}
    assert condition_38(paper, found, structured=form == "structured") <= 1e-9
    eigenvalues = np.linalg.eigvals(paper.A - found.L @ paper.C)
    assert eigenvalues.real.max() < -found.settings.beta


def test_nonlinear_error_decays_at_rate_beta(paper):
    """Simulate plant and observer with the true sin nonlinearity: V(e) <= e^{-2 beta t} V(0)."""
    found = design(paper, Settings(form="dilated", objective="paper"))
    P, L, beta = found.variables["P"], found.L, found.settings.beta
    A, C = paper.A, paper.C

    def phi(x):
        return np.array([0.0, 0.0, -MGH * math.sin(x[3]), 0.0])

    def rates(t, z):
        x, xh = z[:4], z[4:]
        u = math.sin(t)
        b = np.array([0.08 * u, 0, 0, 0])
        return np.concatenate([A @ x + b + phi(x), A @ xh + b + phi(xh) + L @ (C @ x - C @ xh)])

    z0 = np.array([0.3, 0.1, -0.2, 1.5, 0, 0, 0, 0])
    times = np.linspace(0, 3, 61)
    run = solve_ivp(rates, (0, 3), z0, method="Radau", t_eval=times, rtol=1e-10, atol=1e-12)
    assert run.success
    errors = run.y[:4] - run.y[4:]
    v = np.einsum("it,ij,jt->t", errors, P, errors)
    assert np.all(v <= np.exp(-2 * beta * times) * v[0] * (1 + 1e-6) + 1e-14)


def test_gain_bound_tames_the_direct_form(paper):
    # ERRATA 15: very high gains. How high is not unique (L is not unique at the optimum:
    # ||L|| measured 4e8 to 7e8 for strictness 1e-8 to 1e-5), so the test asks only that the
    # free gain is far above the bound that tames it.
    bound = 5e3
    free = design(paper, Settings(form="direct", objective="paper"))
    assert free.certified and np.linalg.norm(free.L, 2) > 100 * bound
    bounded = design(paper, Settings(form="direct", gain_bound=bound))
    assert bounded.certified, bounded.reason
    assert np.linalg.norm(bounded.L, 2) <= bound * (1 + 1e-6)
    assert "gain" in {c.name for c in bounded.checks}
    assert condition_38(paper, bounded) <= 1e-9


def test_gain_bound_is_refused_for_the_dilated_form():
    text = EXAMPLE.replace("observer: {form: dilated,", "observer: {gain_bound: 10, form: dilated,")
    with pytest.raises(ModelError, match="gain bound applies to the direct and structured"):
        observer_setup(compile_text(text))


def test_not_covered_when_gamma_is_below_the_plant_bound(paper):
    steep = PlantData(**{**paper.__dict__, "G": paper.G * 20, "lipschitz": MGH * 20})
    found = design(steep, Settings(form="dilated", objective="paper"))
    assert found.status == NOT_COVERED
    assert "does not cover" in found.reason
    fixed = design(steep, Settings(form="dilated", objective="min-mu"))
    assert fixed.status == INFEASIBLE and "1/lambda - beta" in fixed.reason


# --- LTI checks ---------------------------------------------------------------------------


def test_hminus_is_the_least_singular_value_over_the_band():
    a, b, c, d = np.array([[-2.0]]), np.array([[2.0]]), np.array([[1.0]]), np.zeros((1, 1))
    value, where = sigma_min_band(a, b, c, d, 2.0)  # |2/(j w + 2)| falls to 1/sqrt(2) at w = 2
    assert value == pytest.approx(1 / math.sqrt(2), rel=1e-8) and where == pytest.approx(2.0)


def test_pbh_finds_unobservable_modes_and_design_refuses():
    a = np.array([[0.5, 0], [0, -1.0]])
    c = np.array([[0.0, 1.0]])
    (mode,) = unobservable_modes(a, c)
    assert mode.eigenvalue == pytest.approx(0.5)
    found = design(plant_data(a, c, D1=np.eye(2)), Settings(form="direct"))
    assert found.status == UNDETECTABLE and "not detectable" in found.reason


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("form", ["dilated", "direct", "structured"])
def test_random_plants_are_certified(seed, form):
    # the recipe of benchmarks/observer_synthesis.py: A with spectral abscissa -1
    rng = np.random.default_rng([seed, 5])
    n = 5
    m = rng.normal(scale=1 / math.sqrt(n), size=(n, n))
    a = m - (np.linalg.eigvals(m).real.max() + 1) * np.eye(n)
    c = rng.normal(size=(2, n))
    g = np.zeros((n, 1))
    g[n - 1, 0] = 1.0
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    d1, d2 = rng.normal(size=(n, 3)) * 0.1, rng.normal(size=(2, 3)) * 0.01
    data = plant_data(a, c, d1, rng.normal(size=(n, 1)), g * 0.2, h, 0.2, 1.0, D2=d2)
    found = design(data, Settings(form=form, beta=0.5, lam=0.1))
    assert found.certified, found.reason
    assert condition_38(data, found, structured=form == "structured") <= 1e-9
    assert found.hinf_disturbance <= found.mu * (1 + 1e-6)


@pytest.mark.parametrize("solver", ["clarabel", "cvxopt"])
@pytest.mark.parametrize("form", ["dilated", "direct", "structured"])
def test_plants_without_disturbances_are_designed(form, solver):
    # no D1, D2 columns: the LMI has no d rows and min-mu is a feasibility problem
    rng = np.random.default_rng([7, 4])
    n = 4
    m = rng.normal(scale=1 / math.sqrt(n), size=(n, n))
    a = m - (np.linalg.eigvals(m).real.max() + 1) * np.eye(n)
    g = np.zeros((n, 1))
    g[n - 1, 0] = 0.2
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    data = plant_data(a, rng.normal(size=(2, n)), None, rng.normal(size=(n, 1)), g, h, 0.2, 1.0)
    found = design(data, Settings(form=form, beta=0.5, lam=0.1, solver=solver))
    assert found.certified, found.reason
    assert found.mu is None
    assert condition_38(data, found, structured=form == "structured") < 0
    assert np.linalg.eigvals(a - found.L @ data.C).real.max() < -0.5


NO_DISTURBANCES = driven_rl(
    "rl", R=2.0, L=0.5, b=0.4, sections="observer: {form: direct, beta: 0.1}\n"
)


def test_model_without_disturbances_compiles_a_certified_observer(tmp_path: Path):
    record = document(compile_cli(tmp_path, NO_DISTURBANCES))["observer"]
    assert record["status"] == "certified" and record["mu"] is None
    # one state p_i: A = -R/L, phi = -(b/L) tanh(p/L), C = 1/L; A - L C below -beta
    (gain,) = record["L"][0]
    assert -2.0 / 0.5 - gain / 0.5 < -0.1


# --- flexible-joint benchmark (Raghavan & Hedrick; Rajamani) --------------------------------

FJ_A = np.array([[0, 1, 0, 0], [-48.6, -1.25, 48.6, 0], [0, 0, 0, 1], [19.5, 0, -19.5, 0]])


def flexible_joint(scale: float = 1.0) -> PlantData:
    g = np.zeros((4, 1))
    g[3, 0] = -3.33 * scale
    h = np.array([[0.0, 0.0, 1.0, 0.0]])
    d1 = np.zeros((4, 2))
    d1[1, 0] = d1[3, 1] = 0.1
    return plant_data(FJ_A, np.eye(4)[:2], d1, np.eye(4)[:, [1]], g, h, 3.33 * scale, scale)


def test_flexible_joint_structured_form_goes_far_beyond_full_state():
    settings = dict(beta=0.1, lam=0.05)
    plant = flexible_joint()
    printed = design(plant, Settings(form="printed", **settings))
    assert printed.status == INFEASIBLE and "ERRATA 13" in printed.reason
    for form in ("dilated", "direct"):  # the full-state bound gamma = 3.33 is out of reach
        assert design(plant, Settings(form=form, **settings)).status == INFEASIBLE
    structured = design(plant, Settings(form="structured", **settings))
    assert structured.certified
    assert condition_38(plant, structured, structured=True) <= 1e-9
    stronger = flexible_joint(scale=100.0)  # phi = -333 sin x3: still certified
    assert design(stronger, Settings(form="structured", **settings)).certified
    weaker = flexible_joint(scale=0.25)  # full-state forms need gamma below about 1
    assert design(weaker, Settings(form="dilated", **settings)).certified


# --- model sections -----------------------------------------------------------------------

NAMED = (
    BARE.replace("B: {value: 4.6e-3,", "B: {value: 4.6e-3, uncertainty: 10%,")
    + """
faults:
  - {name: f_act, at: amp}
  - {name: f_B, parameter: B}
  - {name: f_y1, at: y1}
  - {name: f_g, at: gravity}
disturbances:
  D1: [[-0.0004, 0.0001, -0.0001], [-0.3, 0.03, -0.06],
       [0.0019, 0.0002, -0.0004], [0.1, -0.02, 0.04]]
  D2: [[-0.001, 0, 0.003], [0, -0.010, -0.002]]
observer: {form: direct, ranges: {p_I_m: [-0.1, 0.1]}}
"""
)


def test_named_faults_give_the_hand_derived_columns():
    setup = observer_setup(compile_text(NAMED))
    columns = {c.name: c for c in setup.faults}
    # amp is a current source: x1' = ... + k_tau (u + f_act)
    assert columns["f_act"].state == pytest.approx((0.08, 0, 0, 0))
    # B -> B + dB: x1' changes by -dB p_I_m/Jm: column -1 in the p_I_m row, f = dB omega_m
    assert columns["f_B"].state == pytest.approx((-1, 0, 0, 0))
    assert columns["f_B"].signal == "f_B = dB * (p_I_m/Jm)"
    assert columns["f_y1"].output == (1.0, 0.0) and columns["f_y1"].state == (0, 0, 0, 0)
    # gravity's effort enters the link junction: x3' = ... + f_g
    assert columns["f_g"].state == pytest.approx((0, 0, 1, 0))
    (unc,) = [c for c in setup.disturbances if c.kind == "uncertainty"]
    # |dB| <= 4.6e-4 times |dA x| = |x1|/Jm <= 0.1/Jm
    assert unc.state == pytest.approx((4.6e-4 * 0.1 / 3.7e-3, 0, 0, 0))
    assert setup.data.D1.shape == (4, 4)
    assert observer_stage(compile_text(NAMED)).design.certified


def test_section_problems_are_reported_with_lines_all_at_once():
    text = (
        BARE
        + """
faults:
  Q1: [[0.08, 1], [0, 0], [0, 0]]
  Q2: [[0, 0.01], [0.001, 0], [0, 0]]
disturbances: {D1: [[1], [2], [3], [4]], D2: [[0], [1]]}
initial: {x: [0, 0]}
observer: {form: direct, ranges: {omega: [0, 1]}}
"""
    )
    with pytest.raises(ModelError) as caught:
        observer_setup(compile_text(text))
    messages = [str(p) for p in caught.value.problems]
    assert any("faults.Q1: expected 4 rows, one per state" in m for m in messages)
    assert any("faults.Q2: expected 2 rows, one per output" in m for m in messages)
    assert any("initial.x: expected 4 values" in m for m in messages)
    assert any("no state or input named omega" in m for m in messages)
    assert all(m.startswith("test.yaml:") for m in messages)


def test_structural_section_errors_come_with_the_model_load():
    text = (
        BARE
        + """
faults:
  - {name: f_x, at: R_m}
  - {name: K, parameter: K}
observer: {form: dilate, beta: -1, max_lmi_rows: 2.5}
"""
    )
    with pytest.raises(ModelError) as caught:
        load_model_text(text, "m.yaml")
    text_ = str(caught.value)
    assert "'at' must be a source or a detector" in text_
    assert "'K' is already a name in the model" in text_
    assert "did you mean 'dilated'" in text_ and "observer.beta" in text_
    assert "observer.max_lmi_rows: expected a positive integer, found" in text_


NONLINEAR_OUTPUT = """
bgc: 1
name: cubic
parameters: {R: 1.0}
inputs: [u]
elements:
  src: {type: Sf, flow: u}
  j: {type: "0"}
  c: {type: C, law: "e = q**3 + q"}
  r: {type: R, resistance: R}
  y: {type: De, measures: effort}
bonds: [src -> j, j -> c, j -> r, j -> y]
observer: {}
"""


def test_nonlinear_output_is_refused(tmp_path: Path):
    result = observer_stage(compile_text(NONLINEAR_OUTPUT))
    assert result.design is None and "phi_y != 0" in result.refused
    out = compile_cli(tmp_path, NONLINEAR_OUTPUT, status=3)
    assert document(out)["observer"]["status"] == "refused"


# --- command line and outputs ----------------------------------------------------------------


def test_compile_writes_the_observer_record(tmp_path: Path):
    out = compile_cli(tmp_path, MODELS / "single_link_manipulator.yaml")
    record = document(out)["observer"]
    assert record["certified"] and record["form"] == "dilated"
    L = np.array(record["L"])
    A, C = np.array(record["matrices"]["A"]), np.array(record["matrices"]["C"])
    assert np.linalg.eigvals(A - L @ C).real.max() < -record["beta"]
    assert set(record["variables"]) == {"P", "X", "N", "eps"}
    assert record["mu"] == pytest.approx(math.sqrt(record["variables"]["eps"]))
    timings = json.loads((out / "timings.json").read_text())
    assert "observer_solve" in timings["stages_s"]
    assert "## Observer" in (out / "single_link_manipulator.md").read_text()


def test_infeasible_observer_exits_3_and_still_writes(tmp_path: Path, capsys):
    out = compile_cli(tmp_path, EXAMPLE.replace("form: dilated", "form: printed"), status=3)
    assert "positive definite" in capsys.readouterr().err
    record = document(out)["observer"]
    assert record["status"] == "infeasible" and record["L"] is None
    assert document(out)["arrs"]


def test_observer_command_overrides_and_prints_json(capsys):
    path = MODELS / "single_link_manipulator.yaml"
    assert bgc("observer", path, "--objective", "paper", "--json") == 0
    record = json.loads(capsys.readouterr().out)
    assert record["objective"] == "paper" and abs(record["gamma"] - 3.6529) < 0.01
    assert bgc("observer", path, "--form", "printed") == 3
    assert bgc("observer", path, "--beta", "-2") == 2


def test_observer_section_dimension_error_exits_2_and_writes_nothing(tmp_path: Path):
    text = EXAMPLE.replace("[[0.08, 1], [0, 0], [0, 0], [0, 0]]", "[[0.08, 1]]")
    assert not compile_cli(tmp_path, text, status=2).exists()
    assert bgc("check", tmp_path / "model.yaml") == 2


def test_sections_without_observer_are_checked_but_not_used(tmp_path: Path):
    compile_cli(tmp_path, BARE + "faults:\n  Q1: [[1], [0], [0]]\n", status=2)
    record = document(compile_cli(tmp_path, BARE + "faults:\n  Q1: [[1], [0], [0], [0]]\n"))
    assert "observer" not in record
    assert any("not used without an 'observer' section" in w for w in record["warnings"])


@pytest.mark.parametrize("form", ["printed", "dilated", "direct", "structured"])
def test_lmi_rows_counts_the_posed_matrix(form):
    rng = np.random.default_rng(3)
    for k in (0, 3):
        n = 5
        g = np.zeros((n, 2))
        g[0, 0] = g[1, 1] = 1.0
        c, d1, d2 = rng.normal(size=(2, n)), rng.normal(size=(n, k)), rng.normal(size=(2, k))
        data = plant_data(-np.eye(n), c, d1, None, g, np.eye(n)[:3], 1.0, 1.0, D2=d2)
        zeros = np.zeros((n, n))
        for fixed in (True, False):
            for nonlinear in (True, False):
                tau_free = form == "structured" and fixed and nonlinear
                values = forms.Values(
                    P=zeros,
                    gamma=1.0 if fixed else np.array(1.0),
                    eps=np.array(0.5),
                    X=zeros,
                    N=np.zeros((n, 2)),
                    Y=np.zeros((n, 2)),
                    tau=np.array(1.0),
                )
                matrix = forms.lmi(
                    form, data, values, 0.5, 0.2, forms.numpy_mul, nonlinear, tau_free
                )
                built = forms.assemble(matrix, "numpy").shape[0]
                assert forms.lmi_rows(form, data, fixed, nonlinear, tau_free) == built


def _stable_plant(n: int):
    """A random stable n-state plant with two outputs, three disturbances and a Lipschitz
    term on its last state; A and C."""
    rng = np.random.default_rng([1, n])
    g = np.zeros((n, 1))
    g[n - 1, 0] = 0.1
    a = -np.eye(n) + 0.1 * rng.normal(size=(n, n)) / math.sqrt(n)
    c, d1 = rng.normal(size=(2, n)), rng.normal(size=(n, 3))
    return plant_data(a, c, d1, None, g, np.eye(n)[:1], 0.1, 1.0), a, c


def test_too_large_lmi_is_refused_before_solving():
    """A full LMI above max_lmi_rows is not posed to Clarabel: with a gain bound, which the
    elimination of the gain does not cover, the 183-row dilated LMI is refused unsolved."""
    n = 60
    data, _, _ = _stable_plant(n)
    found = design(data, Settings(form="dilated", beta=0.1, gain_bound=10.0))  # 3 n + 3 rows
    assert found.status == "too-large" and not found.certified
    assert "183 rows" in found.reason and "max_lmi_rows = 160" in found.reason
    assert found.solver == {}  # nothing was posed
    assert lmi_rows("structured", data, True, True, True) == n + 1 + 3  # within the limit


def test_an_lmi_above_max_lmi_rows_is_solved_with_the_gain_eliminated():
    """The limit is on the full LMI posed to Clarabel: the eliminated LMI of the same plant
    (no gain variables, dense CVXOPT) certifies past it, with every check in the user's
    units; the full route alone (a gain bound) is refused."""
    data, a, c = _stable_plant(6)
    rows = lmi_rows("direct", data, True, True, False)
    settings = Settings(form="direct", beta=0.1, max_lmi_rows=rows - 1)
    found = design(data, settings)
    assert found.certified and found.solver["route"] == "eliminated"
    assert np.all(np.linalg.eigvals(a - found.L @ c).real < -0.1)
    refused = design(data, Settings(form="direct", beta=0.1, max_lmi_rows=rows - 1, gain_bound=1e3))
    assert refused.status == "too-large" and refused.solver == {}


# --- a fault whose direction depends on the state: the motor constant of a gyrator ----------

MOTOR = (MODELS / "dc_motor_flexible_shaft.yaml").read_text(encoding="utf-8")
assert MOTOR.count("\nobserver: {") == 1
#: p_La, p_Jm, q_Ks, p_JL and the voltage V of the operating point
POINT = (0.05, 1e-3, 2e-3, -4e-4), (12.0,)


def _motor(
    fault: str = "faults: [{name: f_km, parameter: km}]",
    point: str = "operating_point: {x: [0.05, 1.0e-3, 2.0e-3, -4.0e-4], u: [12]}, ",
) -> str:
    return MOTOR.replace("\nobserver: {", f"\n{fault}\nobserver: {{{point}")


def _sweep(a, b, c, d, omegas):
    """|G(j w)| of a one-column transfer at each frequency (numpy, not bgc's lti)."""
    return singular_values(a, b, c, d, np.asarray(omegas))[:, 0]


def test_fault_figures_belong_to_the_returned_gain_and_their_failure_is_a_warning(monkeypatch):
    """The H-infinity norm and H-minus index from f are those of the gain reported (after the
    least-norm step), by numpy sweeps; an eigensolver failing on them leaves them empty with
    a warning, the design still certified (they are figures, not checks)."""
    setup = observer_setup(compile_text(_motor()))
    found = design(setup.data, setup.settings)
    assert found.certified and found.least_norm["applied"], found.reason
    a = setup.data.A - found.L @ setup.data.C
    q = setup.data.Q1 - found.L @ setup.data.Q2
    assert found.hinf_fault == pytest.approx(
        sweep_peak(a, q, setup.data.C, setup.data.Q2), rel=1e-6
    )

    def fails(*_):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")

    monkeypatch.setattr(obs, "sigma_min_band", fails)
    failed = design(setup.data, setup.settings)
    assert failed.certified and failed.hminus_fault is None and failed.hinf_fault is None
    assert any("fault-sensitivity figures" in w for w in failed.warnings)
    assert [c.name for c in failed.checks] == [c.name for c in found.checks]


def test_a_parameter_fault_along_a_state_dependent_direction(tmp_path: Path):
    setup = observer_setup(compile_text(_motor()))
    (column,) = setup.faults
    plant_states = ("p_La", "p_Jm", "q_Ks", "p_JL")
    assert tuple(map(str, compile_text(MOTOR).states)) == plant_states
    # by hand: the gyrator km couples d(p_La)/dt = ... - km*p_Jm/J_m and
    # d(p_Jm)/dt = ... + km*p_La/L_a, so d/dkm is (-p_Jm/J_m, p_La/L_a, 0, 0), outputs 0
    (p_la, p_jm, _, _), _ = POINT
    J_m, L_a = 1.0e-4, 0.05
    assert column.state == pytest.approx((-p_jm / J_m, p_la / L_a, 0.0, 0.0), rel=1e-12)
    assert column.output == (0.0, 0.0)
    assert column.signal == "f_km = dkm" and column.evaluated_at == POINT
    assert [str(e) for e in column.direction] == ["-p_Jm/J_m", "p_La/L_a", "0", "0", "0", "0"]
    (note,) = setup.notes
    assert note.startswith(
        "fault f_km: direction G_f(x, u) evaluated at the operating point, "
        "x: p_La = 0.05, p_Jm = 0.001, q_Ks = 0.002, p_JL = -0.0004 "
        "(observer.operating_point); u: V = 12"
    )
    assert "d/dt p_La: -p_Jm/J_m; d/dt p_Jm: p_La/L_a" in note
    # the fault-sensitivity figures are those of that constant column, computed here with
    # numpy from A, C, L and the column alone
    found = design(setup.data, setup.settings)
    assert found.certified, found.reason
    a = setup.data.A - found.L @ setup.data.C
    q = np.array(column.state)[:, None] - found.L @ np.array(column.output)[:, None]
    c, d = setup.data.C, np.array(column.output)[:, None]
    assert found.hinf_fault == pytest.approx(sweep_peak(a, q, c, d), rel=1e-6)
    band = np.linspace(0.0, found.hminus_band, 4001)  # one column: H-minus is min |G|
    assert found.hminus_fault == pytest.approx(_sweep(a, q, c, d, band).min(), rel=1e-4)
    # and the whole model compiles, with the column and the note in its outputs
    out = compile_cli(tmp_path, _motor())
    record = document(out)
    (fault,) = record["observer"]["faults"]
    assert fault["direction"] == {
        "states": ["-p_Jm/J_m", "p_La/L_a", "0", "0"],
        "outputs": ["0", "0"],
    }
    assert fault["evaluated_at"] == {"x": list(POINT[0]), "u": list(POINT[1])}
    names = {n: sympy.Symbol(n, real=True) for n in ("p_Jm", "J_m", "p_La", "L_a")}
    assert [parse_back(e, record["symbols"]) for e in fault["direction"]["states"][:2]] == [
        -names["p_Jm"] / names["J_m"],
        names["p_La"] / names["L_a"],
    ]
    assert fault["Q1"] == list(column.state)
    assert record["observer"]["notes"] == [note]
    assert record["observer"]["operating_point"] == {
        "x": list(POINT[0]),
        "u": [12.0],
        "from": "observer.operating_point",
    }
    assert f"- note: {note}" in (out / "dc_motor_flexible_shaft.md").read_text()


def test_the_operating_point_defaults_to_the_initial_state():
    setup = observer_setup(compile_text(_motor(point="")))  # initial: x all 0, u = 0
    (column,) = setup.faults
    assert column.state == (0.0, 0.0, 0.0, 0.0) and column.evaluated_at == ((0.0,) * 4, (0.0,))
    assert "(the initial state initial.x); u: V = 0" in setup.notes[0]
    (warning,) = setup.warnings
    assert "direction is zero at the operating point" in warning
    text = _motor(point="").replace(
        "initial: {x: [0, 0, 0, 0]", "initial: {x: [0.05, 1.0e-3, 0, 0]"
    )
    (column,) = observer_setup(compile_text(text)).faults
    assert column.state == pytest.approx((-10.0, 1.0, 0.0, 0.0))


def test_operating_point_problems_are_model_errors_with_lines():
    text = _motor(point="operating_point: {x: [1, 2], u: [1, 2, 3]}, ")
    line = 1 + text.splitlines().index(
        next(s for s in text.splitlines() if s.startswith("observer: {operating_point"))
    )
    with pytest.raises(ModelError) as caught:
        observer_setup(compile_text(text))
    messages = sorted(str(p) for p in caught.value.problems)
    assert messages == [
        f"test.yaml:{line}: observer.operating_point.u: expected 1 values, one per plant input "
        f"(V), found 3",
        f"test.yaml:{line}: observer.operating_point.x: expected 4 values, one per state "
        f"(p_La, p_Jm, q_Ks, p_JL), found 2",
    ]
    for bad, says in (
        ("operating_point: {}, ", "expected {x: [...], u: [...]}"),
        ("operating_point: , ", "expected {x: [...], u: [...]}"),
        ("operating_point: {x: [0, a, 0, 0]}, ", "expected a list of finite"),
        ("operating_point: {uu: [1]}, ", "unknown key (did you mean 'u'?)"),
    ):
        with pytest.raises(ModelError) as caught:
            load_model_text(_motor(point=bad), "m.yaml")
        (problem,) = caught.value.problems
        assert problem.line == line and problem.where.startswith("observer.operating_point")
        assert says in problem.message, problem.message


def test_a_disturbance_needs_a_constant_direction():
    text = _motor(fault="disturbances: [{name: d_km, parameter: km}]", point="")
    with pytest.raises(ModelError) as caught:
        observer_setup(compile_text(text))
    (problem,) = caught.value.problems
    assert "d_km: parameter 'km' acts along a direction that depends on the state" in str(problem)
    # the equations are named by their state, never by an index alone
    assert "(d/dt p_La: -p_Jm/J_m; d/dt p_Jm: p_La/L_a)" in problem.message
    assert "declare the uncertainty of 'km' instead" in problem.message


MODULATED = """
bgc: 1
name: modulated
parameters: {m: 1.0, b: 0.5, n: 0.1}
inputs: [u]
elements:
  src: {type: Se, effort: u}
  tf: {type: TF, modulus: "1 + n*x"}
  j: {type: "1"}
  mass: {type: I, inertance: m}
  damp: {type: R, resistance: b}
  y: {type: Df, measures: displacement, signal: x}
bonds: [src -> tf, tf -> j, j -> mass, j -> damp, j -> y]
"""


def test_a_source_fault_through_a_modulated_transformer():
    # e2 = e1/(1 + n x): the fault on u enters d(p_mass)/dt as f/(1 + n x)
    faults = MODULATED + (
        "faults: [{name: f_u, at: src}]\nobserver: {operating_point: {x: [0, 2]}}\n"
    )
    setup = observer_setup(compile_text(faults))
    assert [str(s) for s in compile_text(MODULATED).states] == ["p_mass", "x"]
    (column,) = setup.faults
    assert column.state == pytest.approx((1 / (1 + 0.1 * 2), 0.0))
    assert "d/dt p_mass: 1/(n*x + 1)" in setup.notes[0]
    disturbed = MODULATED + "disturbances: [{name: d_u, at: src}]\n"
    with pytest.raises(ModelError, match=r"d/dt p_mass: 1/\(n\*x \+ 1\)"):
        observer_setup(compile_text(disturbed))
