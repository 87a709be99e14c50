"""The structured KKT solver of the eliminated LMIs against dense references.

The references: the eliminated LMIs evaluated from the structure's own ``Psi``
(:meth:`Structure.psi`, not the operator), the KKT system of CVXOPT's cone solver written out
densely and solved by numpy, CVXOPT's own dense KKT solver on the same problems (the same
algorithm, so the same verdicts, iteration counts and optima), and the observer's independent
checks on the designs."""

from __future__ import annotations

import sys
from pathlib import Path

import cvxopt
import numpy as np
import pytest

from bgc.synthesis import eliminated, kronecker
from bgc.synthesis import lmi as forms
from bgc.synthesis.observer import CERTIFIED, INFEASIBLE, Settings, design
from bgc.synthesis.scaling import balance

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from observer_synthesis import BETA, LAMBDA, random_plant

BOUNDS = {"eps": 0.0, "gamma": 0.0, "tau": 1e-7}


def _problem(form: str, n: int, seed: int = 2024, gamma: float | None = -1.0):
    plant = random_plant(n, seed)
    scaled, _ = balance(plant)
    tx, ty, td = scaled.scales()
    weights = eliminated.Weights(x=np.diag(tx * tx), y=np.diag(ty * ty), d=np.diag(td * td))
    value = plant.lipschitz * 1.01 if gamma == -1.0 else gamma
    s = eliminated.structure(form, scaled, BETA, LAMBDA, value, True, weights)
    return eliminated.eliminate(s, n)


def _random_point(problem, rng):
    n = problem.n
    m = rng.normal(size=(n, n))
    P = m + m.T
    scalars = {name: float(rng.uniform(0.5, 2)) for name in problem.structure.scalars}
    iu, ju = np.triu_indices(n)
    x = np.concatenate([P[iu, ju], [scalars[k] for k in problem.structure.scalars]])
    return P, scalars, x


@pytest.mark.parametrize("form", eliminated.FORMS)
@pytest.mark.parametrize("gamma", [-1.0, None])
def test_operator_is_the_eliminated_lmis_of_psi(form, gamma):
    # G x + F0 on each basis is W^T Psi(P, s) W, Psi from the structure; the last block -P
    problem = _problem(form, 5, gamma=gamma)
    op, h = eliminated.operator(problem, 0.0, BOUNDS)
    structured = kronecker.Structured(op)
    P, scalars, x = _random_point(problem, np.random.default_rng(1))
    gx = structured.apply(x)
    layout = structured.layout
    names = [k for k in BOUNDS if k in problem.structure.scalars]
    assert np.allclose(gx[: layout.linear], [-scalars[k] for k in names])
    psi = problem.structure.psi(P, scalars)
    for w, (a, b) in zip(problem.bases, layout.offsets[:-1], strict=True):
        m = w.shape[1]
        ours = gx[a:b].reshape(m, m, order="F") - h[a:b].reshape(m, m, order="F")
        assert np.allclose(ours, w.T @ psi @ w, atol=1e-11 * np.abs(psi).max())
    a, b = layout.offsets[-1]
    assert np.allclose(gx[a:b].reshape(problem.n, problem.n, order="F"), -P)


def _structured(form: str, n: int = 4):
    op, _ = eliminated.operator(_problem(form, n), 0.0, BOUNDS)
    return op, kronecker.Structured(op)


@pytest.mark.parametrize("form", eliminated.FORMS)
def test_adjoint_reads_the_lower_triangles(form):
    # <G x, Z> = x . G^T z for symmetric Z, whatever the upper triangles of z hold
    op, structured = _structured(form)
    rng = np.random.default_rng(2)
    x = rng.normal(size=op.variables)
    z = rng.normal(size=structured.layout.size)
    symmetric = z.copy()
    for block, (a, b) in zip(op.blocks, structured.layout.offsets, strict=True):
        lower = np.tril(z[a:b].reshape(block.size, block.size, order="F"))
        symmetric[a:b] = (lower + np.tril(lower, -1).T).reshape(-1, order="F")
    expected = float(structured.apply(x) @ symmetric)
    assert float(x @ structured.adjoint(z)) == pytest.approx(expected, rel=1e-12)


def _scaling(op, rng):
    """A random scaling W of CVXOPT's form: ``d`` on the linear rows, ``r`` per block."""
    d = rng.uniform(0.3, 3.0, op.bounds.size)
    rs = [rng.normal(size=(b.size, b.size)) + 3 * np.eye(b.size) for b in op.blocks]
    return (
        {
            "d": cvxopt.matrix(d),
            "di": cvxopt.matrix(1 / d),
            "r": [cvxopt.matrix(r) for r in rs],
            "rti": [cvxopt.matrix(np.linalg.inv(r).T) for r in rs],
            "beta": [],
            "v": [],
        },
        d,
        rs,
    )


@pytest.mark.parametrize("form", eliminated.FORMS)
def test_dense_operator_is_the_coefficient_matrices(form):
    # the dense G CVXOPT is given for small problems against eliminated's own (separately
    # written) coefficient matrices, and against the operator column by column
    problem = _problem(form, 4)
    op, _ = eliminated.operator(problem, 0.0, BOUNDS)
    structured = kronecker.Structured(op)
    dense = structured.dense_operator()
    count = op.variables
    columns = np.column_stack([structured.apply(np.eye(count)[i]) for i in range(count)])
    assert np.allclose(dense, columns, rtol=0, atol=1e-13 * np.abs(columns).max())
    linear = structured.layout.linear
    reference = np.vstack([g for _, g in eliminated.coefficient_matrices(problem)])
    assert np.allclose(dense[linear:], reference, rtol=0, atol=1e-13 * np.abs(reference).max())
    into = cvxopt.matrix(0.0, dense.shape)  # written in place, as conelp is given it
    structured.dense_operator(into)
    assert np.array_equal(np.array(into), dense)


@pytest.mark.parametrize("form", eliminated.FORMS)
@pytest.mark.parametrize("operator", ["function", "dense"])
@pytest.mark.parametrize("whole", [True, False])
def test_kkt_solve_against_the_dense_system(form, operator, whole, monkeypatch):
    # [0, G^T; G, -W^T W] [ux; uz] = [bx; bz] written out densely (G column by column,
    # W^T W from r and d) and solved by numpy; the solver returns ux and W uz. Both forms
    # of G (CVXOPT's solve on the dense matrix, bgc's on the function), both ways of
    # forming the entries' block of H (whole, by chunks)
    if not whole:
        monkeypatch.setattr(kronecker, "WHOLE_BYTES", 0.0)
    op, structured = _structured(form)
    rng = np.random.default_rng(3)
    W, d, rs = _scaling(op, rng)
    count, size = op.variables, structured.layout.size
    G = np.column_stack([structured.apply(np.eye(count)[i]) for i in range(count)])
    if operator == "dense":
        structured = kronecker.Structured(op, G)
    # W on the cone vector: d on the linear rows, X -> r^T X r on each block (full vec)
    w = np.zeros((size, size))
    w[: op.bounds.size, : op.bounds.size] = np.diag(d)
    for r, (a, b) in zip(rs, structured.layout.offsets, strict=True):
        w[a:b, a:b] = np.kron(r.T, r.T)  # vec(r^T X r) = kron(r^T, r^T) vec(X)
    bx = rng.normal(size=count)
    bz = rng.normal(size=size)
    for block, (a, b) in zip(op.blocks, structured.layout.offsets, strict=True):
        x = bz[a:b].reshape(block.size, block.size, order="F")
        bz[a:b] = (x + x.T).reshape(-1, order="F")
    # the symmetric part of the system: uz restricted to symmetric blocks
    kkt = np.block([[np.zeros((count, count)), G.T], [G, -w.T @ w]])
    solution = np.linalg.lstsq(kkt, np.concatenate([bx, bz]), rcond=None)[0]
    ux, uz = solution[:count], solution[count:]
    solve = structured.kktsolver(W)
    x, z = cvxopt.matrix(bx), cvxopt.matrix(bz)
    solve(x, cvxopt.matrix(0.0, (0, 1)), z)
    assert np.allclose(np.array(x).ravel(), ux, rtol=1e-7, atol=1e-9 * np.abs(ux).max())
    # CVXOPT reads the lower triangles of a cone vector's blocks only (CVXOPT's own scaling,
    # which the dense operator's solve uses, leaves the upper ones as they were)
    wuz, ours = w @ uz, np.array(z).ravel()
    lower = np.ones(size, dtype=bool)
    for block, (a, b) in zip(op.blocks, structured.layout.offsets, strict=True):
        lower[a:b] = np.tri(block.size, dtype=bool).reshape(-1, order="F")
    assert np.allclose(ours[lower], wuz[lower], rtol=1e-7, atol=1e-9 * np.abs(wuz).max())


@pytest.mark.parametrize(
    "form,n,seed",
    [
        ("direct", 6, 2024),
        ("dilated", 6, 2024),
        ("structured", 6, 2024),
        ("direct", 12, 5),
        ("direct", 18, 5),
    ],
)
@pytest.mark.parametrize("operator", ["function", "dense"])
def test_same_iterates_as_cvxopts_dense_kkt_solver(form, n, seed, operator, monkeypatch):
    monkeypatch.setattr(
        kronecker, "DENSE_OPERATOR_BYTES", float("inf") if operator == "dense" else 0.0
    )
    problem = _problem(form, n, seed)
    args = (problem, {"eps": 1.0, "gamma": -1.0}, 2e-7, BOUNDS)
    ours = eliminated.solve_structured(*args)
    theirs = eliminated.solve_dense(*args)
    assert ours.extra["kkt"] == "structured" and theirs.extra["kkt"] == "dense"
    assert ours.extra["operator"] == operator
    assert ours.status == theirs.status == "optimal"
    # the same algorithm: the iterates part only by round-off, near the optimum
    assert abs(ours.iterations - theirs.iterations) <= 2
    for name, value in theirs.scalars.items():
        assert ours.scalars[name] == pytest.approx(value, rel=1e-6, abs=1e-9)
    # the answer holds: every eliminated LMI <= -delta I (to CVXOPT's feasibility tolerance)
    psi = problem.structure.psi(ours.P, ours.scalars)
    for w in problem.bases:
        assert np.linalg.eigvalsh(w.T @ psi @ w).max() < 1e-6
    assert np.linalg.eigvalsh(ours.P).min() > 0


def _solved_with_shifts(monkeypatch, counted):
    """``solve_structured`` on the direct plant of n = 6 with every factorisation of the
    runs (:class:`kronecker.Structured`, in order) for which ``counted(index, run)`` holds
    counted as shifted; bgc's solution, CVXOPT's dense one and the runs."""
    original = kronecker.Structured._factor
    runs: list[kronecker.Structured] = []  # held, so that no run's id is reused

    def factor(self, H):
        result = original(self, H)
        if not any(run is self for run in runs):
            runs.append(self)
        if counted(next(i for i, run in enumerate(runs) if run is self), self):
            self.shifted += 1
        return result

    monkeypatch.setattr(kronecker.Structured, "_factor", factor)
    args = (_problem("direct", 6), {"eps": 1.0, "gamma": -1.0}, 2e-7, BOUNDS)
    ours = eliminated.solve_structured(*args)
    monkeypatch.undo()
    dense = eliminated.solve_dense(*args)
    assert ours.status == dense.status == "optimal"
    assert ours.scalars["eps"] == pytest.approx(dense.scalars["eps"], rel=1e-6, abs=1e-9)
    return ours, dense, runs


def test_repeated_shifts_stop_the_dense_operator_solve_and_the_function_form_answers(
    monkeypatch,
):
    # every factorisation with the dense G counted as shifted (as on the direct plant of
    # n = 10, seed 2024, benchmarks/kkt_refinement.py, whose matrix lost definiteness near
    # the optimum): each count of refinement steps stops after MAX_SHIFTED_DENSE shifts,
    # early, and the function form (whose shifts are not capped) solves the problem again,
    # to CVXOPT's dense optimum
    ours, _, runs = _solved_with_shifts(monkeypatch, lambda _, run: run.dense is not None)
    dense_runs = [run for run in runs if run.dense is not None]
    assert len(dense_runs) == len(kronecker.REFINEMENT_DENSE) == 2
    assert all(run.factorisations == kronecker.MAX_SHIFTED_DENSE + 1 for run in dense_runs)
    assert ours.extra["dense_operator"] == "1 refinement step: unknown; 2 refinement steps: unknown"
    assert ours.extra["operator"] == "function"


def test_one_refinement_step_that_fails_is_followed_by_two_with_the_dense_operator(monkeypatch):
    # every factorisation of the first run (one refinement step) counted as shifted: it stops,
    # and the run with two steps, the dense G again with its own count, reaches CVXOPT's
    # dense optimum
    assert kronecker.REFINEMENT_DENSE == (1, 2)
    ours, dense, runs = _solved_with_shifts(monkeypatch, lambda index, _: index == 0)
    assert len(runs) == 2
    assert ours.extra["dense_operator"] == "1 refinement step: unknown"
    # the two-step run decided with the dense G: its own shifts (none are forced) stayed
    # within the cap (whether round-off asks for one may differ between machines)
    assert ours.extra["operator"] == "dense"
    assert ours.extra["shifted"] <= kronecker.MAX_SHIFTED_DENSE
    assert abs(ours.iterations - dense.iterations) <= 2


@pytest.mark.parametrize("operator", ["function", "dense"])
def test_infeasible_problem_same_verdict_and_a_farkas_vector(operator, monkeypatch):
    # the dilated form with gamma above 1/lambda - beta (ERRATA 14): both solvers say
    # primal infeasible; the structured one's duals are a Farkas vector of the eliminated
    # LMIs (checked here by hand: Z_b >= 0 and sum_b <Z_b, G_b e_i> = 0 for every variable)
    monkeypatch.setattr(
        kronecker, "DENSE_OPERATOR_BYTES", float("inf") if operator == "dense" else 0.0
    )
    plant = random_plant(3, 2024)
    plant = forms.PlantData(**{**plant.__dict__, "G": plant.G * 60, "lipschitz": 6.0})
    scaled, _ = balance(plant)
    s = eliminated.structure("dilated", scaled, BETA, 0.2, 6.06, True)
    problem = eliminated.eliminate(s, plant.n)
    ours = eliminated.solve_structured(problem, {"eps": 1.0}, 1e-7, {"eps": 0.0})
    theirs = eliminated.solve_dense(problem, {"eps": 1.0}, 1e-7, {"eps": 0.0})
    assert ours.status == theirs.status == "primal infeasible"
    op, h = eliminated.operator(problem, 1e-7, {"eps": 0.0})
    structured = kronecker.Structured(op)
    z = np.concatenate(
        [[ours.extra["bound_duals"]["eps"]], *[d.reshape(-1, order="F") for d in ours.duals]]
    )
    for dual in ours.duals:
        assert np.linalg.eigvalsh(dual).min() > -1e-8 * np.abs(dual).max()
    assert np.abs(structured.adjoint(z)).max() < 1e-6 * np.abs(z).max()
    assert float(h @ z) < 0  # the certificate's constant: -h^T z > 0


def test_an_indefinite_kkt_matrix_is_shifted_or_refused():
    _, structured = _structured("direct", 3)
    rng = np.random.default_rng(4)
    J = rng.normal(size=(5, 8))
    gram = J.T @ J  # rank 5 of 8: semidefinite, made indefinite as round-off would
    gram -= 1e-12 * np.trace(gram) * np.eye(8)  # clearly indefinite, far above round-off
    factor = structured._factor(gram)
    assert structured.shifted == 1
    lower = np.tril(factor[0])
    shifted = lower @ lower.T
    assert np.abs(shifted - gram).max() < 1e-9 * np.trace(gram)
    with pytest.raises(ArithmeticError, match="not positive definite"):
        structured._factor(-np.eye(4))


def test_design_records_the_structured_solver_and_matches_the_dense_one(monkeypatch):
    # at n = 30 the direct form's dense Gram matrix takes 1.2e9 flops: "auto" picks the
    # structured solver (G as a function: the dense matrix would take 2.1e7 bytes); the
    # same plant with the dense one forced certifies the same mu
    plant = random_plant(30)
    settings = Settings(form="direct", beta=BETA, lam=LAMBDA)
    found = design(plant, settings)
    assert found.status == CERTIFIED and found.solver["route"] == "eliminated"
    assert found.solver["kkt"] == "structured"
    monkeypatch.setattr(eliminated, "KKT", "dense")
    dense = design(plant, settings)
    assert dense.status == CERTIFIED and dense.solver["kkt"] == "dense"
    assert found.mu == pytest.approx(dense.mu, rel=1e-6)


def test_structured_failure_falls_back_to_the_dense_solver(monkeypatch):
    # a structured solve that raises (here: every KKT matrix refused) leaves the answer to
    # CVXOPT's dense solver, which certifies
    monkeypatch.setattr(eliminated, "KKT", "structured")

    def refuse(self, H):
        raise ArithmeticError("the structured KKT matrix is not positive definite")

    monkeypatch.setattr(kronecker.Structured, "_factor", refuse)
    found = design(random_plant(6), Settings(form="direct", beta=BETA, lam=LAMBDA))
    assert found.status == CERTIFIED and found.solver["kkt"] == "dense"


def test_structured_infeasibility_verdict_in_a_design(monkeypatch):
    # the structured solver forced: the infeasible dilated plant keeps its verified verdict
    monkeypatch.setattr(eliminated, "KKT", "structured")
    plant = random_plant(3, 2024)
    plant = forms.PlantData(**{**plant.__dict__, "G": plant.G * 60, "lipschitz": 6.0})
    found = design(plant, Settings(form="dilated", beta=BETA, lam=0.2))
    assert found.status == INFEASIBLE and found.solver["route"] == "eliminated"
    assert found.solver["kkt"] == "structured"
    assert found.solver["certificate"]["verified"]
