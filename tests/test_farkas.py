"""Certificates of infeasibility of the observer LMIs (synthesis/farkas.py).

References: certificates built by hand from the block structure of the LMIs (the (1,1) block
argument of the printed form, the projection-lemma ceiling of the dilated form), explicit
feasible points derived by hand (no certificate may pass for them), feasible random plants
whose feasibility the design's own eigenvalue check proves, and one-line toy systems.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bgc.synthesis import farkas
from bgc.synthesis import lmi as forms
from bgc.synthesis import observer as ob
from bgc.synthesis.lmi import PlantData
from bgc.synthesis.observer import INFEASIBLE, Settings, design
from bgc.synthesis.setup import observer_setup

from .conftest import EXAMPLE, MGH, compile_cli, compile_text, linear_plant, rc_circuit
from .profiles import examples
from .test_observer import flexible_joint


def _toy(constants, coefficients, strict=True) -> farkas.AffineSystem:
    """Scalar inequalities ``c_j + a_j x > 0`` in one variable x."""
    return farkas.AffineSystem(
        ("x",),
        tuple(
            farkas.Block(f"b{j}", np.array([[c]]), sp.csr_matrix([[a]]), strict)
            for j, (c, a) in enumerate(zip(constants, coefficients, strict=True))
        ),
    )


def _ones(count: int) -> list[np.ndarray]:
    return [np.ones((1, 1)) for _ in range(count)]


# --- the theorem on toy systems -------------------------------------------------------------


def test_a_certificate_proves_and_a_wrong_one_does_not():
    system = _toy([0.0, -1.0], [1.0, -1.0])  # x > 0 and x < -1
    assert farkas.verify(system, _ones(2), "hand").verified
    assert not farkas.verify(system, [-np.ones((1, 1)), -np.ones((1, 1))], "hand").verified
    feasible = _toy([0.0, 1.0], [1.0, -1.0])  # 0 < x < 1
    for z in ([1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [3.0, 1.0]):
        candidate = [np.array([[v]]) for v in z]
        assert not farkas.verify(feasible, candidate, "any").verified
    assert (
        farkas.auxiliary(feasible) is None
        or not farkas.verify(feasible, farkas.auxiliary(feasible), "aux").verified
    )


def test_a_certificate_that_needs_the_margin_is_not_a_proof():
    """x > 0 and -x > 0: infeasible as a strict system, but its closure (x = 0) is feasible.
    With the margin delta (x >= delta, -x >= delta) Z = (1, 1) gives c = -2 delta < 0, which
    is what a solver of the margined problem returns; for the strict system c = 0: no
    certificate survives round-off, so there is no verdict (solver-failed), not a false one."""
    strict = _toy([0.0, 0.0], [1.0, -1.0])
    found = farkas.verify(strict, _ones(2), "margined solve")
    assert not found.verified and "not negative" in found.detail
    delta = 1e-7
    margined = _toy([-delta, -delta], [1.0, -1.0])
    assert farkas.verify(margined, _ones(2), "margined solve").verified


def test_the_residual_is_not_paid_for_by_the_margin():
    """Z meets c < 0 with a large margin but leaves a residual of 1e-6: every solution then
    only needs terms 1e6 times the constant, and 0 < x < 1 + 1e6 ... is feasible."""
    system = _toy([0.0, 1.0], [1.0, -1e-6])  # x > 0 and 1 - 1e-6 x > 0: feasible
    found = farkas.verify(system, [np.zeros((1, 1)), np.ones((1, 1))], "near miss")
    assert not found.verified


def test_an_exact_certificate_with_a_small_margin_verifies():
    """x > 0 and [[-1e-6 - x, 0], [0, 1]] > 0: Z = (1, diag(1, 0)) meets the equality exactly
    and c = -1e-6, a margin of 5e-7 of the constant part. The residuals are summed in
    extended precision with a bound of their error at that level, so the radius is not
    capped by the double round-off (a bound of (n + nnz + 4) u would cap it at 3e8); the
    same factors on the feasible twin (1e-6 - x: x = 5e-7 solves it) give c > 0."""

    def system(c0):
        return farkas.AffineSystem(
            ("x",),
            (
                farkas.Block("x", np.zeros((1, 1)), sp.csr_matrix([[1.0]]), True),
                farkas.Block(
                    "2x2",
                    np.diag([c0, 1.0]),
                    sp.csr_matrix(farkas.svec(np.diag([-1.0, 0.0]))[:, None]),
                    True,
                ),
            ),
        )

    factors = [np.ones((1, 1)), np.array([[1.0], [0.0]])]
    found = farkas.measure(system(-1e-6), factors, "hand")
    assert found.verified and found.margin == pytest.approx(2.5e-7 * 2, rel=1e-9)
    assert found.radius > 1e11
    assert farkas.verify(system(-1e-6), [f @ f.T for f in factors], "hand").verified
    assert not farkas.measure(system(1e-6), factors, "hand").verified


def test_the_measures_bound_the_exact_sums():
    """The residuals and c of Z = V V^T against exact rational arithmetic: a random system
    whose coefficients are made orthogonal to Z in floating point (the residuals are then
    round-off, 1e-17 .. 1e-16 relative), summed exactly over the coefficient matrices'
    entries with fractions. The reported bounds are at least the exact values, and not
    vacuous (below 1e-14)."""
    from fractions import Fraction

    rng = np.random.default_rng(11)
    sizes, variables = (3, 4, 1), 5
    factors = [rng.normal(size=(n, r)) for n, r in zip(sizes, (2, 3, 1), strict=True)]
    Z = [v @ v.T for v in factors]
    weight = sum(float(np.sum(z * z)) for z in Z)

    def orthogonal():  # G - (<G, Z> / <Z, Z>) Z, block by block
        g = [(lambda m: m + m.T)(rng.normal(size=(n, n))) for n in sizes]
        alpha = sum(float(np.sum(a * z)) for a, z in zip(g, Z, strict=True)) / weight
        return [a - alpha * z for a, z in zip(g, Z, strict=True)]

    coefficients = [orthogonal() for _ in range(variables)]
    constants = orthogonal()
    blocks = tuple(
        farkas.Block(
            f"b{j}",
            constants[j],
            sp.csr_matrix(np.array([farkas.svec(f[j]) for f in coefficients]).T),
            True,
        )
        for j in range(len(sizes))
    )
    system = farkas.AffineSystem(tuple(f"x{i}" for i in range(variables)), blocks)
    found = farkas.measure(system, factors, "random")

    def exact(matrices):
        total = Fraction(0)
        for v, f in zip(factors, matrices, strict=True):
            vf = [[Fraction(float(x)) for x in row] for row in v]
            for a in range(len(vf)):
                for b in range(len(vf)):
                    zab = sum((vf[a][k] * vf[b][k] for k in range(len(vf[a]))), Fraction(0))
                    total += zab * Fraction(float(f[a, b]))
        return total

    trace = sum(float(np.sum(v * v)) for v in factors)
    for f in coefficients:
        norm = float(np.sqrt(sum(np.sum(m * m) for m in f)))
        assert abs(exact(f)) <= found.residual * norm * trace * (1 + 1e-12)
    c = exact(constants)
    assert c <= Fraction(found.value) * Fraction(trace) * (1 + Fraction(1, 10**12))
    assert found.residual < 1e-14
    assert abs(float(c)) / trace < 1e-14


def test_a_variable_of_one_sign_keeps_the_certificate_off_its_rows():
    """eps enters the dilated system with semidefinite coefficients of one sign (1 in its
    bound, Td^2 on the LMI's d block), so its equality is a sum of nonnegative terms and
    every certificate has Z_eps = 0 and zero d rows in the LMI's multiplier (by hand). The
    verified certificate of an infeasible plant has them zero to round-off, and its residual
    is at round-off too (Gauss-Newton alone stalls there: that equality's derivative
    vanishes with the d rows)."""
    base = forms.PlantData(
        A=np.array([[-1.0, 0.4, 0.0], [0.1, -1.3, 0.5], [0.0, 0.2, -0.8]]),
        C=np.array([[1.0, 0.0, 0.3], [0.0, 1.0, -0.2]]),
        D1=np.array([[0.5, 0.0], [0.1, 0.3], [0.0, 0.4]]),
        D2=np.array([[0.01, 0.0], [0.0, 0.02]]),
        Q1=np.zeros((3, 1)),
        Q2=np.zeros((2, 1)),
        G=np.array([[0.0], [0.0], [6.0]]),
        H=np.array([[1.0, 0.0, 0.0]]),
        lipschitz=6.0,
        psi_lipschitz=1.0,
    )
    system = farkas.lmi_system(base, "dilated", 0.1, 0.2, 6.0 * 1.01, True, False)
    assert [b.name for b in system.blocks] == ["P", "lmi", "eps"]
    found = farkas.certify(system, [])
    assert found.verified, found.detail
    _, lmi, eps = found.multipliers
    d = slice(lmi.shape[0] - 2, None)  # the d rows come last
    assert float(eps[0, 0]) == 0.0
    assert np.abs(lmi[d]).max() <= 1e-15
    assert found.residual <= 1e-14


def test_coefficients_are_extracted_exactly_beside_huge_constants(paper):
    system = farkas.lmi_system(paper, "dilated", 1.0, 0.2, None, True, False)
    rng = np.random.default_rng(1)
    x = rng.normal(size=len(system.variables))
    n, p = paper.n, paper.outputs
    at = n * (n + 1) // 2
    cols, rows = np.tril_indices(n)  # P's coordinates: its upper triangle, column-major
    P = np.zeros((n, n))
    P[rows, cols] = P[cols, rows] = x[:at]
    gamma, eps = x[at], x[at + 1]
    X = x[at + 2 : at + 2 + n * n].reshape(n, n)
    N = x[at + 2 + n * n :].reshape(n, p)
    values = forms.Values(P=P, gamma=np.asarray(gamma), eps=eps, X=X, N=N)
    direct = -forms.assemble(
        forms.lmi("dilated", paper, values, 1.0, 0.2, forms.numpy_mul), "numpy"
    )
    block = system.blocks[1]
    ours = block.constant + farkas.smat(block.coefficients @ x, block.size)
    assert np.allclose(ours, direct, rtol=0, atol=1e-12 * np.abs(direct).max())
    huge = farkas.affine_system(["b"], [True], lambda v: [np.array([[1e300 + v[0]]])], ["v"])
    assert huge.blocks[0].coefficients.toarray().tolist() == [[1.0]]


# --- the printed form: the (1,1) block argument -----------------------------------------------


def printed_certificate(plant: PlantData, beta: float, fixed_gamma: bool) -> list[np.ndarray]:
    """By hand: W = I on the (1,1) block of -M, 0 elsewhere, and Z_P = 2 beta W. Then the
    P terms cancel (the (1,1) block holds 2 beta P; P appears elsewhere only off the
    diagonal blocks, where W is 0), X and N do not appear in block (1,1), and
    c = <W, -(C^T C + gamma^2 I)> = -||C||_F^2 - n gamma^2 < 0."""
    n, k = plant.n, plant.disturbances
    rows = forms.block_rows("printed", plant, fixed_gamma, True)
    size = sum(s for _, s in rows if s > 0)
    z = np.zeros((size, size))
    z[:n, :n] = np.eye(n)
    out = [2 * beta * np.eye(n), z]
    if not fixed_gamma:
        out.append(np.zeros((1, 1)))
    if k:
        out.append(np.zeros((1, 1)))
    return out


@pytest.mark.parametrize("objective", ["paper", "min-mu"])
def test_printed_form_hand_certificate_verifies(paper, objective):
    fixed = objective == "min-mu"
    gamma = MGH * 1.01 if fixed else None
    system = farkas.lmi_system(paper, "printed", 1.0, 0.2, gamma, True, False)
    found = farkas.verify(system, printed_certificate(paper, 1.0, fixed), "hand")
    assert found.verified, found.detail
    # its margin by hand: -c / (tr Z ||F_0||_F)
    n = paper.n
    c = -np.sum(paper.C**2) - (n * gamma**2 if gamma is not None else 0.0)
    f0 = np.concatenate([farkas.svec(b.constant) for b in system.blocks])
    assert found.margin == pytest.approx(-c / ((n + 2 * n) * np.linalg.norm(f0)), rel=1e-9)
    assert found.residual < 1e-13


def test_printed_form_of_the_flexible_joint_is_proven_infeasible():
    plant = flexible_joint()
    system = farkas.lmi_system(plant, "printed", 0.1, 0.05, plant.lipschitz * 1.01, True, False)
    assert farkas.verify(system, printed_certificate(plant, 0.1, True), "hand").verified
    assert design(plant, Settings(form="printed", beta=0.1, lam=0.05)).status == INFEASIBLE


# --- the dilated form above its ceiling 1/lambda - beta ---------------------------------------


def dilated_certificate(plant: PlantData, beta: float, lam: float) -> list[np.ndarray]:
    """By hand, for gamma fixed: Z = E W E^T on the rows (e, p, x) with E (u, v) = (u, v,
    -u/lambda) and W = [[I, cI], [cI, c^2 I]], c = 1/lambda - beta; Z_P = 0.

    e^T M e along (u, v, -u/lambda): the X and N terms cancel (block (1,1) holds
    A_cl^T X + X^T A_cl, (1,4) lambda A_cl^T X - X^T, (4,4) -lambda (X + X^T)); the P terms
    are (2 beta - 2/lambda) P + 2 c P = 0. What is left is
    c = -||C||_F^2 - n gamma^2 + n c^2, negative when gamma^2 > c^2 - ||C||_F^2 / n.
    """
    n, k = plant.n, plant.disturbances
    c = 1 / lam - beta
    E = np.vstack(
        [
            np.hstack([np.eye(n), np.zeros((n, n))]),
            np.hstack([np.zeros((n, n)), np.eye(n)]),
            np.hstack([-np.eye(n) / lam, np.zeros((n, n))]),
            np.zeros((k, 2 * n)),
        ]
    )
    W = np.kron(np.array([[1.0, c], [c, c * c]]), np.eye(n))
    out = [np.zeros((n, n)), E @ W @ E.T]
    if k:
        out.append(np.zeros((1, 1)))
    return out


def test_dilated_form_above_its_ceiling_hand_certificate_verifies(paper):
    steep = PlantData(**{**paper.__dict__, "G": paper.G * 20, "lipschitz": MGH * 20})
    gamma = steep.lipschitz * 1.01  # 6.2 > 1/lambda - beta = 4
    system = farkas.lmi_system(steep, "dilated", 1.0, 0.2, gamma, True, False)
    found = farkas.verify(system, dilated_certificate(steep, 1.0, 0.2), "hand")
    assert found.verified, found.detail
    assert design(steep, Settings(form="dilated")).status == INFEASIBLE
    below = farkas.lmi_system(steep, "dilated", 1.0, 0.2, 3.0, True, False)  # 3 < 4: no proof
    assert not farkas.verify(below, dilated_certificate(steep, 1.0, 0.2), "hand").verified


# --- no false proofs --------------------------------------------------------------------------


def rc_plant(cv: float = 1e-6) -> tuple[PlantData, Settings]:
    """``Sf:Q -> 0{C: Cv, R: Rl = 1000, De: P}`` with ``observer: {}``, in SI units."""
    setup = observer_setup(compile_text(rc_circuit(cv)))
    return setup.data, setup.settings


def test_badly_scaled_rc_circuit_is_feasible_and_never_proven_infeasible():
    """A = -1/(Rl Cv) = -1000, C = 1/Cv = 1e6. By hand, the dilated LMI (gamma = 0, no phi
    blocks) holds at X = 1, P = lambda C^2 + 1, N = (C^2 + A) / C: block (1,1) is
    C^2 + 2 beta P - 2 C^2 = -0.6e12, block (1,4) is P - lambda C^2 - X = 0, block (4,4) is
    -2 lambda. Clarabel reports this problem PrimalInfeasible; that must not become a proof."""
    plant, s = rc_plant()
    a, c, lam, beta = plant.A[0, 0], plant.C[0, 0], s.lam, s.beta
    point = forms.Values(
        P=np.array([[lam * c * c + 1]]),
        gamma=0.0,
        eps=0.0,
        X=np.array([[1.0]]),
        N=np.array([[(c * c + a) / c]]),
    )
    matrix = forms.assemble(
        forms.lmi("dilated", plant, point, beta, lam, forms.numpy_mul, nonlinear=False), "numpy"
    )
    assert np.linalg.eigvalsh(matrix).max() < 0  # feasible
    problem, _ = ob._pose(plant, s, 0.0, False, s.strictness)
    outcome = ob._solve(problem, s.solver)
    duals = ob._duals(problem)
    system = farkas.lmi_system(plant, "dilated", beta, lam, 0.0, False, False)
    if duals is not None:
        assert not farkas.verify(system, duals, "clarabel").verified
    assert not farkas.certify(system, []).verified
    found = design(plant, s)
    assert found.status != INFEASIBLE, found.reason
    if not found.certified:
        assert "no certificate of infeasibility passes" in found.reason
        assert outcome.backend in found.reason
        assert found.solver["certificate"]["verified"] is False


def _restricted(system: farkas.AffineSystem, prefix: str) -> farkas.AffineSystem:
    """The system with the variables named ``prefix[...]`` fixed at 0."""
    keep = [i for i, name in enumerate(system.variables) if not name.startswith(prefix + "[")]
    return farkas.AffineSystem(
        tuple(system.variables[i] for i in keep),
        tuple(
            farkas.Block(b.name, b.constant, b.coefficients[:, keep], b.strict)
            for b in system.blocks
        ),
    )


@st.composite
def plants(draw):
    n = draw(st.integers(1, 3))
    p = draw(st.integers(1, n))
    k = draw(st.integers(0, 2))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    scale = 10.0 ** draw(st.integers(-3, 3))
    A = rng.normal(size=(n, n)) + 2.0 * np.eye(n)  # unstable: no gain is no answer
    C = rng.normal(size=(p, n))
    D1 = 0.1 * rng.normal(size=(n, k))
    D2 = 0.1 * rng.normal(size=(p, k))
    G = np.eye(n)[:, :1]
    H = np.eye(n)[:1]
    # states rescaled by `scale`: the same plant in other units
    S = np.diag(scale ** np.arange(n))
    Si = np.linalg.inv(S)
    lipschitz = 0.05 * float(np.linalg.norm(S @ G, 2) * np.linalg.norm(H @ Si, 2))
    return linear_plant(S @ A @ Si, C @ Si, S @ D1, None, S @ G, H @ Si, lipschitz, 0.05, D2=D2)


@settings(max_examples=examples(12, 150))
@given(plant=plants(), form=st.sampled_from(["direct", "dilated", "structured"]))
def test_no_false_proofs_on_feasible_random_plants(plant, form):
    """A plant whose design is certified (the LMI's largest eigenvalue at the solution is
    negative: a feasible point) has no certificate: neither the auxiliary problem's answer,
    nor random multipliers, nor a real certificate of the problem without its gain (the
    unstable A needs one), which meets every equality but those of the gain."""
    s = Settings(form=form, lam=0.05)
    found = design(plant, s)
    assume(found.certified)
    gamma = found.gamma
    nonlinear = True
    tau_free = form == "structured"
    system = farkas.lmi_system(plant, form, s.beta, s.lam, gamma, nonlinear, tau_free)
    aux = farkas.auxiliary(system)
    if aux is not None:
        assert not farkas.verify(system, aux, "auxiliary").verified
    rng = np.random.default_rng(0)
    for _ in range(3):
        guess = []
        for b in system.blocks:
            v = rng.normal(size=(b.size, b.size))
            guess.append(v @ v.T)
        assert not farkas.verify(system, guess, "random").verified
    gainless = _restricted(system, "Y" if form != "dilated" else "N")
    if form == "dilated":
        gainless = _restricted(gainless, "X")
    partial = farkas.certify(gainless, [])
    if partial.verified:  # a true certificate of the gainless problem ...
        assert not farkas.verify(system, partial.multipliers, "gainless").verified  # ... only


# --- scaled problems --------------------------------------------------------------------------


def _congruent_system(system: farkas.AffineSystem, transforms, weights) -> farkas.AffineSystem:
    """``T_j^T F_j(W x) T_j``: each block congruent, each variable rescaled."""

    def svec_map(T, n):
        columns = np.eye(n * (n + 1) // 2)
        return np.stack([farkas.svec(T.T @ farkas.smat(e, n) @ T) for e in columns], axis=1)

    return farkas.AffineSystem(
        system.variables,
        tuple(
            farkas.Block(
                b.name,
                T.T @ b.constant @ T,
                sp.csr_matrix(svec_map(T, b.size) @ b.coefficients.toarray() @ np.diag(weights)),
                b.strict,
            )
            for b, T in zip(system.blocks, transforms, strict=True)
        ),
    )


def test_a_certificate_of_a_congruent_system_maps_back(paper):
    """The hand certificate of the printed form, carried to a congruent system (blocks scaled
    by powers of two up to 2^+-20, variables by up to 10^+-3) by ``T^-1 Z T^-T``, keeps its
    value c and meets the equalities there; mapped back by :func:`congruent` it verifies on the
    original. On a mildly congruent system the auxiliary problem finds one that maps back."""
    system = farkas.lmi_system(paper, "printed", 1.0, 0.2, MGH * 1.01, True, False)
    rng = np.random.default_rng(3)
    hand = printed_certificate(paper, 1.0, True)
    value = sum(float(np.sum(z * b.constant)) for z, b in zip(hand, system.blocks, strict=True))
    weights = 10.0 ** rng.integers(-3, 4, size=len(system.variables))
    for spread in (0, 20):
        transforms = [
            np.diag(2.0 ** rng.integers(-spread, spread + 1, size=b.size))
            @ (np.eye(b.size) + 0.1 * np.triu(rng.normal(size=(b.size, b.size)), 1))
            for b in system.blocks
        ]
        scaled = _congruent_system(system, transforms, weights)
        carried = farkas.congruent(hand, [np.linalg.inv(T) for T in transforms])
        assert sum(
            float(np.sum(z * b.constant)) for z, b in zip(carried, scaled.blocks, strict=True)
        ) == pytest.approx(value, rel=1e-9)
        z = np.concatenate([farkas.svec(m) for m in carried])
        K = sp.vstack([b.coefficients for b in scaled.blocks]).toarray()
        assert np.abs(K.T @ z).max() <= 1e-12 * (np.abs(K).T @ np.abs(z)).max()
        assert farkas.verify(system, farkas.congruent(carried, transforms), "back").verified
        if spread == 0:
            found = farkas.certify(scaled, [])
            assert found.verified, found.detail
            back = farkas.congruent(found.multipliers, transforms)
            assert farkas.verify(system, back, "mapped back").verified


# --- the record -------------------------------------------------------------------------------


def test_the_json_record_says_a_certificate_was_verified(tmp_path: Path):
    out = compile_cli(tmp_path, EXAMPLE.replace("form: dilated", "form: printed"), status=3)
    text = (out / "single_link_manipulator.json").read_text()
    record = json.loads(text)["observer"]
    assert record["status"] == "infeasible"
    certificate = record["solver"]["certificate"]
    assert set(certificate) == {"verified", "source", "margin", "residual", "radius"}
    assert certificate["verified"] is True and certificate["margin"] > 0
    assert "NaN" not in text and "Infinity" not in text


def test_a_certified_design_has_no_certificate_record(paper):
    found = design(paper, Settings(form="direct"))
    assert found.certified and found.solver["certificate"] is None
