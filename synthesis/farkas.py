"""Certificates of infeasibility of the observer LMIs, checked without trusting the solver.

A status ``infeasible`` must be a proof, not a solver's opinion. This module states the system
that was solved as a list of affine matrix inequalities (:class:`AffineSystem`), takes candidate
multipliers from the solver's duals or from an auxiliary problem (:func:`auxiliary`), and checks
them with numpy alone (:func:`verify`).

The system and the theorem
--------------------------
The observer problem is a system of affine matrix inequalities in the decision variables
``x`` (the entries of ``P``, ``X``, ``N``, ``Y`` and the free scalars)::

    F_j(x) = F_j0 + sum_i x_i F_ji  >= 0,   j = 1 .. q,

with symmetric ``F_j0, F_ji``: ``P`` itself (strictly positive), ``-M(x)`` for the LMI
``M(x) < 0`` (strict), ``gamma``, ``eps`` (nonnegative), ``tau`` (strictly positive) and, with
a gain bound, ``P - I`` and ``[[k I, Y], [Y^T, k I]]``. The margin ``delta`` that the solve adds
to the strict inequalities is *not* part of ``F_j0``: the certificate is for the strict system,
whatever delta (an absolute margin depends on the units).

**Theorem of alternatives** for LMIs (the strict case is worked out in Boyd & Vandenberghe,
*Convex Optimization*, section 5.9.4; the proof is one line each way):

(a) If there are ``Z_j >= 0`` (positive semidefinite) with ``sum_j <Z_j, F_ji> = 0`` for
    every variable ``i`` and ``c = sum_j <Z_j, F_j0> < 0``, then no ``x`` has every
    ``F_j(x) >= 0``, so none has every ``F_j(x) > 0``: for such an ``x``,
    ``0 <= sum_j <Z_j, F_j(x)> = c < 0``. No condition on the system is needed.
(b) Conversely, the strict system ``F_j(x) > 0`` has no solution if and only if there are
    ``Z_j >= 0``, not all zero, with the same equalities and ``c <= 0`` (separate the affine
    set ``{F(x)}`` from the open cone of positive definite block-diagonal matrices; there is
    no constraint qualification and no duality gap for a strict system).

Only (a) with ``c < 0`` survives round-off: a certificate with ``c = 0`` (a strict system whose
closure is feasible, e.g. the dilated form exactly at its gamma ceiling on some plants) is lost
in the last bit, and such a system is reported ``solver-failed``, never ``infeasible``. A
verified certificate proves the closed system ``F_j(x) >= 0`` infeasible, hence the strict
LMI infeasible for every margin ``delta >= 0``.

The check
---------
:func:`verify` never uses the solver's claims. It

1. projects the candidate onto the subspace ``{Z : sum_j <Z_j, F_ji> = 0 for all i}`` (least
   squares, the coefficient columns normalised);
2. writes each block as ``Z_j = V_j V_j^T`` from its leading eigenvectors (positive
   semidefinite by construction, whatever the round-off in ``V_j``) and moves ``V`` onto the
   equalities by Gauss-Newton steps (:func:`verify`). A variable whose coefficients are
   semidefinite of one sign in every block (``eps``: its bound and ``-eps Td^2`` in the LMI)
   forces every certificate off their ranges (its equality is a sum of terms of one sign);
   ``V`` is kept orthogonal to them (:func:`_forced`), where Gauss-Newton alone stalls (that
   equality's derivative vanishes with ``V``'s part in those ranges);
3. computes the residuals ``r_i = sum_j <Z_j, F_ji>`` and ``c = sum_j <Z_j, F_j0>`` in
   extended precision (:data:`EXTENDED`, 64-bit significands on x86) from the doubles ``V_j``
   and ``F_ji``, and adds to them a rigorous bound of their error (:func:`_measured`: of the
   order of ``(nnz + rank) v + u`` relative to the sums of absolute values, ``v`` the extended
   and ``u`` the double unit round-off, the ``u`` only for the rounded ``sqrt(2)`` of the
   off-diagonal entries);
4. accepts when ``c < 0`` and the *radius* ``R`` below is at least :data:`RADIUS_MIN`.

:func:`measure` is step 3 and 4 alone, for factors found elsewhere (a certificate of the
observer's eliminated LMIs mapped to the full system, :mod:`bgc.synthesis.eliminated`).

A semidefinite ``Z`` never meets the equalities exactly in floating point, and a nonzero
residual cannot be paid for by a margin on ``c`` alone (clipping negative eigenvalues after
the projection breaks the equalities again): the feasible set is unbounded, and ``r^T x`` is
not.
What the residual allows is exact: for every solution ``x`` of the closed system,
``0 <= <Z, F(x)> = c + sum_i r_i x_i``, so every solution has
``sum_i ||x_i F_i||_F >= R ||F_0||_F`` with::

    margin   eta = -c / (tr Z ||F_0||_F),
    residual rho = max_i |r_i| / (tr Z ||F_i||_F),
    radius   R   = eta / rho.

All three are invariant under a rescaling of the variables, of the multipliers and of the whole
system. With ``R >= 1e10``, a solution would have to be made of terms ten orders of magnitude
above the constant part of the LMI: far beyond what any solver resolves in double precision.
Equivalently, ``Z`` is an exact certificate (a) for the system whose coefficient matrices
``F_ji`` are changed by at most ``rho tr Z / ||Z||_F`` relative (Frobenius norm): a backward
error at the level of the round-off that formed them.

A congruence ``F_j -> T_j^T F_j T_j`` with an invertible change of variables (the balancing of
the plant) maps certificates as ``Z_j -> T_j Z_j T_j^T`` (:func:`congruent`):
``<T Z T^T, F> = <Z, T^T F T>``, so the equalities and ``c`` are unchanged.

Examples
--------
``x > 0`` and ``-1 - x > 0`` have no common solution; ``Z = (1, 1)`` proves it:

>>> system = AffineSystem(("x",), (
...     Block("x > 0", np.zeros((1, 1)), sp.csr_matrix([[1.0]]), True),
...     Block("-1 - x > 0", -np.ones((1, 1)), sp.csr_matrix([[-1.0]]), True)))
>>> proof = verify(system, [np.ones((1, 1)), np.ones((1, 1))], "by hand")
>>> proof.verified, round(proof.margin, 9)
(True, 0.5)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import lmi as forms

#: The least radius R of a verified certificate (see the module docstring).
RADIUS_MIN = 1e10
#: Unit round-off of IEEE double precision.
UNIT_ROUNDOFF = 2.0**-53
#: The scale of the unit vectors at which the affine map is evaluated: 2**PROBE_BITS times the
#: largest constant entry, a power of two (see :func:`affine_system`).
PROBE_BITS = 100
_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class Block:
    """One inequality ``F(x) = constant + sum_i x_i F_i >= 0`` (``> 0`` when ``strict``).

    ``coefficients`` holds ``svec(F_i)`` as its columns (:func:`svec`: the scaled upper
    triangle, column-major, off-diagonal entries times sqrt(2), so that the dot product of two
    vectors is the trace product of the matrices).
    """

    name: str
    constant: np.ndarray
    coefficients: sp.csr_matrix
    strict: bool

    @property
    def size(self) -> int:
        return self.constant.shape[0]


@dataclass(frozen=True)
class AffineSystem:
    """Affine matrix inequalities over the variables named in ``variables``."""

    variables: tuple[str, ...]
    blocks: tuple[Block, ...]


@dataclass(frozen=True)
class Certificate:
    """The outcome of :func:`verify`: the checked multipliers and the measures of the check.

    ``value`` is the upper bound of ``c = sum_j <Z_j, F_j0>`` for ``tr Z = 1``; ``margin``,
    ``residual`` and ``radius`` as in the module docstring; ``dropped`` the part of the
    candidate's trace (eigenvalues, negative ones included) left out of the face.
    """

    verified: bool
    source: str
    value: float
    margin: float
    residual: float
    radius: float
    dropped: float
    multipliers: tuple[np.ndarray, ...]
    detail: str
    #: ``V_j`` with ``multipliers[j] = V_j V_j^T`` (the factors that were measured).
    factors: tuple[np.ndarray, ...] = ()

    def record(self) -> dict[str, Any]:
        """The JSON form (``observer.solver.certificate``)."""
        return {
            "verified": self.verified,
            "source": self.source,
            "margin": _finite(self.margin),
            "residual": _finite(self.residual),
            "radius": _finite(self.radius),
        }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def svec(matrix: np.ndarray) -> np.ndarray:
    """The scaled upper triangle of a symmetric matrix, column-major (Clarabel's layout);
    of each matrix of a stack ``(..., n, n)``.

    >>> svec(np.array([[1.0, 2.0], [2.0, 3.0]])).round(4).tolist()
    [1.0, 2.8284, 3.0]
    """
    n = matrix.shape[-1]
    cols, rows = np.tril_indices(n)  # (j, i) with i <= j, ordered by j then i
    values = matrix[..., rows, cols].astype(float)
    return np.where(rows == cols, values, values * _SQRT2)


def smat(vector: np.ndarray, n: int) -> np.ndarray:
    """Invert :func:`svec` (on the last axis).

    >>> smat(svec(np.array([[1.0, 2.0], [2.0, 3.0]])), 2).tolist()
    [[1.0, 2.0], [2.0, 3.0]]
    """
    cols, rows = np.tril_indices(n)
    values = np.where(rows == cols, vector, vector / _SQRT2)
    matrix = np.zeros((*np.shape(vector)[:-1], n, n))
    matrix[..., rows, cols] = values
    matrix[..., cols, rows] = values
    return matrix


def affine_system(
    names: Sequence[str],
    strict: Sequence[bool],
    evaluate: Callable[[np.ndarray], Sequence[np.ndarray]],
    variables: Sequence[str],
) -> AffineSystem:
    """Extract the coefficients of an affine map of symmetric matrices by evaluating it.

    ``evaluate(x)`` returns the matrices ``F_j(x)``. The coefficient of ``x_i`` is
    ``(F(t e_i) - F(0)) / t`` with ``t`` a power of two, 2**:data:`PROBE_BITS` times the
    largest constant entry: for an affine map evaluated in floating point, ``F(t e_i) = F_0 +
    t F_i`` rounds to ``t F_i`` (relative error ``u (1 + |F_0| / (t |F_i|))`` per entry, ``u``
    the unit round-off) wherever ``F_i`` is not 0, and to ``F_0`` exactly where it is, so the
    difference divided by ``t`` is ``F_i`` to the last bit however large ``F_0`` is
    (``M(e_i) - M(0)`` would lose ``|F_0| / |F_i|`` in relative accuracy). ``t`` is halved
    (by 2**64) while an evaluation overflows.

    Parameters
    ----------
    names, strict : sequence
        Name and strictness of each block.
    evaluate : callable
        The affine map, from a vector of ``len(variables)`` numbers.
    variables : sequence of str
        The names of the coordinates.

    Returns
    -------
    AffineSystem

    Examples
    --------
    >>> s = affine_system(["P"], [True], lambda x: [np.array([[1 + x[0], x[1]],
    ...                                                   [x[1], 1e20]])], ["a", "b"])
    >>> s.blocks[0].constant.tolist(), s.blocks[0].coefficients.toarray().round(4).tolist()
    ([[1.0, 0.0], [0.0, 1e+20]], [[1.0, 0.0], [0.0, 1.4142], [0.0, 0.0]])
    """
    m = len(variables)
    constants = [_symmetric(f) for f in evaluate(np.zeros(m))]
    base = [svec(f) for f in constants]
    largest = max((float(np.abs(f).max()) for f in constants if f.size), default=0.0)
    bits = min(PROBE_BITS + (math.frexp(largest)[1] if largest > 0 else 0), 1000)
    columns: list[list[np.ndarray]] = [[] for _ in constants]
    for i in range(m):
        for scale in range(bits, -1000, -64):  # a smaller t while an evaluation overflows
            t = math.ldexp(1.0, scale)
            probe = np.zeros(m)
            probe[i] = t
            with np.errstate(over="ignore", invalid="ignore"):
                values = [svec(_symmetric(f)) for f in evaluate(probe)]
            if all(np.all(np.isfinite(v)) for v in values):
                break
        for j, v in enumerate(values):
            columns[j].append((v - base[j]) / t)
    blocks = tuple(
        Block(
            name,
            constant,
            sp.csr_matrix(np.array(cols).T if cols else np.zeros((len(b), 0))),
            bool(s),
        )
        for name, s, constant, b, cols in zip(names, strict, constants, base, columns, strict=True)
    )
    return AffineSystem(tuple(variables), blocks)


def _symmetric(f: Any) -> np.ndarray:
    f = np.atleast_2d(np.asarray(f, dtype=float))
    return (f + f.T) / 2


def lmi_system(
    plant: forms.PlantData,
    form: str,
    beta: float,
    lam: float,
    gamma_value: float | None,
    nonlinear: bool,
    tau_free: bool,
    gain_bound: float | None = None,
) -> AffineSystem:
    """The observer problem as :func:`~bgc.synthesis.observer.design` poses it, without delta.

    The blocks come in the order of the constraints of the solve: ``P``, ``lmi`` (``-M``),
    then ``gamma`` (when free), ``eps`` (with disturbances), ``tau`` (structured form with the
    S-procedure multiplier) and, with a gain bound, ``P - I`` and ``gain``. ``M`` is built by
    :func:`bgc.synthesis.lmi.lmi` with the numpy backend: the matrix that was solved.

    Parameters
    ----------
    plant : PlantData
    form : str
    beta, lam : float
    gamma_value : float or None
        gamma when fixed (objective ``min-mu``); None makes it a variable.
    nonlinear, tau_free : bool
        As for :func:`bgc.synthesis.lmi.lmi`.
    gain_bound : float or None

    Returns
    -------
    AffineSystem
    """
    n, p, k = plant.n, plant.outputs, plant.disturbances
    layout: list[tuple[str, tuple[int, ...]]] = [("P", (n, n))]
    if gamma_value is None:
        layout.append(("gamma", ()))
    if k:
        layout.append(("eps", ()))
    if form in ("printed", "dilated"):
        layout += [("X", (n, n)), ("N", (n, p))]
    else:
        layout.append(("Y", (n, p)))
    if tau_free:
        layout.append(("tau", ()))
    names: list[str] = []
    for name, shape in layout:
        if name == "P":
            names += [f"P[{i},{j}]" for j in range(n) for i in range(j + 1)]
        elif shape:
            names += [f"{name}[{i},{j}]" for i in range(shape[0]) for j in range(shape[1])]
        else:
            names.append(name)
    cols, rows = np.tril_indices(n)

    def unpack(x: np.ndarray) -> dict[str, Any]:
        values: dict[str, Any] = {}
        at = 0
        for name, shape in layout:
            if name == "P":
                count = n * (n + 1) // 2
                P = np.zeros((n, n))
                P[rows, cols] = x[at : at + count]
                P[cols, rows] = x[at : at + count]
                values[name] = P
            else:
                count = math.prod(shape)
                # a 0-d array, not a float, so that lmi() treats gamma as a variable
                values[name] = x[at : at + count].reshape(shape)
            at += count
        return values

    block_names = ["P", "lmi"]
    strict = [True, True]
    if gamma_value is None:
        block_names.append("gamma")
        strict.append(False)
    if k:
        block_names.append("eps")
        strict.append(False)
    if tau_free:
        block_names.append("tau")
        strict.append(True)
    if gain_bound is not None:
        block_names += ["P - I", "gain"]
        strict += [False, False]

    def evaluate(x: np.ndarray) -> list[np.ndarray]:
        v = unpack(x)
        values = forms.Values(
            P=v["P"],
            gamma=gamma_value if gamma_value is not None else v["gamma"],
            eps=v.get("eps", 0.0),
            X=v.get("X"),
            N=v.get("N"),
            Y=v.get("Y"),
            tau=v.get("tau"),
        )
        matrix = forms.assemble(
            forms.lmi(form, plant, values, beta, lam, forms.numpy_mul, nonlinear, tau_free), "numpy"
        )
        out = [v["P"], -matrix]
        for name in ("gamma", "eps", "tau"):
            if name in block_names:
                out.append(np.reshape(v[name], (1, 1)))
        if gain_bound is not None:  # in balanced coordinates: P >= Tx^2, ||Ty^-1 Y' Tx^-1||
            Y = v["Y"]
            tx, ty, _ = plant.scales()
            out.append(v["P"] - np.diag(tx**2))
            out.append(
                np.block([[gain_bound * np.diag(tx**2), Y], [Y.T, gain_bound * np.diag(ty**2)]])
            )
        return out

    return affine_system(block_names, strict, evaluate, names)


def congruent(
    multipliers: Sequence[np.ndarray], transforms: Sequence[np.ndarray]
) -> tuple[np.ndarray, ...]:
    """Map a certificate of the system ``T_j^T F_j T_j`` to one of ``F_j``: ``T_j Z_j T_j^T``.

    >>> congruent([np.eye(1)], [np.array([[2.0]])])[0].tolist()
    [[4.0]]
    """
    return tuple(t @ z @ t.T for z, t in zip(multipliers, transforms, strict=True))


def verify(system: AffineSystem, multipliers: Sequence[np.ndarray], source: str) -> Certificate:
    """Check candidate multipliers ``Z_j`` as a certificate of infeasibility of ``system``.

    The candidate is projected onto the equalities (least squares); then, for each threshold
    of :data:`FACES`, its eigenvectors with eigenvalues above the threshold (relative to the
    largest) give factors ``V_j``, which Gauss-Newton steps move onto the equalities
    ``sum_j <V_j V_j^T, F_ji> = 0``. The first result that passes is returned, else the one
    of the largest radius. A certificate from an interior-point solver lies on a face of the
    semidefinite cone (some eigenvalues tend to 0); the solver's residual (about 1e-8) makes
    them slightly negative, and clipping them breaks the equalities by as much: the factored
    form keeps ``Z`` semidefinite while the equalities are restored to round-off.

    Parameters
    ----------
    system : AffineSystem
    multipliers : sequence of numpy.ndarray
        One square matrix per block, in the system's order (any scale; the sign is checked).
    source : str
        Where the candidate came from, for the record.

    Returns
    -------
    Certificate
        ``verified`` when the projected candidate proves the system infeasible (module
        docstring); the measures either way.
    """
    blocks = system.blocks
    sizes = [b.size for b in blocks]
    if len(multipliers) != len(blocks) or any(
        np.shape(z) != (s, s) for z, s in zip(multipliers, sizes, strict=True)
    ):
        return _rejected(source, "the candidate does not have the shape of the system")
    z = np.concatenate([svec(_symmetric(m)) for m in multipliers])
    if not np.all(np.isfinite(z)) or not np.any(z):
        return _rejected(source, "the candidate is zero or not finite")
    K = sp.vstack([b.coefficients for b in blocks], format="csc")
    norms = np.sqrt(np.asarray(K.multiply(K).sum(axis=0)).ravel())
    used = norms > 0
    normalised = (K[:, used] @ sp.diags(1 / norms[used])).tocsc()
    project = _projector(normalised, sizes)
    z = project(project(z / np.linalg.norm(z)))
    forced = _forced(K, sizes)
    matrices = [_annihilate(m, u, both=True) for m, u in zip(_split(z, sizes), forced, strict=True)]
    best: Certificate | None = None
    spectra = [np.linalg.eigvalsh(m) for m in matrices]
    top = max((float(w.max()) for w in spectra if w.size), default=0.0)
    tried: set[tuple[int, ...]] = set()
    for threshold in FACES:
        ranks = tuple(int(np.sum(w > threshold * top)) for w in spectra)
        if ranks in tried:  # the same face as a threshold already tried
            continue
        tried.add(ranks)
        factors, dropped = _face(matrices, threshold, normalised, sizes, forced)
        found = _measured(system, K, norms, factors, dropped, source)
        if found.verified:
            return found
        if best is None or not found.radius <= best.radius:
            best = found
    assert best is not None
    return best


#: Relative thresholds of the eigenvalues that span the face of a candidate (see
#: :func:`verify`); 0 keeps every positive eigenvalue.
FACES = (0.0, 1e-12, 1e-10, 1e-8, 1e-6)
#: :func:`verify` works with a block's coefficients as dense matrices when more than this
#: part of their entries are not zero (e.g. an eliminated LMI on ker Lambda).
DENSE_FILL = 0.1


def _split(z: np.ndarray, sizes: Sequence[int]) -> list[np.ndarray]:
    out, at = [], 0
    for n in sizes:
        count = n * (n + 1) // 2
        out.append(smat(z[at : at + count], n))
        at += count
    return out


def _face(
    matrices: Sequence[np.ndarray],
    threshold: float,
    K: sp.csc_matrix,
    sizes: Sequence[int],
    forced: Sequence[np.ndarray],
) -> tuple[list[np.ndarray], float]:
    """Factors ``V_j`` (``Z_j = V_j V_j^T``) that meet the equalities, near the candidate.

    The eigenvectors whose eigenvalues exceed ``threshold`` times the largest one, scaled by
    the square roots of the eigenvalues, start a Gauss-Newton iteration on
    ``sum_j <V_j V_j^T, F_ji> = 0`` (the rank of each block kept, so the result is
    semidefinite by construction). Returns the factors and the part of the candidate's trace
    left out by the threshold.
    """
    eigen = [np.linalg.eigh(m) for m in matrices]
    top = max((float(w.max()) for w, _ in eigen if w.size), default=0.0)
    if not top > 0:
        return [np.zeros((n, 0)) for n in sizes], math.inf
    factors, dropped, kept = [], 0.0, 0.0
    for w, q in eigen:
        keep = w > threshold * top
        factors.append(q[:, keep] * np.sqrt(w[keep]))
        dropped += float(np.abs(w[~keep]).sum())
        kept += float(w[keep].sum())
    factors = [_annihilate(v, u) for v, u in zip(factors, forced, strict=True)]
    return _gauss_newton(factors, K, sizes, forced), dropped / kept


def _gauss_newton(
    factors: list[np.ndarray],
    K: sp.csc_matrix,
    sizes: Sequence[int],
    forced: Sequence[np.ndarray],
    rounds: int = 40,
) -> list[np.ndarray]:
    """Minimum-norm Gauss-Newton steps on ``K^T svec(V V^T) = 0``, halved until the residual
    falls, while it falls by a tenth at least; the steps keep ``V_j`` orthogonal to the
    directions ``forced[j]`` (the Jacobian restricted to their complement, so that the step
    solves the linearised equalities there, :func:`_forced`). The Jacobian of a dense block
    is ``2 F_i V`` from its coefficient matrices (:func:`_block_parts`)."""
    parts = _block_parts(K, sizes)

    def residual(vs: list[np.ndarray]) -> float:
        return float(np.linalg.norm(K.T @ np.concatenate([svec(v @ v.T) for v in vs])))

    norm = residual(factors)
    for _ in range(rounds):
        z = np.concatenate([svec(v @ v.T) for v in factors])
        if norm <= 16 * UNIT_ROUNDOFF * float(np.linalg.norm(z)):
            break
        columns = []
        for (kind, part), v in zip(parts, factors, strict=True):
            if kind == "dense":  # d <F_i, V V^T> / dV = 2 F_i V
                columns.append(2 * (part.reshape(-1, v.shape[0]) @ v).reshape(len(part), v.size))
            else:
                columns.append((part @ _svec_derivative(v)).toarray())
        J = np.hstack(columns)
        at = 0
        for v, u in zip(factors, forced, strict=True):  # steps orthogonal to the forced
            if u.shape[1] and v.size:  # directions: J (I - U U^T) on V's rows
                piece = J[:, at : at + v.size].reshape(-1, *v.shape)
                piece -= np.einsum("msr,st,ut->mur", piece, u, u, optimize=True)
            at += v.size
        step = _least_norm(J, -(K.T @ z))
        for length in (1.0, 0.5, 0.25, 0.125):
            trial, at = [], 0
            for v, u in zip(factors, forced, strict=True):
                move = _annihilate(step[at : at + v.size].reshape(v.shape), u)
                trial.append(v + length * move)
                at += v.size
            trial_norm = residual(trial)
            if trial_norm < norm:
                break
        if not trial_norm < 0.9 * norm:
            if trial_norm < norm:
                factors, norm = trial, trial_norm
            break
        factors, norm = trial, trial_norm
    return factors


def _block_parts(K: sp.csc_matrix, sizes: Sequence[int]) -> list[tuple[str, Any]]:
    """Per block, its coefficients as ``("dense", (variables, size, size) matrices)`` when
    more than :data:`DENSE_FILL` of them is not zero, else ``("sparse", K_block^T)``."""
    return [
        ("dense", smat(block.toarray().T, n)) if dense else ("sparse", block.T.tocsr())
        for n, block, dense in _row_blocks(K, sizes)
    ]


def _row_blocks(K: sp.csc_matrix, sizes: Sequence[int]) -> Iterator[tuple[int, Any, bool]]:
    """Per block of order ``n``: ``n``, its rows of ``K`` and whether more than
    :data:`DENSE_FILL` of them is not zero."""
    at = 0
    rows = K.tocsr()
    for n in sizes:
        count = n * (n + 1) // 2
        block = rows[at : at + count]
        yield n, block, bool(block.nnz > DENSE_FILL * count * K.shape[1])
        at += count


def _least_norm(J: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The least-norm least-squares solution of ``J x = b`` by the normal equations ``J J^T``
    (rank-revealing eigendecomposition) with one step of refinement: four times faster than
    LAPACK's SVD solver at the Gauss-Newton steps' shapes (e.g. 821 x 14720), and accurate
    enough for a step that is checked by the residual it leaves."""
    gram = J @ J.T
    w, q = np.linalg.eigh(gram)
    keep = w > max(float(w.max(initial=0.0)), 0.0) * gram.shape[0] * np.finfo(float).eps
    q, w = q[:, keep], w[keep]

    def solve(rhs: np.ndarray) -> np.ndarray:
        return J.T @ (q @ ((q.T @ rhs) / w))

    x = solve(b)
    return x + solve(b - J @ x)


#: A coefficient's eigenvalue below this times its largest counts as zero (:func:`_forced`).
FORCED_RTOL = 1e-12


def _forced(K: sp.csc_matrix, sizes: Sequence[int]) -> list[np.ndarray]:
    """Per block, an orthonormal basis of the directions that every certificate annihilates.

    When a variable's coefficients ``F_ji`` are positive semidefinite in every block (or
    negative semidefinite in every block), its equality ``sum_j <Z_j, F_ji> = 0`` is a sum of
    terms of one sign, so every term vanishes: ``Z_j F_ji = 0``, the range of ``Z_j`` is
    orthogonal to that of ``F_ji`` (e.g. ``eps``: ``eps >= 0`` and ``-eps Td^2`` in the
    LMI's ``d`` block, so no certificate weighs the ``d`` rows). A factor ``V_j`` whose
    columns are orthogonal to that range to round-off ``u`` leaves the residual ``||F^(1/2)
    V||^2``, of order ``u^2``, where Gauss-Newton alone stalls near the boundary of the cone
    (the equality's derivative vanishes with ``V``'s part in that range). Only a choice of
    candidate: the check (:func:`_measured`) does not rely on it.
    """
    offsets = np.concatenate([[0], np.cumsum([s * (s + 1) // 2 for s in sizes])])
    owner = np.repeat(np.arange(len(sizes)), np.diff(offsets))
    diagonal = np.concatenate([np.equal(*np.tril_indices(s)) for s in sizes] or [np.zeros(0, bool)])
    ranges: list[list[np.ndarray]] = [[] for _ in sizes]
    for i in range(K.shape[1]):
        rows = K.indices[K.indptr[i] : K.indptr[i + 1]]
        values = K.data[K.indptr[i] : K.indptr[i + 1]]
        on = diagonal[rows] & (values != 0)
        signs = np.sign(values[on])
        if not on.any() or signs.min() != signs.max():
            continue  # a zero diagonal (with entries off it) or mixed signs: indefinite
        sign = float(signs[0])
        parts = []
        for j in np.unique(owner[rows]):
            mask = owner[rows] == j
            column = np.zeros(offsets[j + 1] - offsets[j])
            column[rows[mask] - offsets[j]] = sign * values[mask]
            w, q = np.linalg.eigh(smat(column, sizes[j]))
            top = float(np.abs(w).max())
            if not w.min() >= -FORCED_RTOL * top:
                break
            parts.append((j, q[:, w > FORCED_RTOL * top]))
        else:
            for j, q in parts:
                ranges[j].append(q)
    out = []
    for size, found in zip(sizes, ranges, strict=True):
        if not found:
            out.append(np.zeros((size, 0)))
            continue
        u, values, _ = np.linalg.svd(np.hstack(found), full_matrices=False)
        out.append(u[:, values > 1e-8 * values[0]])
    return out


def _annihilate(m: np.ndarray, u: np.ndarray, both: bool = False) -> np.ndarray:
    """``(I - U U^T) m`` (and ``(...) (I - U U^T)`` with ``both``)."""
    if not u.shape[1]:
        return m
    m = m - u @ (u.T @ m)
    return m - (m @ u) @ u.T if both else m


def _svec_derivative(V: np.ndarray) -> sp.csr_matrix:
    """The Jacobian of ``svec(V V^T)`` with respect to ``V`` (row-major ``vec``)."""
    n, r = V.shape
    cols, rows = np.tril_indices(n)
    count = len(rows)
    scale = np.where(rows == cols, 1.0, _SQRT2)
    k = np.arange(r)
    entry = np.repeat(np.arange(count), r)
    first = (rows[:, None] * r + k).ravel()
    second = (cols[:, None] * r + k).ravel()
    a = (scale[:, None] * V[cols]).ravel()  # d/dV[rows, k] of V[rows,k] V[cols,k]
    b = (scale[:, None] * V[rows]).ravel()
    return sp.csr_matrix(
        (np.concatenate([a, b]), (np.concatenate([entry, entry]), np.concatenate([first, second]))),
        shape=(count, n * r),
    )


def measure(
    system: AffineSystem,
    factors: Sequence[np.ndarray],
    source: str,
    dropped: float = 0.0,
) -> Certificate:
    """The measures of the multipliers ``Z_j = V_j V_j^T`` exactly, without projecting them.

    What :func:`verify` ends with, for factors found elsewhere: e.g. a certificate of the
    eliminated LMIs mapped to the full system (:mod:`bgc.synthesis.eliminated`). ``Z_j`` is
    positive semidefinite by construction, whatever the round-off in ``V_j``; the residuals
    and ``c`` are evaluated with their rigorous error bounds (module docstring, step 3).

    Parameters
    ----------
    system : AffineSystem
    factors : sequence of numpy.ndarray
        One ``V_j`` per block (``size_j`` rows, any number of columns).
    source : str
        Where the factors came from, for the record.
    dropped : float, optional
        The part of the candidate's trace left out of the factors, for the record.

    Returns
    -------
    Certificate

    Examples
    --------
    >>> system = AffineSystem(("x",), (
    ...     Block("x > 0", np.zeros((1, 1)), sp.csr_matrix([[1.0]]), True),
    ...     Block("-1 - x > 0", -np.ones((1, 1)), sp.csr_matrix([[-1.0]]), True)))
    >>> measure(system, [np.ones((1, 1)), np.ones((1, 1))], "by hand").verified
    True
    >>> measure(system, [np.ones((1, 1)), 0.9 * np.ones((1, 1))], "by hand").radius < 100
    True
    """
    blocks = system.blocks
    if len(factors) != len(blocks) or any(
        np.ndim(v) != 2 or np.shape(v)[0] != b.size for v, b in zip(factors, blocks, strict=True)
    ):
        return _rejected(source, "the factors do not have the shape of the system")
    factors = [np.asarray(v, dtype=float) for v in factors]
    if not all(np.all(np.isfinite(v)) for v in factors):
        return _rejected(source, "the factors are not finite")
    K = sp.vstack([b.coefficients for b in blocks], format="csc")
    norms = np.sqrt(np.asarray(K.multiply(K).sum(axis=0)).ravel())
    return _measured(system, K, norms, factors, dropped, source)


#: The extended precision of the residuals in :func:`_measured`: numpy's ``longdouble`` where
#: it is IEEE extended (64-bit significand, x86) or quadruple precision, else double.
EXTENDED: Any = np.longdouble if np.finfo(np.longdouble).nmant in (63, 112) else np.float64
#: Its unit round-off.
EXTENDED_ROUNDOFF = 2.0 ** -(np.finfo(EXTENDED).nmant + 1)


def _gamma(k: Any) -> np.ndarray:
    """Higham's ``gamma_k = k u / (1 - k u)`` in the extended precision."""
    ku = np.asarray(k, dtype=float) * EXTENDED_ROUNDOFF
    return ku / (1 - ku)


def _upper(x: Any) -> np.ndarray:
    """A double at least the extended value ``x`` (elementwise)."""
    d = np.asarray(x, dtype=float)
    return np.where(d < np.asarray(x), np.nextafter(d, np.inf), d)


def _measured(
    system: AffineSystem,
    K: sp.csc_matrix,
    norms: np.ndarray,
    factors: Sequence[np.ndarray],
    dropped: float,
    source: str,
) -> Certificate:
    """The measures of the exactly semidefinite ``Z_j = V_j V_j^T`` (module docstring).

    The sums are formed in :data:`EXTENDED` precision (unit round-off ``v``) from the doubles
    ``V_j`` and ``K`` (``u``), and each gets a rigorous bound of its error. With ``s =
    svec(V V^T)`` exactly, ``z`` and ``a`` the computed ``svec(V V^T)`` and ``svec(|V|
    |V|^T)`` (``|z - s| <= gamma_(r+3) a``, ``r`` the widest factor, ``gamma_k = k v / (1 -
    k v)``), and ``K_i`` the column ``svec(F_i)`` rounded to double (exact on the diagonal;
    off it ``fl(fl(sqrt 2) f)``, within ``2.01 u`` of ``sqrt(2) f``)::

        |<Z, F_i> - fl(K_i^T z)| <= gamma_(m_i) |K_i|^T |z| + gamma_(r+3) |K_i|^T a
                                    + 2.01 u |K_i|_off^T (|z| + a)
                                 <= 2 gamma_(m_i+r+4) w_i + 6 u w_off,i

    with ``m_i`` the nonzeros of the column, ``w = fl(|K|^T (|z| + a))`` and ``w_off`` its
    part over the off-diagonal entries (sums of nonnegative terms: the factors 2 and 6 cover
    their own round-off, which is at most ``gamma_(m_i+1)`` relative). The same for ``c``
    with the constants ``svec(F_j0)``; the sum with ``|fl(K_i^T z)|`` gets ``2 v`` of it."""
    blocks = system.blocks
    trace = sum(float(np.sum(v * v)) for v in factors)
    if not trace > 0:
        return _rejected(source, "the projected candidate has no positive semidefinite part")
    root2 = np.sqrt(EXTENDED(2))
    zs, absolute, off = [], [], []
    for v in factors:
        ve = v.astype(EXTENDED)
        zs.append(_svec_with(ve @ ve.T, root2))
        absolute.append(_svec_with(np.abs(ve) @ np.abs(ve).T, root2))
        off.append(np.not_equal(*np.tril_indices(v.shape[0])))
    z = np.concatenate(zs)
    spread = np.abs(z) + np.concatenate(absolute)
    spread_off = np.where(np.concatenate(off), spread, 0)
    f0 = np.concatenate([svec(b.constant) for b in blocks])
    width = max((v.shape[1] for v in factors), default=0)
    Ke = K.astype(EXTENDED)
    magnitude = abs(Ke).T
    nnz = np.diff(K.indptr)
    error = 2 * _gamma(nnz + width + 4) * (magnitude @ spread) + 6 * UNIT_ROUNDOFF * (
        magnitude @ spread_off
    )
    product = np.abs(Ke.T @ z)
    residual = _upper(product * (1 + 2 * EXTENDED_ROUNDOFF) + error)
    f0e = f0.astype(EXTENDED)
    error0 = 2 * _gamma(np.count_nonzero(f0) + width + 4) * (np.abs(f0e) @ spread) + (
        6 * UNIT_ROUNDOFF * (np.abs(f0e) @ spread_off)
    )
    value0 = f0e @ z
    c = float(_upper(value0 + abs(value0) * 2 * EXTENDED_ROUNDOFF + error0))
    used = norms > 0
    norm0 = float(np.linalg.norm(f0))
    value = c / trace
    margin = -value / norm0 if norm0 > 0 else (math.inf if value < 0 else -math.inf)
    rho = float(np.max(residual[used] / (norms[used] * trace))) if used.any() else 0.0
    radius = margin / rho if rho > 0 and margin > 0 else (math.inf if margin > 0 else 0.0)
    verified = bool(margin > 0 and radius >= RADIUS_MIN)
    if verified:
        detail = (
            f"a Farkas certificate ({source}) verified independently of the solver: "
            f"margin {margin:.3g}, residual {rho:.3g}, every solution would need terms "
            f"{radius:.3g} times the constant part"
        )
    elif not margin > 0:
        detail = (
            f"the candidate ({source}) is no certificate: sum_j <Z_j, F_j0> = "
            f"{value:.3g} tr Z is not negative"
        )
    else:
        detail = (
            f"the candidate ({source}) is too inexact: residual {rho:.3g} against "
            f"margin {margin:.3g} (radius {radius:.3g} < {RADIUS_MIN:g})"
        )
    scale = math.sqrt(trace)
    return Certificate(
        verified,
        source,
        value,
        float(margin),
        rho,
        float(radius),
        float(dropped),
        tuple((v @ v.T) / trace for v in factors),
        detail,
        tuple(v / scale for v in factors),
    )


def _svec_with(matrix: np.ndarray, root2: Any) -> np.ndarray:
    """:func:`svec` in the precision of ``matrix``, with its ``sqrt(2)``."""
    n = matrix.shape[-1]
    cols, rows = np.tril_indices(n)
    values = matrix[rows, cols]
    return np.where(rows == cols, values, values * root2)


def _rejected(source: str, why: str) -> Certificate:
    return Certificate(
        False,
        source,
        math.nan,
        math.nan,
        math.nan,
        0.0,
        math.nan,
        (),
        f"the candidate ({source}) is no certificate: {why}",
    )


def _projector(K: sp.csc_matrix, sizes: Sequence[int]) -> Callable[[np.ndarray], np.ndarray]:
    """The orthogonal projection onto ``{z : K^T z = 0}`` (least squares, rank-revealing).
    The Gram matrix is summed block by block, dense blocks by a dense product."""
    gram = np.zeros((K.shape[1], K.shape[1]))
    for _, block, dense in _row_blocks(K, sizes):
        if dense:
            values = block.toarray()
            gram += values.T @ values
        else:
            gram += (block.T @ block).toarray()
    if gram.size == 0:
        return lambda z: z
    w, q = np.linalg.eigh(gram)
    keep = w > max(float(w.max()), 0.0) * gram.shape[0] * np.finfo(float).eps
    q, w = q[:, keep], w[keep]

    def project(z: np.ndarray) -> np.ndarray:
        return z - K @ (q @ ((q.T @ (K.T @ z)) / w))

    return project


#: Clarabel settings of the auxiliary problem, tried in turn while Clarabel stops for
#: numerical trouble (its equilibration occasionally stalls on these problems, e.g.
#: ``InsufficientProgress`` after 4 iterations on a congruent printed form).
AUXILIARY_SETTINGS: tuple[dict[str, Any], ...] = (
    {},
    {"equilibrate_enable": False},
    {"static_regularization_constant": 1e-7},
)


def auxiliary(system: AffineSystem) -> tuple[np.ndarray, ...] | None:
    """Candidate multipliers from the alternative system, solved by Clarabel.

    ``minimise sum_j <Z_j, F_j0>`` over ``Z_j >= 0``, ``sum_j <Z_j, F_ji> = 0`` for all i,
    ``sum_j tr Z_j = 1``: the dual of maximising the common margin ``t`` of
    ``F_j(x) >= t I``. A negative optimum is a candidate certificate; whatever Clarabel
    returns is checked by :func:`verify`.

    Parameters
    ----------
    system : AffineSystem

    Returns
    -------
    tuple of numpy.ndarray or None
        One multiplier per block; None when Clarabel finds no point.
    """
    import clarabel

    blocks = system.blocks
    sizes = [b.size for b in blocks]
    K = sp.vstack([b.coefficients for b in blocks], format="csc")
    norms = np.sqrt(np.asarray(K.multiply(K).sum(axis=0)).ravel())
    used = norms > 0
    K = K[:, used] @ sp.diags(1 / norms[used])
    f0 = np.concatenate([svec(b.constant) for b in blocks])
    scale = float(np.linalg.norm(f0)) or 1.0
    trace = np.concatenate([svec(np.eye(s)) for s in sizes])
    total = len(f0)
    A = sp.vstack([K.T, sp.csr_matrix(trace), -sp.identity(total)], format="csc")
    b = np.concatenate([np.zeros(K.shape[1]), [1.0], np.zeros(total)])
    cones: list[Any] = [clarabel.ZeroConeT(K.shape[1] + 1)]
    cones += [
        clarabel.NonnegativeConeT(1) if s == 1 else clarabel.PSDTriangleConeT(s) for s in sizes
    ]
    for variant in AUXILIARY_SETTINGS:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_threads = 1  # the same digits every run
        for key, value in variant.items():
            setattr(settings, key, value)
        try:
            result = clarabel.DefaultSolver(
                sp.csc_matrix((total, total)), f0 / scale, A, b, cones, settings
            ).solve()
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException:  # a Rust panic surfaces as BaseException
            continue
        if str(result.status) in ("Solved", "AlmostSolved"):
            break
        if str(result.status) in ("PrimalInfeasible", "DualInfeasible"):
            return None  # a verdict, not numerical trouble: no multipliers
    else:
        return None
    x = np.asarray(result.x)
    out, at = [], 0
    for s in sizes:
        count = s * (s + 1) // 2
        out.append(smat(x[at : at + count], s))
        at += count
    return tuple(out)


def certify(
    system: AffineSystem,
    candidates: Sequence[tuple[str, Sequence[np.ndarray]]],
) -> Certificate:
    """The first candidate that :func:`verify` accepts, trying the auxiliary problem last.

    Parameters
    ----------
    system : AffineSystem
    candidates : sequence of (source, multipliers)
        E.g. the solver's duals, ``("solver duals", [Z_P, Z_lmi, ...])``.

    Returns
    -------
    Certificate
        The first verified one; else the rejected one of the largest radius, its ``detail``
        saying why each candidate was rejected.
    """
    tried: list[Certificate] = []
    for source, multipliers in candidates:
        tried.append(verify(system, multipliers, source))
        if tried[-1].verified:
            return tried[-1]
    found = auxiliary(system)
    if found is None:
        tried.append(_rejected("auxiliary problem", "Clarabel found no multipliers"))
    else:
        tried.append(verify(system, found, "auxiliary problem"))
        if tried[-1].verified:
            return tried[-1]
    best = max(tried, key=lambda c: c.radius)
    return replace(best, detail="; ".join(c.detail for c in tried))
