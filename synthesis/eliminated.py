"""The observer LMIs with the gain variables eliminated (the projection lemma).

Every form of :mod:`bgc.synthesis.lmi` but ``printed`` is an LMI
``Psi(P, s) + Gamma K Lambda + (Gamma K Lambda)^T < 0`` in which the gain variables ``K``
enter only through the fixed matrices ``Gamma`` (full column rank) and ``Lambda``, and ``Psi``
is affine in ``P`` and the scalars ``s`` (``eps``; ``gamma`` when it is free; ``tau``):

- direct and structured: ``K = Y``, ``Gamma = -S_e^T``, ``Lambda = C S_e + D2 S_d``;
- dilated: ``K = [X^T, N]``, ``Gamma = S_e^T + lambda S_x^T``,
  ``Lambda = [A S_e - S_x + D1 S_d; -C S_e - D2 S_d]`` (ERRATA 14's ``V = [I, lambda I, 0]``),

where ``S_r`` selects the block row ``r``. By the projection lemma (Gahinet & Apkarian 1994)
such a ``K`` exists exactly when ``W_G^T Psi W_G < 0`` and ``W_L^T Psi W_L < 0`` for
orthonormal bases ``W_G`` of ker(Gamma^T) and ``W_L`` of ker(Lambda): two smaller LMIs in
``P`` and the scalars alone (211 variables instead of 651 for the dilated form at n = 20).
With the margin ``delta`` of :mod:`bgc.synthesis.observer`, the full LMI ``<= -delta I``
implies both eliminated ones ``<= -delta I`` (the bases are orthonormal), so the eliminated
problem's optimum is at least as good (its infeasibility would prove the full problem's
for exact kernels; :mod:`bgc.synthesis.observer` reports it only with a certificate verified
here, :func:`farkas_system`, and then on the full LMI, :func:`lifted` and
:mod:`bgc.synthesis.farkas`). The
dilated form's condition on ker(Lambda) is the direct form's (``x = A e + D1 d`` on it):
the dilated form is the direct one plus the condition on ker(Gamma^T).

The gain then follows in closed form (Skelton, Iwasaki & Grigoriadis 1998, theorem 2.3.12):
for ``rho`` with ``Phi = (rho Gamma Gamma^T - Psi)^-1 > 0``,
``K = -rho Gamma^T Phi Lambda^T (Lambda Phi Lambda^T)^-1``; :func:`recover_gain` tries a few
``rho`` and keeps the one with the most negative full LMI. The result is then checked by the
observer's own independent checks, as any solver's answer.

The observer poses these LMIs on the plant in balanced coordinates
(:mod:`bgc.synthesis.scaling`) with the weights ``W_x = Tx^2``, ``W_y = Ty^2``, ``W_d = Td^2``
that :func:`bgc.synthesis.lmi.lmi` writes there.

The identity blocks of the Lipschitz, output and disturbance terms may be replaced by
symmetric positive definite weights (:class:`Weights`): ``gamma^2 W_x`` and ``-W_x`` for
phi, ``C^T W_y C`` and ``D2^T W_y D2`` for the outputs, ``eps W_d`` for the disturbance,
``-W_w`` and ``H^T W_h H`` for psi's increment and argument (structured form). The identity
weights give the LMIs of :mod:`bgc.synthesis.lmi`; other weights are what an exact congruence
(a change of units of the plant) turns those identities into.

The eliminated LMIs are dense; they are solved by CVXOPT's SDP solver called directly with
dense coefficient matrices (:func:`solve`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import farkas
from . import lmi as forms

#: The forms the elimination covers (``printed`` has no solution, ERRATA 13).
FORMS = ("dilated", "direct", "structured")
#: Relative tolerance of the rank decisions (the null spaces of Gamma^T and Lambda): a
#: singular value below this times the largest counts as zero.
RANK_RTOL = 1e-10
#: The elimination is skipped when CVXOPT's dense coefficient matrices would take more bytes.
MAX_COEFFICIENT_BYTES = 1.5e9
#: False poses only the full problem, and the least-norm step in picos (for benchmarks and
#: comparisons).
ENABLED = True
#: CVXOPT's tolerances for the eliminated problem (the tolerances picos passes it on the
#: full problem by default).
CVXOPT_OPTIONS: dict[str, Any] = {
    "abstol": 1e-8,
    "reltol": 1e-8,
    "feastol": 1e-8,
    "maxiters": 100,
    "show_progress": False,
}


@dataclass(frozen=True)
class Weights:
    """Weights in place of the identity blocks (None: the identity).

    ``x`` (n x n): phi's increment and the state error, ``gamma^2 W_x`` and ``-W_x``;
    ``y`` (p x p): the outputs; ``d`` (k x k): the disturbance, ``eps W_d``; ``w`` (r x r) and
    ``h`` (s x s): psi's increment and argument in the structured form.
    """

    x: np.ndarray | None = None
    y: np.ndarray | None = None
    d: np.ndarray | None = None
    w: np.ndarray | None = None
    h: np.ndarray | None = None

    def get(self, name: str, size: int) -> np.ndarray:
        value = getattr(self, name)
        return np.eye(size) if value is None else np.asarray(value, dtype=float)


@dataclass(frozen=True)
class Structure:
    """``Psi(P, s) = F0 + sum_i s_i F_i + S_e^T P R + R^T P S_e``, Gamma and Lambda.

    ``rows`` are the block rows (name, size) of the full LMI, ``scalars`` the names of the
    scalar variables in order, ``coefficients`` their matrices ``F_i``.
    """

    form: str
    rows: tuple[tuple[str, int], ...]
    constant: np.ndarray
    R: np.ndarray
    scalars: tuple[str, ...]
    coefficients: tuple[np.ndarray, ...]
    Gamma: np.ndarray
    Lambda: np.ndarray

    @property
    def size(self) -> int:
        return self.constant.shape[0]

    def select(self, name: str) -> np.ndarray:
        """``S_name``: the rows of block ``name`` of the identity (an empty matrix if absent)."""
        start = 0
        for row, size in self.rows:
            if row == name:
                return np.eye(self.size)[start : start + size]
            start += size
        return np.zeros((0, self.size))

    def psi(self, P: np.ndarray, scalars: dict[str, float]) -> np.ndarray:
        """The numeric ``Psi`` at ``P`` and the scalars."""
        value = self.constant.copy()
        for name, coefficient in zip(self.scalars, self.coefficients, strict=True):
            value += scalars[name] * coefficient
        e = self.select("e")
        value += e.T @ P @ self.R + self.R.T @ P @ e
        return (value + value.T) / 2


def structure(
    form: str,
    plant: forms.PlantData,
    beta: float,
    lam: float,
    gamma_value: float | None,
    nonlinear: bool = True,
    weights: Weights | None = None,
) -> Structure:
    """The affine parts of a form's LMI, for the elimination.

    Parameters
    ----------
    form : {"dilated", "direct", "structured"}
    plant : PlantData
    beta, lam : float
        Decay rate and lambda (dilated form).
    gamma_value : float or None
        The fixed gamma (objective ``min-mu``) or None (gamma is a variable).
    nonlinear : bool
        False drops the Lipschitz blocks (phi = 0 with gamma fixed at 0).
    weights : Weights, optional

    Returns
    -------
    Structure

    Examples
    --------
    >>> plant = forms.PlantData(A=-np.eye(2), C=np.array([[1.0, 0.0]]), D1=np.zeros((2, 1)),
    ...     D2=np.zeros((1, 1)), Q1=np.zeros((2, 0)), Q2=np.zeros((1, 0)), G=np.zeros((2, 0)),
    ...     H=np.zeros((0, 2)), lipschitz=0.0, psi_lipschitz=0.0)
    >>> s = structure("direct", plant, 0.5, 0.2, 0.0, nonlinear=False)
    >>> s.rows, s.scalars, s.Gamma.shape, s.Lambda.shape
    ((('e', 2), ('d', 1)), ('eps',), (3, 2), (1, 3))
    """
    if form not in FORMS:
        raise ValueError(f"the elimination covers the forms {FORMS}, not {form!r}")
    weights = weights or Weights()
    A, C, D1, D2 = plant.A, plant.C, plant.D1, plant.D2
    n, p, k = plant.n, plant.outputs, plant.disturbances
    tau_free = form == "structured" and gamma_value is not None and nonlinear
    rows = tuple(
        forms._block_matrix(
            forms.block_rows(form, plant, gamma_value is not None, nonlinear, tau_free), {}
        ).rows
    )
    offsets, start = {}, 0
    for name, size in rows:
        offsets[name] = (start, start + size)
        start += size
    size = start

    def place(matrix: np.ndarray, a: str, b: str, value: np.ndarray) -> None:
        if a in offsets and b in offsets:
            (i0, i1), (j0, j1) = offsets[a], offsets[b]
            matrix[i0:i1, j0:j1] += value
            if a != b:
                matrix[j0:j1, i0:i1] += value.T

    def select(name: str, rows: int = 0) -> np.ndarray:
        if name not in offsets:  # an absent block: zero rows (of the size terms expect)
            return np.zeros((rows, size))
        i0, i1 = offsets[name]
        return np.eye(size)[i0:i1]

    Wy, Wd = weights.get("y", p), weights.get("d", k)
    constant = np.zeros((size, size))
    place(constant, "e", "e", C.T @ Wy @ C)
    place(constant, "e", "d", C.T @ Wy @ D2)
    place(constant, "d", "d", D2.T @ Wy @ D2)
    scalars: list[str] = []
    coefficients: list[np.ndarray] = []

    def scalar(name: str, blocks: list[tuple[str, str, np.ndarray]]) -> None:
        matrix = np.zeros((size, size))
        for a, b, value in blocks:
            place(matrix, a, b, value)
        scalars.append(name)
        coefficients.append(matrix)

    if k:
        scalar("eps", [("d", "d", -Wd)])
    se, sd = select("e", n), select("d", k)
    if form == "structured":
        G, H = plant.G, plant.H
        Ww, Wh = weights.get("w", G.shape[1]), weights.get("h", H.shape[0])
        R = (A + beta * np.eye(n)) @ se + D1 @ sd + G @ select("w", G.shape[1])
        if tau_free:
            assert gamma_value is not None
            scalar("tau", [("e", "e", float(gamma_value) ** 2 * H.T @ Wh @ H), ("w", "w", -Ww)])
        elif "w" in offsets:
            place(constant, "w", "w", -Ww)
            place(constant, "h", "h", -np.eye(H.shape[0]))
            scalar("gamma", [("e", "h", H.T @ _cholesky_upper(Wh).T)])
    else:
        Wx = weights.get("x", n)
        if "p" in offsets:
            place(constant, "p", "p", -Wx)
        if gamma_value is not None and nonlinear:
            place(constant, "e", "e", float(gamma_value) ** 2 * Wx)
        elif "g" in offsets:
            place(constant, "g", "g", -np.eye(n))
            scalar("gamma", [("e", "g", _cholesky_upper(Wx).T)])
        if form == "direct":
            R = (A + beta * np.eye(n)) @ se + D1 @ sd + select("p", n)
        else:
            R = beta * se + select("x", n) + select("p", n)
    if form == "dilated":
        sx = select("x")
        Gamma = (se + lam * sx).T
        Lambda = np.vstack([A @ se - sx + D1 @ sd, -C @ se - D2 @ sd])
    else:
        Gamma = -se.T
        Lambda = C @ se + D2 @ sd
    return Structure(form, rows, constant, R, tuple(scalars), tuple(coefficients), Gamma, Lambda)


def _cholesky_upper(w: np.ndarray) -> np.ndarray:
    """``T`` with ``T^T T = w``."""
    return np.linalg.cholesky((w + w.T) / 2).T


def null_space(matrix: np.ndarray, rtol: float = RANK_RTOL) -> tuple[np.ndarray, bool]:
    """An orthonormal basis of ker(matrix), and whether the rank decision dropped a
    singular value that is not zero to round-off.

    The rank counts the singular values above ``rtol`` times the largest (a nearly dependent
    C is treated as dependent). A kernel that is larger than the exact one makes the
    eliminated LMI stronger: its solutions stay valid, its infeasibility proves nothing.

    Examples
    --------
    >>> basis, truncated = null_space(np.array([[1.0, 1.0], [1.0, 1.0 + 1e-13]]))
    >>> basis.shape, truncated
    ((2, 1), True)
    """
    if matrix.shape[0] == 0:
        return np.eye(matrix.shape[1]), False
    _, values, vt = np.linalg.svd(matrix)
    top = values[0] if values.size else 0.0
    rank = int(np.sum(values > rtol * top)) if top > 0 else 0
    dropped = values[rank:]
    truncated = bool(dropped.size and dropped.max() > 100 * np.finfo(float).eps * top)
    return vt[rank:].T, truncated


@dataclass(frozen=True)
class Problem:
    """The eliminated LMIs ``F0_j + sum_i z_i F_ij <= -delta I`` in ``z = (svec P, s)``.

    ``blocks`` holds, for each LMI (ker Gamma^T, ker Lambda, then ``P > 0``), the basis
    ``W`` it is projected on (None for ``P``).
    """

    structure: Structure
    bases: tuple[np.ndarray, ...]
    truncated: bool
    n: int

    @property
    def variables(self) -> int:
        return self.n * (self.n + 1) // 2 + len(self.structure.scalars)

    def sizes(self) -> tuple[int, ...]:
        return (*(w.shape[1] for w in self.bases), self.n)

    def coefficient_bytes(self) -> float:
        return 8.0 * self.variables * sum(m * m for m in self.sizes())

    def dense_flops(self) -> float:
        """The flops of the Gram matrix CVXOPT's dense KKT solver forms per iteration."""
        return float(self.variables) ** 2 * sum(m * m for m in self.sizes())

    def solvable(self) -> bool:
        """Whether :func:`solve` has a KKT solver whose memory fits (see
        :data:`MAX_COEFFICIENT_BYTES`, :data:`MAX_STRUCTURED_BYTES`)."""
        from . import kronecker

        return (
            self.coefficient_bytes() <= MAX_COEFFICIENT_BYTES
            or kronecker.memory_bytes(self.n, self.variables) <= MAX_STRUCTURED_BYTES
        )


def eliminate(s: Structure, n: int) -> Problem:
    """The projection lemma's two LMIs (bases of ker Gamma^T and ker Lambda)."""
    basis_gamma, cut_gamma = null_space(s.Gamma.T)
    basis_lambda, cut_lambda = null_space(s.Lambda)
    bases = tuple(w for w in (basis_gamma, basis_lambda) if w.shape[1])
    return Problem(s, bases, cut_gamma or cut_lambda, n)


def _svec_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n)


def coefficient_matrices(problem: Problem) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each LMI: the constant ``F0`` (m x m) and the coefficients (m*m x variables),
    column ``i`` the column-major ``F_i`` of variable ``z_i``."""
    s, n = problem.structure, problem.n
    iu, ju = _svec_pairs(n)
    e = s.select("e")
    out = []
    for w in problem.bases:
        m = w.shape[1]
        left, right = e @ w, s.R @ w  # n x m: W^T (S_e^T P R) W = left^T P right
        # F_ij = left_i^T right_j + left_j^T right_i (+ transpose); i = j counted once
        pair = np.einsum("ta,tb->tab", left[iu], right[ju]) + np.einsum(
            "ta,tb->tab", left[ju], right[iu]
        )
        pair[iu == ju] /= 2
        pair += pair.transpose(0, 2, 1).copy()
        columns = [pair.reshape(len(iu), m * m).T]
        for coefficient in s.coefficients:
            columns.append((w.T @ coefficient @ w).reshape(m * m, 1, order="F"))
        out.append((w.T @ s.constant @ w, np.hstack(columns)))
    # P >= delta I, that is -P <= -delta I
    basis = np.zeros((n, n, len(iu)))
    basis[iu, ju, np.arange(len(iu))] = -1.0
    basis[ju, iu, np.arange(len(iu))] = -1.0
    out.append(
        (
            np.zeros((n, n)),
            np.hstack([basis.reshape(n * n, len(iu)), np.zeros((n * n, len(s.scalars)))]),
        )
    )
    return out


def farkas_system(problem: Problem) -> farkas.AffineSystem:
    """The eliminated LMIs without delta, for :func:`bgc.synthesis.farkas.verify`.

    In the variables ``z = (P[i, j] for i <= j (row by row), the scalars)`` of
    :func:`coefficient_matrices`, the blocks ``-(F0 + sum_i z_i F_i) > 0`` of each basis, then
    ``P > 0``, then one block per scalar: ``eps >= 0``, ``gamma >= 0``, ``tau > 0`` (the
    bounds of :func:`solve` without delta). A certificate of this system proves the eliminated
    LMIs infeasible for the computed bases ``W_b``; the observer maps it to the full LMI and
    measures it there (:func:`lifted`), which does not rely on ``W_b`` spanning the kernels.

    Parameters
    ----------
    problem : Problem

    Returns
    -------
    bgc.synthesis.farkas.AffineSystem
        Its blocks in the order of :class:`Solution`'s ``duals`` (the bases, ``P``), then the
        scalars in the order of ``problem.structure.scalars``.

    Examples
    --------
    >>> plant = forms.PlantData(A=-np.eye(2), C=np.array([[1.0, 0.0]]), D1=np.zeros((2, 1)),
    ...     D2=np.zeros((1, 1)), Q1=np.zeros((2, 0)), Q2=np.zeros((1, 0)), G=np.zeros((2, 0)),
    ...     H=np.zeros((0, 2)), lipschitz=0.0, psi_lipschitz=0.0)
    >>> s = structure("direct", plant, 0.5, 0.2, 0.0, nonlinear=False)
    >>> system = farkas_system(eliminate(s, 2))
    >>> [(b.name, b.size) for b in system.blocks]
    [('ker Gamma^T', 1), ('ker Lambda', 2), ('P', 2), ('eps', 1)]
    >>> system.variables
    ('P[0,0]', 'P[0,1]', 'P[1,1]', 'eps')
    """
    s, n = problem.structure, problem.n
    iu, ju = _svec_pairs(n)
    names = tuple(f"P[{i},{j}]" for i, j in zip(iu, ju, strict=True)) + s.scalars
    labels = ["ker Gamma^T", "ker Lambda"] if len(problem.bases) == 2 else []
    if not labels:  # one basis: the other kernel is empty
        labels = ["ker Gamma^T" if null_space(s.Gamma.T)[0].shape[1] else "ker Lambda"]
    blocks = []
    for label, (f0, g) in zip([*labels, "P"], coefficient_matrices(problem), strict=True):
        m = f0.shape[0]
        columns = g.reshape(m, m, -1, order="F").transpose(2, 0, 1)
        columns = (columns + columns.transpose(0, 2, 1)) / 2
        blocks.append(
            farkas.Block(label, -(f0 + f0.T) / 2, sp.csr_matrix(-farkas.svec(columns).T), True)
        )
    first = n * (n + 1) // 2
    for i, name in enumerate(s.scalars):
        column = sp.csr_matrix(([1.0], ([0], [first + i])), shape=(1, len(names)))
        blocks.append(farkas.Block(name, np.zeros((1, 1)), column, name == "tau"))
    return farkas.AffineSystem(names, tuple(blocks))


def lifted(problem: Problem, factors: list[np.ndarray] | tuple[np.ndarray, ...]) -> np.ndarray:
    """A factor of the full LMI's multiplier from those of the eliminated LMIs.

    Parameters
    ----------
    problem : Problem
    factors : sequence of numpy.ndarray
        ``V_b`` with ``Z_b = V_b V_b^T``, in the order of ``problem.bases``.

    Returns
    -------
    numpy.ndarray
        ``V_S = [W_1 V_1, W_2 V_2]``, so that ``V_S V_S^T = sum_b W_b Z_b W_b^T`` (in the
        structure's rows).
    """
    return np.hstack([w @ v for w, v in zip(problem.bases, factors, strict=True)])


@dataclass(frozen=True)
class Solution:
    """The outcome of :func:`solve`."""

    status: str  # CVXOPT's: "optimal", "primal infeasible", "dual infeasible", "unknown"
    P: np.ndarray | None
    scalars: dict[str, float]
    #: the dual matrices of the LMIs (a Farkas vector when the problem is infeasible), in the
    #: order of :func:`coefficient_matrices`; ``extra["bound_duals"]`` those of the scalars'
    #: bounds, by name
    duals: tuple[np.ndarray, ...] = ()
    seconds: float = 0.0
    iterations: int = 0
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def operator(problem: Problem, delta: float, bounds: dict[str, float]) -> Any:
    """The problem as a :class:`bgc.synthesis.kronecker.Operator` and its ``h``: the
    eliminated LMIs ``<= -delta I`` and ``P >= delta I`` (the blocks of
    :func:`coefficient_matrices`, in that order), the scalars' lower bounds."""
    from . import kronecker

    s, n = problem.structure, problem.n
    e = s.select("e")
    blocks = [
        kronecker.Block(
            e @ w,
            s.R @ w,
            w.T @ s.constant @ w,
            tuple(w.T @ f @ w for f in s.coefficients),
        )
        for w in problem.bases
    ]
    blocks.append(
        kronecker.Block(
            np.eye(n),
            -0.5 * np.eye(n),
            np.zeros((n, n)),
            tuple(np.zeros((n, n)) for _ in s.scalars),
        )
    )
    rows = [(s.scalars.index(name), value) for name, value in bounds.items() if name in s.scalars]
    op = kronecker.Operator(
        n,
        tuple(blocks),
        np.array([i for i, _ in rows], dtype=int),
        np.array([v for _, v in rows], dtype=float),
    )
    h = [-op.floors]
    for block in op.blocks:
        h.append((-block.constant - delta * np.eye(block.size)).reshape(-1, order="F"))
    return op, np.concatenate(h)


#: The KKT solver of :func:`solve` first: ``"structured"``
#: (:mod:`bgc.synthesis.kronecker`), ``"dense"`` (CVXOPT's own on the dense coefficient
#: matrices) or ``"auto"``: structured when the dense one's Gram matrix would take more than
#: :data:`STRUCTURED_FLOPS` per iteration (by measurement on the random plants of
#: ``benchmarks/observer_synthesis.py``, ``benchmarks/kkt_solvers.py``: below that, n up
#: to about 12, CVXOPT's own is as fast or faster; the direct form's solve at n = 20,
#: 1.2e8 flops, took 0.091 s structured against 0.155 s dense, at n = 60 4.5 s against 35 s,
#: the record ``kkt_solvers.json``).
KKT = "auto"
#: The crossover of ``"auto"`` (see :data:`KKT`).
STRUCTURED_FLOPS = 1e7
#: The structured KKT solver is skipped when its factorisation would hold more bytes.
MAX_STRUCTURED_BYTES = 4e9


def kkt_choice(problem: Problem) -> str:
    """The KKT solver :func:`solve` tries first for ``problem`` (:data:`KKT`)."""
    if KKT != "auto":
        return KKT
    return "structured" if problem.dense_flops() > STRUCTURED_FLOPS else "dense"


def solve(
    problem: Problem, objective: dict[str, float], delta: float, bounds: dict[str, float]
) -> Solution:
    """Solve the eliminated problem with CVXOPT's cone solver.

    First with the structured KKT solver (:mod:`bgc.synthesis.kronecker`, when :data:`KKT`
    is ``"structured"`` and its factorisation fits :data:`MAX_STRUCTURED_BYTES`); when that
    raises or ends undecided, with CVXOPT's own KKT solvers on the dense coefficient
    matrices (:func:`solve_dense`), if those fit :data:`MAX_COEFFICIENT_BYTES`.
    ``extra["kkt"]`` says which one answered.

    Parameters
    ----------
    problem : Problem
    objective : dict
        The cost of each scalar (e.g. ``{"eps": 1.0}``; ``{"gamma": -1.0}`` maximises gamma).
    delta : float
        The margin of the strict inequalities.
    bounds : dict
        Lower bounds of scalars (``eps >= 0``, ``tau >= delta``, ...).
    """
    structured = None
    if kkt_choice(problem) == "structured":
        structured = solve_structured(problem, objective, delta, bounds)
        if structured.status in ("optimal", "primal infeasible", "dual infeasible"):
            return structured
    if problem.coefficient_bytes() > MAX_COEFFICIENT_BYTES:
        if structured is not None:
            return structured
        return Solution("error", None, {}, error="the dense coefficients do not fit")
    dense = solve_dense(problem, objective, delta, bounds)
    if structured is not None:
        extra = {**dense.extra, "structured": structured.status}
        return replace(dense, seconds=dense.seconds + structured.seconds, extra=extra)
    return dense


def _objective(s: Structure, variables: int, first: int, objective: dict[str, float]) -> np.ndarray:
    c = np.zeros(variables)
    for name, cost in objective.items():
        if name in s.scalars:
            c[first + s.scalars.index(name)] = cost
    return c


def _unpacked(s: Structure, n: int, x: Any) -> tuple[np.ndarray, dict[str, float]]:
    z = np.array(x).ravel()
    first = n * (n + 1) // 2
    P = np.zeros((n, n))
    iu, ju = _svec_pairs(n)
    P[iu, ju] = z[:first]
    P[ju, iu] = z[:first]
    return P, {name: float(z[first + i]) for i, name in enumerate(s.scalars)}


def solve_structured(
    problem: Problem, objective: dict[str, float], delta: float, bounds: dict[str, float]
) -> Solution:
    """:func:`solve` by CVXOPT's ``conelp`` with the structured KKT solver alone."""
    from . import kronecker

    s, n = problem.structure, problem.n
    op, h = operator(problem, delta, bounds)
    if kronecker.memory_bytes(n, op.variables) > MAX_STRUCTURED_BYTES:
        return Solution("error", None, {}, error="the structured KKT system does not fit")
    c = _objective(s, problem.variables, n * (n + 1) // 2, objective)
    start = time.perf_counter()
    try:
        result, used, earlier = kronecker.conelp(op, c, h, CVXOPT_OPTIONS)
    except (ValueError, ArithmeticError) as error:
        return Solution(
            "error",
            None,
            {},
            seconds=time.perf_counter() - start,
            error=f"{type(error).__name__}: {error}",
            extra={"kkt": "structured"},
        )
    seconds = time.perf_counter() - start
    status = result["status"]
    rows = [name for name in bounds if name in s.scalars]
    duals: tuple[np.ndarray, ...] = ()
    linear: list[float] = []
    if result.get("z") is not None:
        z = np.array(result["z"]).ravel()
        linear = z[: len(rows)].tolist()
        duals = tuple(
            kronecker.from_lower(z[a:b], block.size)
            for block, (a, b) in zip(op.blocks, used.layout.offsets, strict=True)
        )
    extra = {
        "kkt": "structured",
        "operator": "function" if used.dense is None else "dense",
        "dense_operator": earlier,
        "factorisations": used.factorisations,
        "shifted": used.shifted,
        "bound_duals": {name: float(v) for name, v in zip(rows, linear, strict=False)},
    }
    iterations = int(result.get("iterations", 0))
    if result["x"] is None:
        return Solution(status, None, {}, duals, seconds, iterations, extra=extra)
    P, scalars = _unpacked(s, n, result["x"])
    return Solution(status, P, scalars, duals, seconds, iterations, extra=extra)


def solve_dense(
    problem: Problem, objective: dict[str, float], delta: float, bounds: dict[str, float]
) -> Solution:
    """:func:`solve` by CVXOPT's ``solvers.sdp`` with dense coefficient matrices and its own
    KKT solvers (:data:`KKT_SOLVERS`)."""
    import cvxopt

    s, n = problem.structure, problem.n
    blocks = coefficient_matrices(problem)
    variables = problem.variables
    first = n * (n + 1) // 2
    c = _objective(s, variables, first, objective)
    gs = [cvxopt.matrix(g) for _, g in blocks]
    hs = [cvxopt.matrix(-f0 - delta * np.eye(f0.shape[0])) for f0, _ in blocks]
    rows = [(s.scalars.index(name), value) for name, value in bounds.items() if name in s.scalars]
    kwargs: dict[str, Any] = {}
    if rows:
        gl = np.zeros((len(rows), variables))
        hl = np.zeros(len(rows))
        for r, (index, value) in enumerate(rows):
            gl[r, first + index] = -1.0
            hl[r] = -value
        kwargs = {"Gl": cvxopt.matrix(gl), "hl": cvxopt.matrix(hl)}
    start = time.perf_counter()
    result, failure = _sdp(c, gs, hs, kwargs)
    seconds = time.perf_counter() - start
    if result is None:
        return Solution("error", None, {}, seconds=seconds, error=failure, extra={"kkt": "dense"})
    status = result["status"]
    duals = tuple(np.array(z) for z in result["zs"]) if result.get("zs") is not None else ()
    linear: list[float] = (
        np.array(result["zl"]).ravel().tolist() if rows and result.get("zl") is not None else []
    )
    extra = {
        "kkt": "dense",
        "bound_duals": {
            s.scalars[index]: float(z) for (index, _), z in zip(rows, linear, strict=False)
        },
    }
    iterations = int(result.get("iterations", 0))
    if result["x"] is None:
        return Solution(status, None, {}, duals, seconds, iterations, extra=extra)
    P, scalars = _unpacked(s, n, result["x"])
    return Solution(status, P, scalars, duals, seconds, iterations, extra=extra)


#: CVXOPT's KKT solvers tried in turn (as picos does).
KKT_SOLVERS = ("chol", "ldl")


def _sdp(
    c: np.ndarray,
    gs: list[Any],
    hs: list[Any],
    kwargs: dict[str, Any],
    kkt_solvers: tuple[str, ...] = KKT_SOLVERS,
) -> tuple[dict[str, Any] | None, str | None]:
    """CVXOPT's ``solvers.sdp`` with :data:`CVXOPT_OPTIONS`: its result (None when every KKT
    solver raised) and the last failure in words. As picos does, the Cholesky KKT solver
    first, LDL when it fails or ends undecided."""
    import cvxopt
    import cvxopt.solvers

    result, failure = None, None
    for kkt in kkt_solvers:
        try:
            result = cvxopt.solvers.sdp(
                cvxopt.matrix(c),
                Gs=gs,
                hs=hs,
                options=dict(CVXOPT_OPTIONS),
                kktsolver=kkt,
                **kwargs,
            )
        except (ValueError, ArithmeticError) as error:
            failure = f"{type(error).__name__}: {error}"
            result = None
            continue
        if result["status"] != "unknown":
            break
    return result, failure


#: The KKT solvers of :func:`least_norm_gain`: Cholesky alone. Its last iterate is returned
#: also when CVXOPT ends undecided (it is checked as any answer); LDL factors the whole
#: KKT system densely and took 6.8 s where Cholesky took 0.01 s (dilated form, n = 20).
GAIN_KKT_SOLVERS = ("chol",)
#: The multiples of the least admissible rho tried by :func:`recover_gain`.
RHO_FACTORS = (1.5, 4.0, 16.0, 100.0)


def recover_gain(
    s: Structure, P: np.ndarray, scalars: dict[str, float], shift: float = 0.0
) -> tuple[np.ndarray, float]:
    """The gain variables ``K`` for the found ``P`` and scalars, in closed form.

    Returns ``K`` and the largest eigenvalue of the full LMI at it (negative when it holds).
    ``K = -rho Gamma^T Phi Lambda^T (Lambda Phi Lambda^T)^-1`` with
    ``Phi = (rho Gamma Gamma^T - Psi)^-1``; ``Lambda`` is first reduced to its row space
    (the rank decision of :func:`null_space`), the gain then mapped back by least norm.
    With ``shift = delta`` the lemma is applied to ``Psi + delta I``: when the eliminated
    LMIs hold with the margin ``2 delta`` (so ``W^T (Psi + delta I) W <= -delta I`` on both
    orthonormal bases), the gain makes the full LMI ``< -delta I``.

    Raises
    ------
    numpy.linalg.LinAlgError
        When ``Psi`` fails the condition on ker(Gamma^T) (no rho gives Phi > 0).
    """
    target = s.psi(P, scalars)
    psi = target + shift * np.eye(s.size)
    Gamma = s.Gamma
    u, values, vt = np.linalg.svd(s.Lambda, full_matrices=False)
    rank = int(np.sum(values > RANK_RTOL * values[0])) if values.size and values[0] > 0 else 0
    lam_r = vt[:rank]  # Lambda = u_r diag(values_r) lam_r
    # least rho: rho Gamma Gamma^T - Psi > 0, i.e. (Gamma has orthogonal columns here)
    # the Schur complement of Psi's part on ker Gamma^T
    basis, _ = null_space(Gamma.T)
    q, _ = np.linalg.qr(Gamma)
    inner = basis.T @ psi @ basis
    cross = q.T @ psi @ basis
    schur = (
        q.T @ psi @ q - cross @ np.linalg.solve(inner, cross.T) if basis.shape[1] else q.T @ psi @ q
    )
    gram_min = float(np.linalg.eigvalsh(Gamma.T @ Gamma).min())
    rho0 = max(float(np.linalg.eigvalsh((schur + schur.T) / 2).max()), 0.0) / gram_min
    rho0 = max(rho0, 1e-12 * max(1.0, float(np.abs(psi).max())))
    best: tuple[float, np.ndarray] | None = None
    for factor in RHO_FACTORS:
        rho = factor * rho0
        phi = np.linalg.inv(rho * Gamma @ Gamma.T - psi)
        phi = (phi + phi.T) / 2
        middle = lam_r @ phi @ lam_r.T
        k_r = -rho * Gamma.T @ phi @ lam_r.T @ np.linalg.inv(middle)
        K = (k_r / values[:rank]) @ u[:, :rank].T
        term = Gamma @ K @ s.Lambda
        worst = float(np.linalg.eigvalsh(target + term + term.T).max())
        if best is None or worst < best[0]:
            best = (worst, K)
    assert best is not None
    return best[1], best[0]


def values_of(
    s: Structure, P: np.ndarray, scalars: dict[str, float], K: np.ndarray, gamma_value: float | None
) -> forms.Values:
    """The decision values of the full form (:class:`~bgc.synthesis.lmi.Values`)."""
    n = P.shape[0]
    gamma = gamma_value if gamma_value is not None else scalars["gamma"]
    eps = scalars.get("eps", 0.0)
    if s.form == "dilated":
        return forms.Values(P=P, gamma=gamma, eps=eps, X=K[:, :n].T.copy(), N=K[:, n:].copy())
    return forms.Values(P=P, gamma=gamma, eps=eps, Y=K, tau=scalars.get("tau"))


@dataclass(frozen=True)
class GainStep:
    """The outcome of :func:`least_norm_gain`: CVXOPT's status (``optimal``, or ``unknown``
    with its last iterate), ``Ls`` (None when there is no iterate or CVXOPT found the problem
    infeasible), the bound ``t`` it reached, tau (structured form with tau free)."""

    status: str
    Ls: np.ndarray | None
    t: float | None = None
    tau: float | None = None
    seconds: float = 0.0
    iterations: int = 0
    error: str | None = None


def gain_map(
    s: Structure, P: np.ndarray, scalars: dict[str, float], X: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The full LMI at fixed ``P``, ``X`` and scalars as ``M0 + U Ls V + (U Ls V)^T``.

    The gain variables are ``K = P Ls`` (direct, structured: ``Y = P Ls``) or ``K = [X^T,
    X^T Ls]`` (dilated: ``N = X^T Ls``), so ``Gamma K Lambda = U Ls V`` with ``U = Gamma P``,
    ``V = Lambda``, or ``U = Gamma X^T``, ``V`` the last ``p`` rows of ``Lambda`` and the
    first ``n`` rows' term ``Gamma X^T Lambda_x`` moved into ``M0``. A scalar ``tau`` of the
    structure is left out of ``M0`` (it is a variable of the step): ``M0`` is ``Psi`` at
    ``tau = 0``.

    Returns
    -------
    M0, U, V : numpy.ndarray
    """
    n = P.shape[0]
    fixed = {name: value for name, value in scalars.items() if name != "tau"}
    M0 = s.psi(P, {**fixed, "tau": 0.0})
    if s.form == "dilated":
        if X is None:
            raise ValueError("the dilated form's step needs X")
        U = s.Gamma @ X.T
        term = U @ s.Lambda[:n]
        M0 = M0 + term + term.T
        V = s.Lambda[n:]
    else:
        U, V = s.Gamma @ P, s.Lambda
    return M0, U, V


def _gain_columns(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Column ``i p + j`` the column-major ``left_i right_j^T + right_j left_i^T`` (``left_i``
    the ``i``-th column of ``left``, ``right_j`` the ``j``-th row of ``right``): the
    coefficient of ``Ls[i, j]`` in ``He(left Ls right)``."""
    term = np.einsum("ai,jb->ijab", left, right)
    term = term + term.transpose(0, 1, 3, 2)
    m = left.shape[0]
    return term.reshape(-1, m * m).T


def row_scales(matrix: np.ndarray) -> np.ndarray:
    """Powers of two ``d`` that make the congruence ``diag(d) M diag(d)`` of a symmetric
    ``M`` equilibrated: ``d_i^2`` the inverse of row ``i``'s largest entry, rounded to a
    power of two (a row of zeros keeps 1). A congruence changes no eigenvalue's sign, and
    the powers of two change no digit.

    Parameters
    ----------
    matrix : numpy.ndarray
        The symmetric matrix (square).

    Returns
    -------
    numpy.ndarray
        ``d``, one power of two per row.

    Examples
    --------
    >>> row_scales(np.array([[1.2e10, 3.0], [3.0, 2.0]])).tolist()
    [7.62939453125e-06, 0.5]
    """
    largest = np.abs(matrix).max(axis=1) if matrix.size else np.zeros(0)
    largest = np.where((largest > 0) & np.isfinite(largest), largest, 1.0)
    return np.ldexp(1.0, -np.rint(np.log2(largest) / 2).astype(int))


def _without_constant_rows(
    M0: np.ndarray, U: np.ndarray, V: np.ndarray, F_tau: np.ndarray, margins: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The LMI ``M0 + He(U Ls V) + tau F_tau <= -diag(margins)`` with its constant rows (no
    variable enters them: the ``p`` row of ``P P``'s Schur factor, psi's ``h`` row, ...)
    eliminated by the exact Schur complement: with ``M = [[A(x), B], [B^T, D]]``, ``B`` and
    ``D`` constant and ``D + diag(m_D) < 0``, ``M <= -diag(m)`` exactly when ``A(x) - B (D +
    diag(m_D))^-1 B^T <= -diag(m_A)``. Unchanged when there is no such row or ``D +
    diag(m_D)`` is not negative definite (the LMI then has no solution, and the solver says
    so). Returns the matrices and the margins of the rows kept."""
    variable = np.any(U != 0, axis=1) | np.any(V != 0, axis=0) | np.any(F_tau != 0, axis=1)
    if variable.all():
        return M0, U, V, F_tau, margins
    fixed = ~variable
    D = M0[np.ix_(fixed, fixed)] + np.diag(margins[fixed])
    if not float(np.linalg.eigvalsh((D + D.T) / 2).max()) < 0:
        return M0, U, V, F_tau, margins
    B = M0[np.ix_(variable, fixed)]
    A = M0[np.ix_(variable, variable)] - B @ np.linalg.solve(D, B.T)
    return (
        (A + A.T) / 2,
        U[variable],
        V[:, variable],
        F_tau[np.ix_(variable, variable)],
        margins[variable],
    )


def _primal_start(
    start: tuple[np.ndarray, float | None],
    columns: np.ndarray,
    n: int,
    p: int,
    gs: list[Any],
    hs: list[Any],
    kwargs: dict[str, Any],
) -> dict[str, Any] | None:
    """CVXOPT's ``primalstart`` (``x``, ``ss``, ``sl``) at the gain and tau of ``start``
    with ``t`` a little above its norm, in CVXOPT's variables ``x = z / columns``; None
    unless every slack is positive definite."""
    import cvxopt

    gain, tau = start
    count = columns.size
    z = np.zeros(count)
    z[: n * p] = np.asarray(gain, dtype=float).ravel()
    z[n * p] = 1.01 * float(np.linalg.norm(gain, 2)) + 1e-12 * columns[n * p]
    if count > n * p + 1:
        if tau is None:
            return None
        z[-1] = tau
    x = z / columns
    slacks = []
    for g, h in zip(gs, hs, strict=True):
        size = h.size[0]
        slack = np.array(h) - (np.array(g) @ x).reshape(size, size, order="F")
        slack = (slack + slack.T) / 2
        if not float(np.linalg.eigvalsh(slack).min()) > 0:
            return None
        slacks.append(cvxopt.matrix(slack))
    primal: dict[str, Any] = {"x": cvxopt.matrix(x), "ss": slacks}
    if "Gl" in kwargs:
        linear = np.array(kwargs["hl"]).ravel() - np.array(kwargs["Gl"]) @ x
        if not float(linear.min()) > 0:
            return None
        primal["sl"] = cvxopt.matrix(linear)
    return primal


def least_norm_gain(
    s: Structure,
    P: np.ndarray,
    scalars: dict[str, float],
    margin: float,
    X: np.ndarray | None = None,
    tau_floor: float | None = None,
    gain_bound: tuple[float, np.ndarray, np.ndarray] | None = None,
    start: tuple[np.ndarray, float | None] | None = None,
) -> GainStep:
    """The gain ``Ls`` of least ``||Ls||_2`` for which the full LMI at fixed ``P`` (``X``),
    gamma and eps is ``<= -margin I``: a small dense SDP solved by CVXOPT directly.

    Minimise ``t`` over ``z = (Ls, t[, tau])`` (``n p + 1`` or ``n p + 2`` variables) subject
    to ``M0 + He(U Ls V) + tau F_tau <= -margin I`` (:func:`gain_map`) and ``[[t I, Ls],
    [Ls^T, t I]] >= 0``, ``tau >= tau_floor`` when the structure has a free tau. The LMI
    is first equilibrated by the congruence ``diag(d)`` (:func:`row_scales` of ``M0 + tau0
    F_tau``, ``tau0`` the start's tau or ``tau_floor``), which keeps the inequality exactly
    as ``diag(d) M diag(d) <= -margin diag(d)^2`` (rows ten orders apart, as the SI hydraulic
    cylinder's at P = I, made CVXOPT call the problem primal infeasible); each gain entry and
    tau is a power of two times CVXOPT's variable, so that its largest coefficient there is
    about 1, and ``t`` is scaled as the largest gain entry. The rows no variable enters are
    then taken out by their exact Schur complement (:func:`_without_constant_rows`), and the
    LMI block is divided by its largest coefficient (a positive factor changes no solution;
    the margin is divided alike).

    Parameters
    ----------
    s : Structure
        Of the LMI that was solved (balanced coordinates, its weights).
    P : numpy.ndarray
        The fixed P (balanced).
    scalars : dict
        The fixed scalars (``eps``; ``gamma`` when it was free); ``tau`` is a variable.
    margin : float
        The margin of the strict inequality.
    X : numpy.ndarray, optional
        The fixed X (dilated form).
    tau_floor : float, optional
        The least tau (structured form with tau free).
    gain_bound : (float, numpy.ndarray, numpy.ndarray), optional
        ``(b, Wx, Wy)``: also ``[[b Wx, P Ls], [Ls^T P, b Wy]] >= 0`` (direct and structured
        forms: the user's ``||L|| <= b`` with ``P >= Wx``, :func:`bgc.synthesis.observer`).
    start : (numpy.ndarray, float or None), optional
        A gain and tau to start from (the found one); used as CVXOPT's primal start when it
        is strictly feasible (every slack positive definite), else ignored. From a strictly
        feasible start the iterates stay feasible, and CVXOPT needs fewer steps.

    Returns
    -------
    GainStep

    Examples
    --------
    >>> plant = forms.PlantData(A=np.eye(2), C=np.array([[1.0, 0.0], [0.0, 1.0]]),
    ...     D1=np.zeros((2, 0)), D2=np.zeros((2, 0)), Q1=np.zeros((2, 0)),
    ...     Q2=np.zeros((2, 0)), G=np.zeros((2, 0)), H=np.zeros((0, 2)), lipschitz=0.0,
    ...     psi_lipschitz=0.0)
    >>> s = structure("direct", plant, 0.0, 0.2, 0.0, nonlinear=False)
    >>> step = least_norm_gain(s, np.eye(2), {}, 1e-6)
    >>> step.status, bool(abs(step.t - 1.5) < 1e-5)  # A - L: 2 - 2 l + 1 < 0 needs l > 1.5
    ('optimal', True)
    """
    import cvxopt

    n = P.shape[0]
    p = s.Lambda.shape[0] - (n if s.form == "dilated" else 0)
    M0, U, V = gain_map(s, P, scalars, X)
    tau_free = "tau" in s.scalars
    F_tau = s.coefficients[s.scalars.index("tau")] if tau_free else np.zeros_like(M0)
    # equilibrated by the congruence diag(d) (rows of the SI hydraulic cylinder's LMI
    # differ by ten orders: CVXOPT then called the problem primal infeasible), the margin
    # kept exactly: diag(d) M diag(d) <= -margin diag(d)^2
    tau0 = start[1] if start is not None and start[1] is not None else tau_floor
    d = row_scales(M0 + (1.0 if tau0 is None else float(tau0)) * F_tau)
    M0, U, V, F_tau = d[:, None] * M0 * d[None, :], d[:, None] * U, V * d[None, :], F_tau
    F_tau = d[:, None] * F_tau * d[None, :]
    M0, U, V, F_tau, margins = _without_constant_rows(M0, U, V, F_tau, margin * d * d)
    m = M0.shape[0]
    count = n * p + 1 + int(tau_free)
    # the LMI block: columns (Ls, t, tau)
    lmi = np.zeros((m * m, count))
    lmi[:, : n * p] = _gain_columns(U, V)
    if tau_free:
        lmi[:, -1] = F_tau.reshape(-1, order="F")
    # the variables scaled alike, z = columns * x with x CVXOPT's: each gain entry and tau by
    # its column's largest coefficient (a power of two), t by the largest gain entry's scale
    # (the norm block's coefficients then at most 1)
    columns = np.ones(count)
    largest = np.abs(lmi).max(axis=0)
    columns[: n * p] = row_scales(np.diag(largest[: n * p])) ** 2
    if tau_free:
        columns[-1] = row_scales(np.diag(largest[-1:]))[0] ** 2
    columns[n * p] = columns[: n * p].max() if n * p else 1.0
    lmi = lmi * columns[None, :]
    scale = max(float(np.abs(M0).max()), float(np.abs(lmi).max()), np.finfo(float).tiny)
    blocks = [(lmi / scale, (-M0 - np.diag(margins)) / scale)]
    # [[t I, Ls], [Ls^T, t I]] >= 0 as -(...) <= 0, divided by t's scale
    size = n + p
    norm = np.zeros((size, size, count))
    for i in range(n):
        for j in range(p):
            norm[i, n + j, i * p + j] = norm[n + j, i, i * p + j] = -1.0
    norm[np.arange(size), np.arange(size), n * p] = -1.0
    blocks.append(
        (
            norm.reshape(size * size, count) * columns[None, :] / columns[n * p],
            np.zeros((size, size)),
        )
    )
    if gain_bound is not None:
        bound, wx, wy = gain_bound
        block = np.zeros((size * size, count))
        block[:, : n * p] = -_gain_columns(np.vstack([P, np.zeros((p, n))]), np.eye(p, size, n))
        limit = bound * np.block([[wx, np.zeros((n, p))], [np.zeros((p, n)), wy]])
        blocks.append((block * columns[None, :], limit))
    gs = [cvxopt.matrix(g) for g, _ in blocks]
    hs = [cvxopt.matrix(h) for _, h in blocks]
    kwargs: dict[str, Any] = {}
    if tau_free:
        gl = np.zeros((1, count))
        gl[0, -1] = -1.0
        floor = 0.0 if tau_floor is None else tau_floor
        kwargs = {"Gl": cvxopt.matrix(gl), "hl": cvxopt.matrix(np.array([-floor / columns[-1]]))}
    c = np.zeros(count)
    c[n * p] = 1.0
    if start is not None:
        primal = _primal_start(start, columns, n, p, gs, hs, kwargs)
        if primal is not None:
            kwargs = {**kwargs, "primalstart": primal}
    began = time.perf_counter()
    result, failure = _sdp(c, gs, hs, kwargs, GAIN_KKT_SOLVERS)
    seconds = time.perf_counter() - began
    if result is None:
        return GainStep("error", None, seconds=seconds, error=failure)
    iterations = int(result.get("iterations", 0))
    if result["status"] not in ("optimal", "unknown") or result["x"] is None:
        return GainStep(result["status"], None, seconds=seconds, iterations=iterations)
    z = np.array(result["x"]).ravel() * columns
    return GainStep(
        result["status"],
        z[: n * p].reshape(n, p),
        float(z[n * p]),
        float(z[-1]) if tau_free else None,
        seconds,
        iterations,
    )


def lmi_rows(problem: Problem) -> int:
    """The largest eliminated LMI's size."""
    return max(problem.sizes())
