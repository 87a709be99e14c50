"""The fixed-P least-norm gain step as a dense SDP in the gain alone (CVXOPT directly).

References: the LMI assembled by hand from the step's gain (numpy eigenvalues, not the
solver's word), the same least-norm problem posed independently in picos (the reference
optimum), the found gain (the step may not return a larger one), and the observer's own
checks for the fallback to the picos route.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import picos
import pytest

from bgc.synthesis import eliminated
from bgc.synthesis import lmi as forms
from bgc.synthesis import observer as obs
from bgc.synthesis.observer import Settings, design
from bgc.synthesis.setup import observer_setup

from .conftest import compile_text

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from observer_plants import BETA, LAMBDA, random_plant

#: The relative agreement asked of two solvers' optima of the same problem.
RTOL = 1e-5


def _solved(form: str, n: int, seed: int):
    """The eliminated problem of a random plant in its own units (identity weights, so the
    structure is lmi.py's matrix exactly), solved, with the closed-form gain."""
    plant = random_plant(n, seed)
    gamma = plant.lipschitz * 1.01
    s = eliminated.structure(form, plant, BETA, LAMBDA, gamma)
    problem = eliminated.eliminate(s, n)
    delta = 1e-7
    found = eliminated.solve(
        problem, {"eps": 1.0}, 2 * delta, {"eps": 0.0, "gamma": 0.0, "tau": delta}
    )
    assert found.status == "optimal"
    K, worst = eliminated.recover_gain(s, found.P, found.scalars, delta)
    assert worst < 0
    return plant, gamma, s, found, K


def _hand_lmi(form, plant, P, Ls, gamma, eps, X=None, tau=None):
    """The full LMI at ``P`` and the gain ``Ls``, written out from the paper's blocks (not
    through bgc's block functions): direct and structured (``Y = P Ls``) and dilated (``N =
    X^T Ls``, ERRATA 14's ``V = [I, lambda I, 0]``); the Schur factor of ``P P`` kept as a
    block row."""
    A, C, D1, D2 = plant.A, plant.C, plant.D1, plant.D2
    n, k = plant.n, plant.disturbances
    a_cl, d_cl = A - Ls @ C, D1 - Ls @ D2
    z = np.zeros
    if form == "dilated":
        ax = a_cl.T @ X
        corner = C.T @ C + 2 * BETA * P + ax + ax.T + gamma**2 * np.eye(n)
        cross = P + LAMBDA * ax - X.T
        xd = X.T @ d_cl
        rows = [
            [corner, cross, P, C.T @ D2 + xd],
            [cross.T, -LAMBDA * (X + X.T), z((n, n)), LAMBDA * xd],
            [P, z((n, n)), -np.eye(n), z((n, k))],
            [(C.T @ D2 + xd).T, LAMBDA * xd.T, z((k, n)), D2.T @ D2 - eps * np.eye(k)],
        ]
    else:
        corner = a_cl.T @ P + P @ a_cl + 2 * BETA * P + C.T @ C
        cross = P @ d_cl + C.T @ D2
        dd = D2.T @ D2 - eps * np.eye(k)
        if form == "structured":
            G, H = plant.G, plant.H
            r = G.shape[1]
            corner = corner + tau * gamma**2 * H.T @ H
            rows = [
                [corner, P @ G, cross],
                [G.T @ P, -tau * np.eye(r), z((r, k))],
                [cross.T, z((k, r)), dd],
            ]
        else:
            corner = corner + gamma**2 * np.eye(n)
            rows = [[corner, P, cross], [P, -np.eye(n), z((n, k))], [cross.T, z((k, n)), dd]]
    matrix = np.block(rows)
    return (matrix + matrix.T) / 2


def _found_gain(form, P, K, n):
    """``Ls`` and ``X`` of the closed-form gain variables ``K``."""
    if form == "dilated":
        X = K[:, :n].T
        return np.linalg.solve(X.T, K[:, n:]), X
    return np.linalg.solve(P, K), None


def _picos_reference(form, plant, P, gamma, eps, margin, X=None, tau_floor=None):
    """The same least-norm problem posed in picos on lmi.py's matrix and solved by CVXOPT
    through picos: the reference optimum ``t``. (Clarabel, the picos route's default, stops
    on these problems with the LMI violated by up to 1e-5 where the margin is 1e-7, its
    optimum then up to 1e-3 below the true one.)"""
    n, p = plant.n, plant.outputs
    ls = picos.RealVariable("Ls", (n, p))
    t = picos.RealVariable("t")
    tau = picos.RealVariable("tau") if form == "structured" else None
    if form == "dilated":
        values = forms.Values(P=P, gamma=gamma, eps=eps, X=X, N=forms.picos_mul(X.T, ls))
    else:
        values = forms.Values(P=P, gamma=gamma, eps=eps, Y=forms.picos_mul(P, ls), tau=tau)
    matrix = forms.lmi(form, plant, values, BETA, LAMBDA, forms.picos_mul, True, tau is not None)
    size = sum(rows for _, rows in matrix.rows)
    problem = picos.Problem()
    problem += forms.assemble(matrix, "picos") << -margin * np.eye(size)
    problem += picos.block([[t * np.eye(n), ls], [ls.T, t * np.eye(p)]]) >> 0
    if tau is not None:
        problem += tau >= tau_floor
    problem.minimize = t
    assert obs._solve(problem, "cvxopt").optimal
    return float(t.value)


@pytest.mark.parametrize("form", eliminated.FORMS)
@pytest.mark.parametrize(("n", "seed"), [(4, 1), (6, 7), (7, 5)])
def test_fast_step_satisfies_the_lmi_and_matches_the_picos_optimum(form, n, seed):
    plant, gamma, s, found, K = _solved(form, n, seed)
    P, eps = found.P, found.scalars["eps"]
    tau = found.scalars.get("tau")
    Ls_found, X = _found_gain(form, P, K, n)
    reached = np.linalg.eigvalsh(_hand_lmi(form, plant, P, Ls_found, gamma, eps, X, tau)).max()
    margin = -reached / 2
    tau_floor = min(1e-7, tau) if tau is not None else None
    step = eliminated.least_norm_gain(s, P, {"eps": eps}, margin, X, tau_floor)
    assert step.Ls is not None and step.t is not None
    # the LMI holds at the step's gain, by numpy's eigenvalues of the hand-built matrix
    ours = _hand_lmi(form, plant, P, step.Ls, gamma, eps, X, step.tau)
    assert np.linalg.eigvalsh(ours).max() < 0
    if step.tau is not None:
        assert tau_floor is not None and step.tau >= tau_floor * (1 - RTOL)
    # its norm is the bound t, no larger than the found gain's, and the picos optimum
    norm = np.linalg.norm(step.Ls, 2)
    assert norm <= step.t * (1 + RTOL)
    assert norm <= np.linalg.norm(Ls_found, 2) * (1 + RTOL)
    reference = _picos_reference(form, plant, P, gamma, eps, margin, X, tau_floor)
    assert norm == pytest.approx(reference, rel=RTOL, abs=1e-6)
    # started from the found gain (strictly feasible): the same optimum
    started = eliminated.least_norm_gain(
        s, P, {"eps": eps}, margin, X, tau_floor, start=(Ls_found, tau)
    )
    assert started.Ls is not None
    assert np.linalg.norm(started.Ls, 2) == pytest.approx(reference, rel=RTOL, abs=1e-6)


def _least_p_ls(plant, P, gamma, eps, margin):
    """min ||P Ls||_2 over the LMI (picos): the least gain bound that is feasible."""
    n, p = plant.n, plant.outputs
    ls, t = picos.RealVariable("Ls", (n, p)), picos.RealVariable("t")
    y = forms.picos_mul(P, ls)
    values = forms.Values(P=P, gamma=gamma, eps=eps, Y=y)
    matrix = forms.lmi("direct", plant, values, BETA, LAMBDA, forms.picos_mul, True, False)
    size = sum(rows for _, rows in matrix.rows)
    problem = picos.Problem()
    problem += forms.assemble(matrix, "picos") << -margin * np.eye(size)
    problem += picos.block([[t * np.eye(n), y], [y.T, t * np.eye(p)]]) >> 0
    problem.minimize = t
    assert obs._solve(problem, "cvxopt").optimal
    return float(t.value)


def test_gain_bound_block_binds():
    # ||P Ls|| <= b with b between its least feasible value and its value at the free
    # optimum: the answer keeps the bound and the LMI, and its ||Ls|| is at least the free one
    plant, gamma, s, found, K = _solved("direct", 5, 3)
    P, eps = found.P, found.scalars["eps"]
    Ls_found, _ = _found_gain("direct", P, K, 5)
    margin = -np.linalg.eigvalsh(_hand_lmi("direct", plant, P, Ls_found, gamma, eps)).max() / 2
    free = eliminated.least_norm_gain(s, P, {"eps": eps}, margin)
    assert free.Ls is not None
    at_free = np.linalg.norm(P @ free.Ls, 2)
    least = _least_p_ls(plant, P, gamma, eps, margin)
    assert at_free > 1.01 * least  # else the bound below could not bind
    bound = (least + at_free) / 2
    step = eliminated.least_norm_gain(
        s, P, {"eps": eps}, margin, gain_bound=(bound, np.eye(5), np.eye(plant.outputs))
    )
    assert step.Ls is not None
    assert np.linalg.norm(P @ step.Ls, 2) <= bound * (1 + RTOL)
    assert np.linalg.eigvalsh(_hand_lmi("direct", plant, P, step.Ls, gamma, eps)).max() < 0
    assert np.linalg.norm(step.Ls, 2) >= np.linalg.norm(free.Ls, 2) * (1 - RTOL)


# --- through design(): SI-like units and the fallback ---------------------------------------


#: The one-state RC circuit in SI units, compliance 7e-14 and leakage 1e11 (so C = 1/Cv =
#: 1.4e13 and A = -1/(Rl Cv) = -0.14), a disturbance on the voltage measurement.
SI_RC = """bgc: 1
name: rc
parameters:
  Cv: {value: 7.0e-14}
  Rl: {value: 1.0e11}
inputs: [Q]
elements:
  src: {type: Sf, flow: Q}
  j: {type: "0"}
  c: {type: C, capacitance: Cv}
  r: {type: R, resistance: Rl}
  P: {type: De, measures: effort}
bonds: [src -> j, j -> c, j -> r, j -> P]
disturbances: [{name: d_v, at: P}]
observer: {form: %s}
"""


def _captured(monkeypatch, data, settings):
    """The design's arguments of the least-norm step (context, found design, values, delta)."""
    seen: dict[str, Any] = {}

    def capture(c, found, v, delta):
        seen.update(c=c, found=found, v=v, delta=delta)
        return found

    monkeypatch.setattr(obs, "_least_norm", capture)
    design(data, settings)
    monkeypatch.undo()
    return seen


def _balanced_direct_lmi(scaled, P, Ls, gamma, eps, beta, nonlinear):
    """The direct form in balanced coordinates, by hand from lmi.py's module notes: the
    user's norms as weights (``Cs^T Ty^2 Cs``, ``gamma^2 Tx^2``, ``eps Td^2``) and, with a
    nonlinearity, the Schur factor ``Ps Tx^-1`` of ``P P``."""
    tx, ty, td = scaled.scales()
    A, C, D1, D2 = scaled.A, scaled.C, scaled.D1, scaled.D2
    n, k = scaled.n, scaled.disturbances
    wy = np.diag(ty**2)
    a_cl, d_cl = A - Ls @ C, D1 - Ls @ D2
    corner = a_cl.T @ P + P @ a_cl + 2 * beta * P + C.T @ wy @ C
    cross = P @ d_cl + C.T @ wy @ D2
    dd = D2.T @ wy @ D2 - eps * np.diag(td**2)
    if nonlinear:
        corner = corner + gamma**2 * np.diag(tx**2)
        pp = P / tx[None, :]
        rows = [[corner, pp, cross], [pp.T, -np.eye(n), np.zeros((n, k))]]
        rows.append([cross.T, np.zeros((k, n)), dd])
    else:
        rows = [[corner, cross], [cross.T, dd]]
    matrix = np.block(rows)
    return (matrix + matrix.T) / 2


@pytest.mark.parametrize("form", eliminated.FORMS)
def test_si_units_fast_step_certifies_and_matches_picos(monkeypatch, form):
    setup = observer_setup(compile_text(SI_RC % form))
    assert np.abs(setup.data.C).max() > 1e13
    seen = _captured(monkeypatch, setup.data, setup.settings)
    c, found, v, delta = seen["c"], seen["found"], seen["v"], seen["delta"]
    assert found.certified and found.solver["route"] == "eliminated"
    ours, values, said = obs._fixed_p_cvxopt(c, found, v, delta, obs.carried(found))
    by_picos = replace(c, settings=replace(c.settings, solver="cvxopt"))
    reference, _, _ = obs._fixed_p_picos(by_picos, found, v, delta, obs.carried(found))
    assert ours is not None and ours.certified, said
    assert reference is not None and reference.certified
    to_balanced = c.scaling.gain_to_balanced
    norm = np.linalg.norm(to_balanced(ours.L), 2)
    assert norm <= np.linalg.norm(to_balanced(found.L), 2) * (1 + RTOL)
    assert norm == pytest.approx(np.linalg.norm(to_balanced(reference.L), 2), rel=RTOL)
    if form == "direct":  # the LMI by hand in balanced coordinates, at the step's gain
        Ls = to_balanced(ours.L)
        beta = setup.settings.beta
        matrix = _balanced_direct_lmi(
            c.scaled, values.P, Ls, values.gamma, values.eps, beta, c.nonlinear
        )
        assert np.linalg.eigvalsh(matrix).max() < 0


def test_design_records_the_dense_route():
    found = design(random_plant(6, 5), Settings(form="direct", beta=BETA, lam=LAMBDA))
    assert found.certified
    assert found.least_norm["routes"] == {"fixed_p": "cvxopt"}
    assert found.least_norm["norm"] <= found.least_norm["norm_solved"] * (1 + RTOL)


def _failing(status, Ls=None):
    def step(*args, **kwargs):
        return eliminated.GainStep(status, Ls)

    return step


@pytest.mark.parametrize("how", ["no answer", "a gain that fails the check"])
def test_fallback_to_picos_when_the_dense_step_fails(monkeypatch, how):
    plant = random_plant(6, 5)
    settings = Settings(form="direct", beta=BETA, lam=LAMBDA)
    if how == "no answer":
        monkeypatch.setattr(eliminated, "least_norm_gain", _failing("error"))
    else:  # a huge gain: A - L C far from the LMI's region; the checks must refuse it
        huge = 1e6 * np.ones((plant.n, plant.outputs))
        monkeypatch.setattr(eliminated, "least_norm_gain", _failing("optimal", huge))
    found = design(plant, settings)
    assert found.certified
    assert found.least_norm["routes"] == {"fixed_p": "picos"}
    said = found.least_norm["steps"]["fixed_p"]
    assert "dense CVXOPT step before" in said
    if how != "no answer":
        assert "does not certify" in said
    assert np.linalg.norm(found.L, 2) < 1e5  # the huge gain was not used


def test_disabled_route_poses_the_step_in_picos():
    plant = random_plant(5, 5)
    eliminated.ENABLED = False
    try:
        found = design(plant, Settings(form="direct", beta=BETA, lam=LAMBDA))
    finally:
        eliminated.ENABLED = True
    assert found.certified and found.least_norm["routes"] == {"fixed_p": "picos"}
    assert "dense CVXOPT" not in found.least_norm["steps"]["fixed_p"]


def test_full_route_uses_the_dense_step_too():
    # a gain bound sends the solve to the full route; the fixed-P step is still the dense one
    plant = random_plant(5, 5)
    free = design(plant, Settings(form="direct", beta=BETA, lam=LAMBDA))
    bound = 2 * float(np.linalg.norm(free.L, 2))
    found = design(plant, replace(free.settings, gain_bound=bound))
    assert found.solver["route"] == "full"
    if found.certified:
        assert found.least_norm["routes"]["fixed_p"] == "cvxopt"
        assert np.linalg.norm(found.L, 2) <= bound * (1 + 1e-6)


def test_picos_step_with_cvxopt_takes_cholesky_alone(monkeypatch):
    """picos retries an undecided CVXOPT solve with LDL, which factors the whole KKT system
    densely (at n = 80 for more than ten minutes): the least-norm step posed in picos takes
    Cholesky alone. Here its Cholesky run is made to end undecided; no LDL run follows, and
    the solve's certified gain stays."""
    import cvxopt.solvers

    original = cvxopt.solvers.conelp
    calls: list[tuple[bool, str | None]] = []
    in_step = [False]

    def conelp(*args, **kwargs):
        result = original(*args, **kwargs)
        calls.append((in_step[0], kwargs.get("kktsolver")))
        return {**result, "status": "unknown"} if in_step[0] else result

    def step(*args, **kwargs):
        in_step[0] = True
        try:
            return solved_step(*args, **kwargs)
        finally:
            in_step[0] = False

    solved_step = obs._solved_step
    monkeypatch.setattr(cvxopt.solvers, "conelp", conelp)
    monkeypatch.setattr(obs, "_solved_step", step)
    monkeypatch.setattr(eliminated, "ENABLED", False)
    found = design(
        random_plant(5, 5), Settings(form="direct", beta=BETA, lam=LAMBDA, solver="cvxopt")
    )
    assert found.certified and found.solver["route"] == "full"
    assert [kkt for inside, kkt in calls if inside] == ["chol"]
    assert not found.least_norm["applied"]
    assert found.least_norm["steps"]["fixed_p"].startswith("not solved")
