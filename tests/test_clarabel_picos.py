"""The Clarabel interface for picos against picos' built-in CVXOPT interface.

Every random instance is built so that its status is known in advance: feasible and bounded
ones from a strictly feasible point and a strictly dual-feasible objective, infeasible ones
from contradictory constraints, unbounded ones from a recession direction along which the
objective decreases. Both backends must agree on the status and, for bounded instances, on
the optimal value, the (generically unique) primal solution and the duals. Clarabel's
infeasibility certificates, its unboundedness rays and its duals are also checked directly.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from typing import Any

import clarabel
import cvxopt
import numpy as np
import picos
import pytest

from bgc.synthesis.clarabel_picos import (
    ClarabelSolver,
    SolveOutcome,
    smat,
    solve_safely,
    svec_operator,
)

SEEDS = [0, 1, 2]
BACKENDS: list[Any] = [ClarabelSolver, "cvxopt"]
REL = 1e-5  # relative tolerance on optimal values
SOL = 1e-4  # absolute tolerance on residuals and on known solutions
NEAR = 1e-3  # relative distance allowed between the two backends' solutions and duals
FEAS = 1e-6  # tolerance on constraint violation and eigenvalues


def near(ours: np.ndarray, ref: np.ndarray) -> bool:
    """Whether two solutions agree to ``NEAR`` relative to the reference's size (at least 1).

    Interior-point solutions of degenerate-looking (but uniquely solvable) SDPs are accurate
    only to about the square root of the solver tolerance, hence the relative measure.
    """
    return bool(np.linalg.norm(ours - ref) <= NEAR * max(1.0, float(np.linalg.norm(ref))))


def solve_both(problem: picos.Problem, *exprs: Any) -> dict[str, tuple[SolveOutcome, list]]:
    """Solve with both backends; keep each outcome and a copy of each expression's value."""
    results = {}
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.error is None, outcome.error
        values = [np.array(e.value, dtype=float) for e in exprs]
        results[outcome.backend] = (outcome, values)
    return results


def duals_of(problem: picos.Problem) -> list[np.ndarray]:
    """The duals of the problem's constraints, as flat float arrays."""
    return [np.ravel(np.array(c.dual, dtype=float)) for c in problem.constraints.values()]


def min_slack(constraint: Any) -> float:
    """picos' slack of a constraint: >= 0 iff it holds (the least eigenvalue for an LMI)."""
    slack = np.array(constraint.slack, dtype=float)
    if isinstance(constraint, picos.constraints.LMIConstraint):
        return float(np.linalg.eigvalsh(slack).min())
    return float(slack.min())


def clarabel_data(problem: picos.Problem) -> tuple[dict, Any]:
    """Clarabel's ``(q, A, b, cones)`` and raw solution after a Clarabel solve."""
    solver = problem.strategy.solver
    assert isinstance(solver, ClarabelSolver)
    return solver.int, problem.last_solution.info["clarabel_solution"]


def dual_cone_members(data: dict, z: np.ndarray) -> bool:
    """Whether ``z`` lies (within tolerance) in the dual of Clarabel's cone product."""
    scale = FEAS * max(1.0, float(np.linalg.norm(z)))
    row = 0
    for kind, size in data["cones"]:
        dim = size * (size + 1) // 2 if kind == "psd" else size
        part = z[row : row + dim]
        row += dim
        if kind == "nonneg" and part.min() < -scale:
            return False
        if kind == "soc" and part[0] < np.linalg.norm(part[1:]) - scale:
            return False
        if kind == "psd" and np.linalg.eigvalsh(smat(part, size)).min() < -scale:
            return False
    return row == len(z)


def assert_farkas_certificate(problem: picos.Problem) -> None:
    """Check Clarabel's proof of infeasibility: ``A^T z = 0``, ``b^T z < 0``, ``z in K*``."""
    data, result = clarabel_data(problem)
    z = np.asarray(result.z)
    z = z / np.linalg.norm(z)
    assert np.linalg.norm(data["A"].T @ z) < FEAS
    assert data["b"] @ z < -1e-3
    assert dual_cone_members(data, z)


# --------------------------------------------------------------------------- generators


def lp_feasible(rng: np.random.Generator) -> tuple[picos.Problem, picos.RealVariable]:
    """min c'x s.t. A x <= b, E x = f, x >= -10: interior point x0, c = -A' lam, lam > 0."""
    n, m = 5, 12
    x0 = rng.normal(size=n)
    a = rng.normal(size=(m, n))
    b = a @ x0 + rng.uniform(0.5, 1.5, size=m)
    e = rng.normal(size=(1, n))
    c = -a.T @ rng.uniform(0.5, 1.5, size=m) + e.T @ rng.normal(size=1)
    x = picos.RealVariable("x", n, lower=-10)
    problem = picos.Problem()
    problem += a * x <= b
    problem += e * x == e @ x0
    problem.minimize = c * x
    return problem, x


def lp_infeasible(rng: np.random.Generator) -> picos.Problem:
    """Random rows plus the contradiction g'x <= -1 and g'x >= 1, all in a box.

    The box keeps the dual feasible, so "infeasible" is the only correct verdict (without
    it a random objective can make the dual infeasible too, and "unbounded" is as valid).
    """
    n = 4
    x = picos.RealVariable("x", n, lower=-5, upper=5)
    g = rng.normal(size=n)
    problem = picos.Problem()
    problem += rng.normal(size=(6, n)) * x <= 1
    problem += g * x <= -1
    problem += g * x >= 1
    problem.minimize = rng.normal(size=n) * x
    return problem


def lp_unbounded(rng: np.random.Generator) -> tuple[picos.Problem, picos.RealVariable, Any]:
    """Rows with a'd < 0 for a direction d, objective with c'd = -1, feasible at 0; and the
    test of a ray: in the recession cone, and the objective decreases along it."""
    n, m = 4, 8
    d = rng.normal(size=n)
    a = rng.normal(size=(m, n))
    a -= np.outer(a @ d + rng.uniform(0.5, 1.5, size=m), d) / (d @ d)
    g = rng.normal(size=n)
    c = g - (g @ d + 1.0) * d / (d @ d)
    x = picos.RealVariable("x", n)
    problem = picos.Problem()
    problem += a * x <= 1
    problem.minimize = c * x
    return problem, x, lambda ray: (a @ np.ravel(ray)).max() < FEAS and c @ np.ravel(ray) < -1e-3


def socp_feasible(rng: np.random.Generator) -> tuple[picos.Problem, picos.RealVariable]:
    """Linear objective over two SOCs, a rotated cone and a ball, all strict at x0."""
    n = 4
    x0 = 0.3 * rng.normal(size=n)
    x = picos.RealVariable("x", n)
    problem = picos.Problem()
    for _ in range(2):
        a, b, c = rng.normal(size=(3, n)), rng.normal(size=3), rng.normal(size=n)
        d = np.linalg.norm(a @ x0 + b) - c @ x0 + 1.0
        problem += abs(a * x + b) <= c * x + d
    w, w0 = rng.normal(size=(2, n)), rng.normal(size=2)
    u0 = np.linalg.norm(w @ x0 + w0) + 1.0  # u(x0) = v(x0) = u0 > ||w(x0)||
    g, h = rng.normal(size=(2, n))
    u, v = g * x + (u0 - g @ x0), h * x + (u0 - h @ x0)
    problem += (u // v // (w * x + w0)) << picos.RotatedSecondOrderCone()
    problem += abs(x) <= 3.0
    problem.minimize = rng.normal(size=n) * x
    return problem, x


def socp_infeasible(rng: np.random.Generator) -> picos.Problem:
    """Two unit balls whose centres are 3 apart."""
    n = 3
    p, u = rng.normal(size=(2, n))
    q = p + 3.0 * u / np.linalg.norm(u)
    x = picos.RealVariable("x", n)
    problem = picos.Problem()
    problem += abs(x - p) <= 1
    problem += abs(x - q) <= 1
    problem.minimize = rng.normal(size=n) * x
    return problem


def socp_unbounded(rng: np.random.Generator) -> tuple[picos.Problem, picos.RealVariable, Any]:
    """||A x + b|| <= c'x + d with A d_ = 0, c'd_ > 0 and an objective with f'd_ = -1.

    ``A`` has ``n - 1`` rows, so that ``[c'; A]`` has full column rank: the problem has no
    lineality space (CVXOPT needs that, and otherwise fails or spins on such instances). And
    the test of a ray, as for the LP.
    """
    n = 4
    k = n - 1
    a = rng.normal(size=(k, n))
    direction = np.linalg.svd(a)[2][-1]
    c = rng.normal(size=n)
    c += (abs(c @ direction) + 1.0 - c @ direction) * direction
    b = rng.normal(size=k)
    g = rng.normal(size=n)
    f = g - (g @ direction + 1.0) * direction
    x = picos.RealVariable("x", n)
    problem = picos.Problem()
    problem += abs(a * x + b) <= c * x + np.linalg.norm(b) + 1.0
    problem.minimize = f * x

    def recedes(ray: np.ndarray) -> bool:
        ray = np.ravel(ray)
        return bool(np.linalg.norm(a @ ray) <= c @ ray + FEAS and f @ ray < -1e-3)

    return problem, x, recedes


def random_symmetric(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random symmetric matrix."""
    g = rng.normal(size=(n, n))
    return (g + g.T) / 2


def sdp_feasible(rng: np.random.Generator) -> tuple[picos.Problem, Any, list, np.ndarray]:
    """min <C, X> s.t. <A_i, X> = <A_i, X0>, X >= 0 with X0 > 0 and C = sum y_i A_i + S0."""
    n, m = 4, 3
    g = rng.normal(size=(n, n))
    x0 = g @ g.T + np.eye(n)
    mats = [random_symmetric(rng, n) for _ in range(m)]
    h = rng.normal(size=(n, n))
    cost = sum(y * a for y, a in zip(rng.normal(size=m), mats, strict=True)) + h @ h.T + np.eye(n)
    x = picos.SymmetricVariable("X", n)
    problem = picos.Problem()
    problem += x >> 0
    for a in mats:
        problem += (picos.Constant(a) | x) == float(np.sum(a * x0))
    problem.minimize = picos.Constant(cost) | x
    return problem, x, mats, cost


def sdp_infeasible(rng: np.random.Generator) -> picos.Problem:
    """X >= 0 with <G, X> = -1 for a positive definite G."""
    n = 3
    h = rng.normal(size=(n, n))
    x = picos.SymmetricVariable("X", n)
    problem = picos.Problem()
    problem += x >> 0
    problem += (picos.Constant(h @ h.T + np.eye(n)) | x) == -1
    problem += (picos.Constant(random_symmetric(rng, n)) | x) <= 1
    problem.minimize = picos.trace(x)
    return problem


def sdp_unbounded(rng: np.random.Generator) -> tuple[picos.Problem, Any, Any]:
    """min -<r r', X> over X >= 0 with <A_i, X> fixed and <A_i, r r'> = 0, feasible at I; and
    the test of a ray, as for the LP."""
    n, m = 4, 3
    r = rng.normal(size=n)
    ray = np.outer(r, r)
    mats = []
    for _ in range(m):
        a = random_symmetric(rng, n)
        mats.append(a - np.sum(a * ray) / np.sum(ray * ray) * ray)
    x = picos.SymmetricVariable("X", n)
    problem = picos.Problem()
    problem += x >> 0
    for a in mats:
        problem += (picos.Constant(a) | x) == float(np.trace(a))
    problem.minimize = -(picos.Constant(ray) | x)

    def recedes(direction: np.ndarray) -> bool:
        psd = np.linalg.eigvalsh(direction).min() > -FEAS
        return (
            psd
            and max(abs(np.sum(a * direction)) for a in mats) < FEAS
            and -np.sum(ray * direction) < -1e-3
        )

    return problem, x, recedes


def stable_matrix(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random Hurwitz matrix: Gaussian, shifted left past its spectral abscissa."""
    m = rng.normal(size=(n, n))
    return m - (np.linalg.eigvals(m).real.max() + 0.5) * np.eye(n)


def lyapunov_feasibility(seed: int, n: int) -> tuple[picos.Problem, np.ndarray, Any]:
    """Find P >= 1e-3 I with A'P + PA <= -1e-3 I for a stable A (no objective)."""
    a = stable_matrix(np.random.default_rng(seed), n)
    p = picos.SymmetricVariable("P", n)
    problem = picos.Problem()
    problem += p >> 1e-3 * np.eye(n)
    problem += a.T * p + p * a << -1e-3 * np.eye(n)
    return problem, a, p


# --------------------------------------------------------------------------- layout


def test_svec_operator_matches_clarabel_layout_and_trace_product() -> None:
    rng = np.random.default_rng(7)
    n = 4
    m, k = random_symmetric(rng, n), random_symmetric(rng, n)
    t = svec_operator(n)
    tm = t @ m.ravel(order="F")
    expected = [m[i, j] if i == j else np.sqrt(2) * m[i, j] for j in range(n) for i in range(j + 1)]
    assert np.allclose(tm, expected)
    assert np.isclose(tm @ (t @ k.ravel(order="F")), np.trace(m @ k))
    assert np.allclose(smat(tm, n), m)


# --------------------------------------------------------------------------- LP


@pytest.mark.parametrize("seed", SEEDS)
def test_lp_feasible_agrees_with_cvxopt(seed: int) -> None:
    problem, x = lp_feasible(np.random.default_rng(seed))
    results = solve_both(problem, x)
    (ours, [x_ours]), (ref, [x_ref]) = results["clarabel"], results["cvxopt"]
    assert ours.optimal and ref.optimal
    assert ours.value == pytest.approx(ref.value, rel=REL)
    assert near(x_ours, x_ref)


@pytest.mark.parametrize("seed", SEEDS)
def test_lp_duals_agree_with_cvxopt_and_satisfy_kkt(seed: int) -> None:
    problem, x = lp_feasible(np.random.default_rng(seed))
    per_backend = {}
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        per_backend[outcome.backend] = (outcome.value, duals_of(problem), np.ravel(x.value))
    for ours, ref in zip(per_backend["clarabel"][1], per_backend["cvxopt"][1], strict=True):
        assert near(ours, ref)
    value, (lam, nu), xv = per_backend["clarabel"]
    ineq, eq = problem.constraints.values()
    a = np.array(ineq.lhs.factor_out(x)[0].value)
    b = np.ravel(ineq.rhs.value)
    e = np.array(eq.lhs.factor_out(x)[0].value)
    f = np.ravel(eq.rhs.value)
    c = np.ravel(problem.objective.function.factor_out(x)[0].value)
    bound = xv > -10 + 1e-6  # the bound x >= -10 must be inactive for this identity
    assert bound.all()
    assert lam.min() > -FEAS
    assert np.allclose(c + a.T @ lam - e.T @ nu, 0, atol=SOL)  # stationarity
    assert np.allclose(lam * (b - a @ xv), 0, atol=SOL)  # complementary slackness
    assert value == pytest.approx(-b @ lam + f @ nu, rel=REL)  # strong duality


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("infeasible", [lp_infeasible, socp_infeasible, sdp_infeasible])
def test_infeasible(infeasible: Any, seed: int) -> None:
    problem = infeasible(np.random.default_rng(seed))
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.problem_status == "infeasible", outcome
        assert outcome.value is None
        if backend is ClarabelSolver:
            assert_farkas_certificate(problem)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("unbounded", [lp_unbounded, socp_unbounded, sdp_unbounded])
def test_unbounded_with_ray(unbounded: Any, seed: int) -> None:
    problem, x, recedes = unbounded(np.random.default_rng(seed))
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.problem_status == "unbounded", outcome
        if backend is ClarabelSolver:
            value = np.array(x.value, dtype=float)
            assert recedes(value / np.linalg.norm(value))


# --------------------------------------------------------------------------- SOCP


@pytest.mark.parametrize("seed", SEEDS)
def test_socp_feasible_agrees_with_cvxopt(seed: int) -> None:
    problem, x = socp_feasible(np.random.default_rng(seed))
    results = {}
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.optimal, outcome
        results[outcome.backend] = (outcome.value, np.ravel(x.value), duals_of(problem))
        for constraint in problem.constraints.values():
            assert min_slack(constraint) > -FEAS
    (v_ours, x_ours, d_ours), (v_ref, x_ref, d_ref) = results["clarabel"], results["cvxopt"]
    assert v_ours == pytest.approx(v_ref, rel=REL)
    assert near(x_ours, x_ref)
    assert [type(c).__name__ for c in problem.constraints.values()].count("RSOCConstraint") == 1
    for ours, ref in zip(d_ours, d_ref, strict=True):  # includes the rotated cone's dual
        assert near(ours, ref)


def test_rotated_cone_alone_agrees_with_cvxopt() -> None:
    """max z s.t. z^2 <= u v (rotated cone), u + 2 v <= 2: optimum 1/sqrt(2) at u = 1."""
    u, v, z = picos.RealVariable("u"), picos.RealVariable("v"), picos.RealVariable("z")
    problem = picos.Problem()
    problem += (u // v // z) << picos.RotatedSecondOrderCone()
    problem += u + 2 * v <= 2
    problem.maximize = z
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.value == pytest.approx(np.sqrt(0.5), rel=REL)
        assert np.allclose([u.value, v.value, z.value], [1, 0.5, np.sqrt(0.5)], atol=SOL)
        cone, budget = duals_of(problem)  # dual in picos' (u, v, z) coordinates
        assert np.allclose(cone, [np.sqrt(2) / 4, np.sqrt(2) / 2, -1], atol=SOL)
        assert np.allclose(budget, np.sqrt(2) / 4, atol=SOL)


# --------------------------------------------------------------------------- SDP


@pytest.mark.parametrize("seed", SEEDS)
def test_sdp_feasible_agrees_with_cvxopt_and_duals_certify(seed: int) -> None:
    problem, x, mats, cost = sdp_feasible(np.random.default_rng(seed))
    results = {}
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.optimal, outcome
        xv = np.array(x.value)
        assert np.linalg.eigvalsh(xv).min() > -FEAS
        for constraint in problem.constraints.values():
            assert min_slack(constraint) > -FEAS
        results[outcome.backend] = (outcome.value, xv, duals_of(problem))
    (v_ours, x_ours, d_ours), (v_ref, x_ref, _) = results["clarabel"], results["cvxopt"]
    assert v_ours == pytest.approx(v_ref, rel=REL)
    assert near(x_ours, x_ref)
    z, nus = d_ours[0].reshape(x_ours.shape), [d.item() for d in d_ours[1:]]
    assert np.allclose(z, z.T)
    assert np.linalg.eigvalsh(z).min() > -FEAS  # dual slack is PSD
    residual = cost - sum(nu * a for nu, a in zip(nus, mats, strict=True)) - z
    assert np.abs(residual).max() < SOL  # stationarity: C - sum nu_i A_i = Z
    assert abs(np.sum(z * x_ours)) < SOL * max(1.0, abs(v_ours))  # complementarity


@pytest.mark.parametrize("seed", SEEDS)
def test_lyapunov_lmi_4x4(seed: int) -> None:
    """Find P > 0 with A'P + PA < 0 for a stable A, minimising trace(P) for a unique value."""
    a = stable_matrix(np.random.default_rng(seed), 4)
    p = picos.SymmetricVariable("P", 4)
    problem = picos.Problem()
    problem += p >> np.eye(4)
    problem += a.T * p + p * a << -np.eye(4)
    problem.minimize = picos.trace(p)
    values = {}
    for backend in BACKENDS:
        outcome = solve_safely(problem, backend)
        assert outcome.optimal, outcome
        pv = np.array(p.value)
        assert np.allclose(pv, pv.T)
        assert np.linalg.eigvalsh(pv).min() > 1 - FEAS
        assert np.linalg.eigvalsh(a.T @ pv + pv @ a).max() < -1 + FEAS
        values[outcome.backend] = outcome.value
    assert values["clarabel"] == pytest.approx(values["cvxopt"], rel=REL)


def test_lyapunov_feasibility_problem_without_objective() -> None:
    problem, a, p = lyapunov_feasibility(11, 4)
    solution = problem.solve(ad_hoc_solver=ClarabelSolver)
    assert solution.solver == "clarabel"
    pv = np.array(p.value)
    assert np.linalg.eigvalsh(pv).min() > 0
    assert np.linalg.eigvalsh(a.T @ pv + pv @ a).max() < 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_feasibility_problem_through_solve_safely_has_no_value(backend: Any) -> None:
    problem, a, p = lyapunov_feasibility(12, 3)
    outcome = solve_safely(problem, backend)
    assert outcome.error is None and outcome.optimal and outcome.value is None
    pv = np.array(p.value)
    assert np.linalg.eigvalsh(a.T @ pv + pv @ a).max() < 0


def test_complex_lmi_through_picos_real_conversion() -> None:
    """min Re <H, Z> s.t. Z >= 0 Hermitian, tr Z = 1: the smallest eigenvalue of H."""
    rng = np.random.default_rng(5)
    g = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    h = g + g.conj().T
    z = picos.HermitianVariable("Z", 3)
    problem = picos.Problem()
    problem += z >> 0
    problem += picos.trace(z) == 1
    problem.minimize = (picos.Constant(h) | z).real
    outcome = solve_safely(problem, ClarabelSolver)
    assert outcome.optimal
    assert outcome.value == pytest.approx(np.linalg.eigvalsh(h)[0], rel=REL)


def test_quadratic_objective_via_picos_reformulation() -> None:
    """picos turns the objective into a rotated cone first (which needs ``penalty``)."""
    rng = np.random.default_rng(3)
    m = rng.normal(size=(5, 3))
    w = picos.RealVariable("w", 3)
    problem = picos.Problem()
    problem += w >= -0.2
    problem.minimize = abs(m * w - 1) ** 2
    results = solve_both(problem, w)
    (ours, [w_ours]), (ref, [w_ref]) = results["clarabel"], results["cvxopt"]
    assert ours.value == pytest.approx(ref.value, rel=1e-4)
    assert near(w_ours, w_ref)
    dualized = solve_safely(problem, ClarabelSolver, dualize=True)
    assert dualized.value == pytest.approx(ref.value, rel=1e-4)


# --------------------------------------------------------------------------- selection, statuses


def test_selection_through_options_and_plain_solver_name_is_rejected() -> None:
    problem, _ = lp_feasible(np.random.default_rng(0))
    with pytest.raises(ValueError):
        problem.solve(solver="clarabel")
    problem.options.ad_hoc_solver = ClarabelSolver
    assert problem.solve().solver == "clarabel"
    assert problem.last_solution.info["clarabel_status"] == "Solved"


def test_iteration_limit_is_premature() -> None:
    problem, _ = socp_feasible(np.random.default_rng(0))
    for solver, options in (
        (ClarabelSolver, {"max_iterations": 2}),
        (ClarabelSolver.with_settings(max_iter=2), {}),
    ):
        outcome = solve_safely(problem, solver, **options)
        assert outcome.primal_status == "premature"
        assert outcome.problem_status == "unknown"
        assert outcome.solution.info["clarabel_status"] == "MaxIterations"


def test_with_settings_checks_names_and_values() -> None:
    with pytest.raises(ValueError, match="no setting"):
        ClarabelSolver.with_settings(not_a_setting=1)
    with pytest.raises(TypeError):
        ClarabelSolver.with_settings(max_iter="many")
    tight = ClarabelSolver.with_settings(max_iter=50).with_settings(verbose=False)
    assert dict(tight.clarabel_settings) == {"max_iter": 50, "verbose": False}
    assert dict(ClarabelSolver.clarabel_settings) == {}


def test_unsupported_problems_are_refused_clearly() -> None:
    y = picos.IntegerVariable("y", 2)
    problem = picos.Problem()
    problem += y <= 1.5
    problem.maximize = picos.sum(y)
    outcome = solve_safely(problem, ClarabelSolver)
    assert outcome.primal_status == "failure"
    assert isinstance(outcome.error, picos.SolutionFailure)
    assert "Clarabel does not support" in str(outcome.error.__cause__)


def test_clarabel_exception_becomes_failure_status(monkeypatch: pytest.MonkeyPatch) -> None:
    def explode(*args: Any, **kwargs: Any) -> None:
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(clarabel, "DefaultSolver", explode)
    problem, _ = lp_feasible(np.random.default_rng(0))
    solution = problem.solve(ad_hoc_solver=ClarabelSolver, primals=None)
    assert solution.primalStatus == "empty"  # no primal values came back
    assert solution.problemStatus == "unknown"
    assert solution.info["clarabel_status"] == "Exception"
    assert isinstance(solution.info["clarabel_error"], ZeroDivisionError)
    outcome = solve_safely(problem, ClarabelSolver)  # the default primals=True path
    assert outcome.error is None and not outcome.optimal


def test_solve_safely_catches_backend_exceptions(monkeypatch: pytest.MonkeyPatch) -> None:
    def explode(*args: Any, **kwargs: Any) -> None:
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(cvxopt.solvers, "conelp", explode)
    problem, _ = lp_feasible(np.random.default_rng(0))
    outcome = solve_safely(problem, "cvxopt")
    assert outcome.primal_status == "failure" and outcome.problem_status == "unknown"
    assert isinstance(outcome.error, ZeroDivisionError)
    assert outcome.value is None and outcome.solution is None
    with pytest.raises(TypeError):
        solve_safely(problem, 42)


def test_nearly_unbounded_sdp_never_crashes() -> None:
    """min -X01 + eps tr X, X >= 0, X00 = 1: optimum -1/(4 eps) + eps, badly scaled.

    picos + CVXOPT 1.3 raise ZeroDivisionError here; Clarabel solves it.
    """
    eps = 1e-5
    x = picos.SymmetricVariable("X", 2)
    problem = picos.Problem()
    problem += x >> 0
    problem += x[0, 0] == 1
    problem.minimize = -x[0, 1] + eps * picos.trace(x)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = solve_safely(problem, "cvxopt")
    if reference.error is not None:
        assert reference.primal_status == "failure"
    outcome = solve_safely(problem, ClarabelSolver)
    assert outcome.optimal
    assert outcome.value == pytest.approx(-1 / (4 * eps) + eps, rel=1e-5)


def test_switching_backends_on_one_problem() -> None:
    """picos 2.6.2 alone raises LookupError here; solve_safely resets the strategy."""
    problem, _ = lp_feasible(np.random.default_rng(1))
    problem.solve(ad_hoc_solver=ClarabelSolver)
    with pytest.raises(LookupError):
        problem.solve(solver="cvxopt")
    assert solve_safely(problem, "cvxopt").optimal
    assert solve_safely(problem, ClarabelSolver).optimal


def test_import_refuses_other_picos_series() -> None:
    code = (
        "import picos\n"
        "picos.__version_info__ = (2, 7, 0)\n"
        "picos.__version__ = '2.7.0'\n"
        "import bgc.synthesis.clarabel_picos\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode != 0
    assert "ImportError" in run.stderr
    assert "written for picos 2.6.x" in run.stderr
    assert "picos 2.7.0 is installed" in run.stderr
