"""The observer LMIs with the gain eliminated (projection lemma) against the full LMIs.

The references are the full LMIs of :mod:`bgc.synthesis.lmi` solved by picos (the route the
elimination replaces), the observer's independent checks on the recovered gain, and the
algebra of the lemma itself (the gain terms vanish on the bases, the dilated form's
condition on ker(Lambda) is the direct form's)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from bgc.synthesis import eliminated, farkas, observer
from bgc.synthesis import lmi as forms
from bgc.synthesis.observer import CERTIFIED, INFEASIBLE, Settings, design
from bgc.synthesis.scaling import balance

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from observer_synthesis import BETA, random_plant


def _full(plant, settings):
    eliminated.ENABLED = False
    try:
        return design(plant, settings)
    finally:
        eliminated.ENABLED = True


def _values(form, plant, rng, gamma):
    n, p = plant.n, plant.outputs
    m = rng.normal(size=(n, n))
    P = m @ m.T + np.eye(n)
    if form == "dilated":
        return forms.Values(
            P=P, gamma=gamma, eps=0.7, X=rng.normal(size=(n, n)), N=rng.normal(size=(n, p))
        )
    tau = 0.9 if form == "structured" else None
    return forms.Values(P=P, gamma=gamma, eps=0.7, Y=rng.normal(size=(n, p)), tau=tau)


@pytest.mark.parametrize("form", eliminated.FORMS)
@pytest.mark.parametrize("gamma", [0.3, None])
def test_structure_is_the_full_lmi_with_the_gain_split_off(form, gamma):
    # Psi + Gamma K Lambda + (Gamma K Lambda)^T is lmi.py's matrix, term by term
    plant = random_plant(5, 11)
    rng = np.random.default_rng(3)
    s = eliminated.structure(form, plant, 0.3, 0.2, gamma)
    v = _values(form, plant, rng, gamma if gamma is not None else np.array(0.45))  # 0-d: free
    scalars = {"eps": v.eps, "gamma": float(v.gamma), "tau": v.tau}
    K = np.hstack([v.X.T, v.N]) if form == "dilated" else v.Y
    term = s.Gamma @ K @ s.Lambda
    ours = s.psi(v.P, scalars) + term + term.T
    tau_free = form == "structured" and gamma is not None
    full = forms.assemble(
        forms.lmi(form, plant, v, 0.3, 0.2, forms.numpy_mul, True, tau_free), "numpy"
    )
    assert np.allclose(ours, full, atol=1e-12 * np.abs(full).max())
    # and the gain terms vanish on both bases
    problem = eliminated.eliminate(s, plant.n)
    for w in problem.bases:
        assert np.abs(w.T @ (term + term.T) @ w).max() <= 1e-10 * np.abs(term).max()


def _balanced_weights(scaled):
    tx, ty, td = scaled.scales()
    return eliminated.Weights(x=np.diag(tx * tx), y=np.diag(ty * ty), d=np.diag(td * td))


@pytest.mark.parametrize("form", eliminated.FORMS)
@pytest.mark.parametrize("gamma", [0.3, None])
def test_weights_give_the_balanced_lmi_the_full_route_poses(form, gamma):
    # on the balanced plant, with W_x = Tx^2, W_y = Ty^2, W_d = Td^2, the eliminated
    # structure is lmi.py's balanced matrix up to the congruence diag(Tx^-1) on the p row
    # (lmi.py writes e,p = Ps Tx^-1 and p,p = -I, the structure e,p = Ps and p,p = -Tx^2)
    plant = random_plant(5, 11)
    units = np.diag([1e3, 1.0, 1e-2, 40.0, 1.0])  # states in other units: non-trivial scales
    inv = np.linalg.inv(units)
    plant = forms.PlantData(
        **{
            **plant.__dict__,
            "A": inv @ plant.A @ units,
            "C": plant.C @ units * np.array([[1e2], [1e-1]]),
            "D2": plant.D2 * np.array([[1e2], [1e-1]]),
            "D1": inv @ plant.D1,
            "Q1": inv @ plant.Q1,
            "Q2": plant.Q2 * np.array([[1e2], [1e-1]]),
            "G": inv @ plant.G,
            "H": plant.H @ units,
        }
    )
    scaled, _ = balance(plant)
    tx, ty, _ = scaled.scales()
    assert len(set(tx)) > 1 and len(set(ty)) > 1  # the balancing did rescale
    rng = np.random.default_rng(4)
    s = eliminated.structure(form, scaled, 0.3, 0.2, gamma, True, _balanced_weights(scaled))
    v = _values(form, scaled, rng, gamma if gamma is not None else np.array(0.45))
    scalars = {"eps": v.eps, "gamma": float(v.gamma), "tau": v.tau}
    K = np.hstack([v.X.T, v.N]) if form == "dilated" else v.Y
    term = s.Gamma @ K @ s.Lambda
    ours = s.psi(v.P, scalars) + term + term.T
    d = np.eye(s.size)
    if "p" in dict(s.rows):
        rows = s.select("p").argmax(axis=1)
        d[rows, rows] = 1 / tx
    tau_free = form == "structured" and gamma is not None
    full = forms.assemble(
        forms.lmi(form, scaled, v, 0.3, 0.2, forms.numpy_mul, True, tau_free), "numpy"
    )
    assert np.allclose(d @ ours @ d, full, atol=1e-12 * np.abs(full).max())


@pytest.mark.parametrize("balanced", [False, True])
def test_dilated_condition_on_ker_lambda_is_the_direct_forms(balanced):
    # on ker(Lambda) of the dilated form x = A e + D1 d and C e + D2 d = 0: mapping the
    # direct form's kernel basis (rows e, p, d) there gives the direct form's matrix; in
    # balanced coordinates with the observer's weights too
    plant = random_plant(6, 5)
    weights = None
    if balanced:
        plant, _ = balance(plant)
        assert len(set(plant.scales()[0])) > 1  # the states rescaled
        weights = _balanced_weights(plant)
    rng = np.random.default_rng(8)
    dilated = eliminated.structure("dilated", plant, 0.3, 0.2, 0.2, weights=weights)
    direct = eliminated.structure("direct", plant, 0.3, 0.2, 0.2, weights=weights)
    w_dir, _ = eliminated.null_space(direct.Lambda)
    e, p, d = (direct.select(r) @ w_dir for r in ("e", "p", "d"))
    w_map = (
        dilated.select("e").T @ e
        + dilated.select("p").T @ p
        + dilated.select("x").T @ (plant.A @ e + plant.D1 @ d)
        + dilated.select("d").T @ d
    )
    assert np.abs(dilated.Lambda @ w_map).max() <= 1e-12 * np.abs(dilated.Lambda).max()
    m = rng.normal(size=(6, 6))
    P = m @ m.T
    a = w_map.T @ dilated.psi(P, {"eps": 0.4}) @ w_map
    b = w_dir.T @ direct.psi(P, {"eps": 0.4}) @ w_dir
    assert np.allclose(a, b, atol=1e-12 * np.abs(b).max())
    # and ker(Lambda) has the direct kernel's dimension: w_map spans it
    w_dil, _ = eliminated.null_space(dilated.Lambda)
    assert w_dil.shape[1] == w_dir.shape[1] == np.linalg.matrix_rank(w_map)


def _same_mu(fast, full):
    """mu^2 = eps of the eliminated route at most the full route's, and within solver
    accuracy of it. With the same margin delta the eliminated LMIs are a relaxation of the
    full one (the full LMI <= -delta I implies them <= -delta I on orthonormal bases), so
    their optimum is no higher, to a few delta (of the larger margin used, after a retry;
    the eliminated route poses 2 delta). Below by at most 1 %: Clarabel's "Solved" on the
    balanced full LMI stops above its optimum (direct form, n = 8, seed 2024: mu^2 0.02788
    against 0.02770, where the eliminated design's full LMI matrix is below -delta and
    every check passes, so 0.02770 is feasible for the full problem)."""
    strictness = max(fast.solver["strictness_used"], full.solver["strictness_used"])
    slack = 20 * strictness + 1e-7 * full.mu**2
    return fast.mu**2 <= full.mu**2 + slack and full.mu**2 - fast.mu**2 <= 1e-2 * full.mu**2 + slack


@pytest.mark.parametrize("n", [4, 8])
@pytest.mark.parametrize("form", eliminated.FORMS)
def test_same_mu_and_verdict_as_the_full_problem(form, n):
    plant = random_plant(n, 2024)
    settings = Settings(form=form, beta=BETA, lam=0.2)
    fast = design(plant, settings)
    full = _full(plant, settings)
    assert fast.solver["route"] == "eliminated"
    assert full.solver["route"] == "full"
    assert fast.status == full.status == CERTIFIED, (fast.reason, full.reason)
    assert all(c.passed for c in fast.checks)
    assert _same_mu(fast, full), (fast.mu, full.mu)


@pytest.mark.parametrize("form", ["dilated", "direct"])
def test_paper_objective_is_eliminated_too(form):
    plant = random_plant(5, 3)
    settings = Settings(form=form, objective="paper", beta=BETA, lam=0.2)
    fast, full = design(plant, settings), _full(plant, settings)
    assert fast.solver["route"] == "eliminated" and fast.certified, fast.reason
    assert full.certified
    # the objective eps - gamma (gamma alone is flat at this optimum: 1e-4 apart)
    assert fast.mu**2 - fast.gamma == pytest.approx(full.mu**2 - full.gamma, abs=1e-6)


def test_infeasibility_is_proven_by_a_verified_certificate_of_the_full_lmi():
    # gamma above 1/lambda - beta: the dilated form cannot hold (ERRATA 14); CVXOPT's Farkas
    # vector of the eliminated LMIs, mapped to the full LMI, passes bgc's own check of the
    # full system, and the full route (its own certificate) agrees
    plant = _infeasible_plant()
    settings = Settings(form="dilated", beta=BETA, lam=0.2)
    scaled, _ = balance(plant)
    s = eliminated.structure(
        "dilated", scaled, BETA, 0.2, 6.0 * 1.01, True, _balanced_weights(scaled)
    )
    alone = eliminated.solve(eliminated.eliminate(s, plant.n), {"eps": 1.0}, 1e-7, {"eps": 0.0})
    assert alone.status == "primal infeasible"  # the eliminated problem alone: no gain
    found = design(plant, settings)
    assert found.status == INFEASIBLE and found.solver["route"] == "eliminated"
    assert found.solver["certificate"]["verified"]
    assert found.solver["certificate"]["source"] == "cvxopt's duals on the eliminated LMIs"
    assert "Farkas certificate" in found.reason and "ERRATA 14" in found.reason
    full = _full(plant, settings)
    assert full.status == INFEASIBLE and full.solver["route"] == "full"
    assert full.solver["certificate"]["verified"]


def test_an_eliminated_certificate_that_does_not_verify_leaves_the_verdict_to_the_full_route(
    monkeypatch,
):
    # the same plant, the basis of ker Lambda turned out of the kernel (by 1e-3): the
    # eliminated LMIs on it are still infeasible and their certificate verifies on them, but
    # mapped to the full LMI its products with the gain terms are 1e-3, not round-off: the
    # full system's check refuses it, and the full route decides
    plant = _infeasible_plant()
    eliminate = eliminated.eliminate

    def turned(s, n):
        problem = eliminate(s, n)
        *rest, basis = problem.bases
        rng = np.random.default_rng(5)
        basis, _ = np.linalg.qr(basis + 1e-3 * rng.normal(size=basis.shape))
        return eliminated.Problem(s, (*rest, basis), problem.truncated, n)

    monkeypatch.setattr(eliminated, "eliminate", turned)
    found = design(plant, Settings(form="dilated", beta=BETA, lam=0.2))
    assert found.status == INFEASIBLE and found.solver["route"] == "full"


def test_above_the_certificate_limit_the_full_route_decides(monkeypatch):
    # the eliminated problem (7 variables) above CERTIFY_MAX_VARIABLES: no verdict from it
    monkeypatch.setattr(observer, "CERTIFY_MAX_VARIABLES", 6)
    found = design(_infeasible_plant(), Settings(form="dilated", beta=BETA, lam=0.2))
    assert found.status == INFEASIBLE and found.solver["route"] == "full"


def _infeasible_plant(n: int = 3):
    # gamma above 1/lambda - beta: the dilated form cannot hold (ERRATA 14)
    plant = random_plant(n, 2024)
    return forms.PlantData(**{**plant.__dict__, "G": plant.G * 60, "lipschitz": 6.0})


def _eliminated_infeasible(plant, gamma):
    scaled, _ = balance(plant)
    s = eliminated.structure("dilated", scaled, BETA, 0.2, gamma, True, _balanced_weights(scaled))
    problem = eliminated.eliminate(s, plant.n)
    found = eliminated.solve(problem, {"eps": 1.0}, 2e-7, {"eps": 0.0})
    assert found.status == "primal infeasible"
    candidate = [*found.duals, np.array([[found.extra["bound_duals"]["eps"]]])]
    return scaled, s, problem, candidate


def _full_factors(scaled, s, problem, factors):
    """The full system's factors from the eliminated ones (P, the LMI, eps): V_M = T [W_b
    V_b], T = Tx on the p row."""
    count = len(problem.bases)
    rows = dict(s.rows)
    t = np.concatenate(
        [scaled.scales()[0] if name == "p" else np.ones(size) for name, size in s.rows]
    )
    assert set(rows) == {"e", "p", "x", "d"}
    return [factors[count], t[:, None] * eliminated.lifted(problem, factors[:count]), factors[-1]]


def _plain_measures(system, factors):
    """margin and residual of Z = V V^T in plain float64 from the coefficient matrices (not
    farkas' svec sums): <Z_j, F_ji> entry by entry."""
    Z = [v @ v.T for v in factors]
    trace = sum(np.trace(z) for z in Z)
    c = sum(np.sum(z * b.constant) for z, b in zip(Z, system.blocks, strict=True))
    norm0 = np.sqrt(sum(np.sum(b.constant**2) for b in system.blocks))
    worst = 0.0
    for i in range(len(system.variables)):
        mats = [farkas.smat(b.coefficients[:, i].toarray().ravel(), b.size) for b in system.blocks]
        r = sum(np.sum(z * f) for z, f in zip(Z, mats, strict=True))
        norm = np.sqrt(sum(np.sum(f**2) for f in mats))
        if norm > 0:
            worst = max(worst, abs(r) / (norm * trace))
    return -c / (trace * norm0), worst


@pytest.mark.parametrize("form", eliminated.FORMS)
def test_the_eliminated_farkas_system_is_the_eliminated_lmis(form):
    # evaluated at a random P and scalars, the system's blocks are -W_b^T Psi W_b on each
    # basis (Psi from Structure.psi, not from the coefficient matrices), P, and the scalars
    plant = random_plant(4, 7)
    scaled, _ = balance(plant)
    s = eliminated.structure(form, scaled, BETA, 0.2, 0.3, True, _balanced_weights(scaled))
    problem = eliminated.eliminate(s, plant.n)
    system = eliminated.farkas_system(problem)
    rng = np.random.default_rng(2)
    z = rng.normal(size=len(system.variables))
    n = plant.n
    iu, ju = np.triu_indices(n)
    P = np.zeros((n, n))
    P[iu, ju] = P[ju, iu] = z[: len(iu)]
    scalars = dict(zip(s.scalars, z[len(iu) :], strict=True))
    psi = s.psi(P, scalars)
    expected = [-w.T @ psi @ w for w in problem.bases] + [P]
    expected += [np.array([[scalars[name]]]) for name in s.scalars]
    assert [b.name for b in system.blocks[len(problem.bases) :]] == ["P", *s.scalars]
    for block, want in zip(system.blocks, expected, strict=True):
        value = block.constant + farkas.smat(block.coefficients @ z, block.size)
        assert np.allclose(value, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_the_eliminated_certificate_verifies_there_and_maps_to_a_full_certificate():
    # CVXOPT's Farkas vector of the eliminated LMIs is verified on the eliminated system (svec
    # P and eps: 7 variables, where the full system has 22), mapped to the full LMI and
    # measured there as it is; the plain float64 sums over the coefficient matrices agree
    # (margin 1e-2, residual at round-off, on the gain variables too), and the full route's
    # own check (the auxiliary problem on the full system) finds the system infeasible too
    plant = _infeasible_plant()
    scaled, s, problem, candidate = _eliminated_infeasible(plant, 6.0 * 1.01)
    reduced = eliminated.farkas_system(problem)
    assert len(reduced.variables) == 7
    first = farkas.verify(reduced, candidate, "cvxopt")
    assert first.verified, first.detail
    full = farkas.lmi_system(scaled, "dilated", BETA, 0.2, 6.0 * 1.01, True, False)
    assert len(full.variables) == 22 and [b.name for b in full.blocks] == ["P", "lmi", "eps"]
    factors = _full_factors(scaled, s, problem, first.factors)
    proof = farkas.measure(full, factors, "mapped")
    assert proof.verified and proof.radius > 1e12, proof.detail
    margin, residual = _plain_measures(full, factors)
    assert margin == pytest.approx(proof.margin, rel=1e-9)
    assert residual <= 1e-14 and proof.residual <= 1e-14
    assert farkas.certify(full, []).verified  # the full route's own certificate


def test_a_wrong_multiplier_is_not_a_full_certificate():
    # the verified mapped certificate spoilt: its LMI factor moved by 1e-6 (the equalities
    # then fail by 1e-6 against a margin of 1e-2), or a random semidefinite multiplier: the
    # full system's check refuses both, as the plain sums say
    plant = _infeasible_plant()
    scaled, s, problem, candidate = _eliminated_infeasible(plant, 6.0 * 1.01)
    first = farkas.verify(eliminated.farkas_system(problem), candidate, "cvxopt")
    full = farkas.lmi_system(scaled, "dilated", BETA, 0.2, 6.0 * 1.01, True, False)
    factors = _full_factors(scaled, s, problem, first.factors)
    rng = np.random.default_rng(3)
    moved = [factors[0], factors[1] + 1e-6 * rng.normal(size=factors[1].shape), factors[2]]
    random = [rng.normal(size=(b.size, b.size)) for b in full.blocks]
    for spoilt in (moved, random):
        proof = farkas.measure(full, spoilt, "spoilt")
        margin, residual = _plain_measures(full, spoilt)
        assert not proof.verified
        assert not (margin > 0 and margin / residual >= farkas.RADIUS_MIN)
    assert _plain_measures(full, moved)[1] > 1e-9


def test_a_basis_out_of_the_kernel_is_caught_on_the_full_system():
    # the eliminated LMI on a basis turned out of ker Lambda by 1e-3: its certificate verifies
    # on that eliminated system, but mapped to the full LMI the residuals on the gain
    # variables (2 Gamma^T Z Lambda^T) are of order 1e-3, and the check on the full system
    # refuses it: the proof does not rest on the bases
    plant = _infeasible_plant()
    scaled, s, problem, _ = _eliminated_infeasible(plant, 6.0 * 1.01)
    *rest, basis = problem.bases
    basis, _ = np.linalg.qr(basis + 1e-3 * np.random.default_rng(5).normal(size=basis.shape))
    turned = eliminated.Problem(s, (*rest, basis), problem.truncated, plant.n)
    found = eliminated.solve(turned, {"eps": 1.0}, 2e-7, {"eps": 0.0})
    assert found.status == "primal infeasible"
    candidate = [*found.duals, np.array([[found.extra["bound_duals"]["eps"]]])]
    first = farkas.verify(eliminated.farkas_system(turned), candidate, "cvxopt")
    assert first.verified, first.detail
    full = farkas.lmi_system(scaled, "dilated", BETA, 0.2, 6.0 * 1.01, True, False)
    factors = _full_factors(scaled, s, turned, first.factors)
    proof = farkas.measure(full, factors, "turned")
    assert not proof.verified and proof.residual > 1e-6, proof.detail
    assert _plain_measures(full, factors)[1] > 1e-6


def test_a_larger_infeasible_plant_gets_its_verdict_from_the_eliminated_route():
    # the benchmark's random plant at n = 24 (dilated form): the full system has 924
    # variables, the eliminated one 301; its certificate's margin is 1.5e-6 of the constant
    # part, and verifies on the full system with a radius above 1e10
    found = design(random_plant(24, 2024), Settings(form="dilated", beta=BETA, lam=0.2))
    assert found.status == INFEASIBLE and found.solver["route"] == "eliminated", found.reason
    certificate = found.solver["certificate"]
    assert certificate["verified"] and certificate["radius"] >= farkas.RADIUS_MIN
    assert certificate["margin"] > 0 and certificate["residual"] < 1e-15


def test_badly_scaled_units_same_mu_as_the_full_route():
    # states and outputs in units 1e-2 .. 10 apart: the route runs on the balanced plant
    plant = random_plant(6, 7)
    # (phi = G psi(H x) enters the last state and reads the first: those keep their units, so
    # the Lipschitz bounds stay 0.1 and 1)
    # (balance() then picks Tx from 2^0 to 2^8 and Ty 2^3, 2^-3)
    units = np.diag([1.0, 10.0, 0.1, 4.0, 0.25, 1.0])
    inv = np.linalg.inv(units)
    out = np.array([[10.0], [0.1]])
    plant = forms.PlantData(
        **{
            **plant.__dict__,
            "A": inv @ plant.A @ units,
            "C": plant.C @ units * out,
            "D2": plant.D2 * out,
            "D1": inv @ plant.D1,
            "Q1": inv @ plant.Q1,
            "Q2": plant.Q2 * out,
            "G": inv @ plant.G,
            "H": plant.H @ units,
        }
    )
    for form in ("direct", "structured"):
        settings = Settings(form=form, beta=BETA, lam=0.2)
        fast, full = design(plant, settings), _full(plant, settings)
        assert fast.solver["route"] == "eliminated", fast.reason
        assert fast.certified and full.certified, (fast.reason, full.reason)
        assert _same_mu(fast, full), (fast.mu, full.mu)
        assert fast.least_norm["steps"]  # the least-norm step ran on this route too


def test_nearly_dependent_outputs_still_certify():
    # the second output is the first plus 1e-13 of noise: a rank decision
    plant = random_plant(6, 4)
    c = plant.C.copy()
    c[1] = c[0] + 1e-11 * np.random.default_rng(1).normal(size=c.shape[1])
    d2 = plant.D2.copy()
    d2[1] = d2[0]
    plant = forms.PlantData(**{**plant.__dict__, "C": c, "D2": d2})
    scaled, _ = balance(plant)
    for form in ("direct", "dilated"):
        s = eliminated.structure(
            form, scaled, BETA, 0.2, 0.1 * 1.01, True, _balanced_weights(scaled)
        )
        assert eliminated.eliminate(s, plant.n).truncated  # the rank decision on the balanced C
        found = design(plant, Settings(form=form, beta=BETA, lam=0.2))
        full = _full(plant, Settings(form=form, beta=BETA, lam=0.2))
        assert found.status == full.status
        if found.certified:
            assert all(c.passed for c in found.checks)
            assert _same_mu(found, full), (found.mu, full.mu)


def test_weights_are_a_congruence_of_the_identity_case():
    # states in other units, x = T x_s: the LMI posed on (A_s, C_s, D1_s) with W_x = T^T T
    # and gamma fixed has the same mu (the margin delta aside)
    plant = random_plant(5, 9)
    T = np.diag([1.0, 10.0, 0.1, 3.0, 0.5])
    Ti = np.linalg.inv(T)
    scaled = forms.PlantData(
        A=Ti @ plant.A @ T,
        C=plant.C @ T,
        D1=Ti @ plant.D1,
        D2=plant.D2,
        Q1=Ti @ plant.Q1,
        Q2=plant.Q2,
        G=Ti @ plant.G,
        H=plant.H @ T,
        lipschitz=plant.lipschitz,
        psi_lipschitz=plant.psi_lipschitz,
    )
    gamma = 0.1 * 1.01
    mus = []
    for data, weights in ((plant, None), (scaled, eliminated.Weights(x=T.T @ T))):
        s = eliminated.structure("direct", data, BETA, 0.2, gamma, weights=weights)
        problem = eliminated.eliminate(s, data.n)
        found = eliminated.solve(problem, {"eps": 1.0}, 1e-9, {"eps": 0.0})
        assert found.status == "optimal"
        mus.append(math.sqrt(found.scalars["eps"]))
        _, worst = eliminated.recover_gain(s, found.P, found.scalars)
        assert worst < 0
    assert mus[0] == pytest.approx(mus[1], rel=1e-5)


@pytest.mark.parametrize(
    "settings",
    [Settings(form="direct", beta=BETA, gain_bound=1e3), Settings(form="printed", beta=BETA)],
)
def test_settings_the_elimination_does_not_cover_go_to_the_full_route(settings):
    # a gain bound (an LMI in Y besides the main one) and the printed form (no solution,
    # ERRATA 13) are not eliminated: the full LMI answers
    found = design(random_plant(4, 2024), settings)
    assert found.solver["route"] == "full" and "variables" not in found.solver
