"""The eliminated observer LMIs solved by CVXOPT with a KKT solver that uses their structure.

Every eliminated LMI of :mod:`bgc.synthesis.eliminated` has the form
``F(P, s) = F0 + He(L^T P R) + sum_i s_i F_i`` (``He(M) = M + M^T``) with ``P`` symmetric
(n x n), ``L`` and ``R`` fixed n x m matrices (``L = S_e W``, ``R = R W`` on the basis ``W``)
and a few scalars ``s``; ``P >= delta I`` is the same with ``L = I``, ``R = -I/2``. CVXOPT's
cone solver (:func:`cvxopt.solvers.conelp`) spends its time in the KKT system of each
iteration, ``H dx = rhs`` with ``H = G^T W^-1 W^-T G`` for its Nesterov-Todd scaling ``W``
(on a semidefinite block ``W^-T X = r^-1 X r^-T``, ``rti = r^-T``). Its ``chol`` solver
forms ``H`` from the dense coefficient matrix: ``(sum m^2) N^2`` flops per iteration for
``N = n (n + 1) / 2`` entries of ``P`` (2.4e11 for the direct form at n = 80). The structure
gives ``H`` in ``O(n^4)``:

with ``Lt = L rti``, ``Rt = R rti`` the block's map is ``P -> He(Lt^T P Rt)`` and, for
symmetric ``P1``, ``P2``,

    <He(Lt^T P1 Rt), He(Lt^T P2 Rt)> = 2 tr(P1 A P2 A) + 2 tr(P1 B P2 C),

``A = Rt Lt^T``, ``B = Rt Rt^T``, ``C = Lt Lt^T``. The bilinear form ``tr(P1 X P2 Y)`` is
``vec(P1)^T kron(X, Y^T) vec'(P2)`` (rows ``b n + a`` for ``P1[a, b]``, columns ``c n + d``
for ``P2[c, d]``), so the ``P`` block of ``H`` is a sum of two Kronecker products per LMI,
``n^4`` entries, reduced to the entries ``P[i, j]``, ``i <= j``, by adding the rows and
columns of ``(i, j)`` and ``(j, i)`` (the ``n^2 x n^2`` sum formed whole up to
:data:`WHOLE_BYTES`, above that a few rows at a time; the reduced block on its lower
triangle only, which is all the Cholesky factorisation reads). The columns of the scalars
are formed as dense matrices ``rti^T F_i rti``. ``H`` is then factored by Cholesky
(``N^3 / 3`` flops).

The coefficient operator ``G`` is passed to CVXOPT either as a function (``O(n m^2)`` per
product, so the dense coefficient matrices are never formed) or, when they are small (at
most :data:`DENSE_OPERATOR_BYTES`), as the dense matrix itself: its products are then single
BLAS calls and the KKT solve is CVXOPT's own sequence on it (scale by ``W^-T``, ``G^T``, the
Cholesky solve, ``G``), faster than the function form's Python calls at that size. The
iterates are those of CVXOPT's own ``chol`` solver up to round-off (the same algorithm, the
same ``H``; near the optimum round-off parts them by an iteration or two), which the tests
check against it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

#: The relative diagonal shifts tried when the KKT matrix does not factor (see
#: :meth:`Structured._factor`).
SHIFTS = (1e-14, 1e-12, 1e-10)
#: CVXOPT's iterative refinement steps per KKT solve (its default for semidefinite cones
#: is 1). The structured matrix, a sum of Kronecker products rather than a Gram matrix, is
#: less accurate near the optimum: with one step the benchmark's direct plant at n = 20 lost
#: definiteness, with two the one at n = 80 stalled an iteration short of the tolerances.
REFINEMENT = 4
#: The refinement steps tried in turn when ``G`` is the dense matrix
#: (:data:`DENSE_OPERATOR_BYTES`), whose products and solve are CVXOPT's own: one step
#: (CVXOPT's default; each step costs two products with ``G`` and two scalings), then two
#: when one step raises or ends undecided. On 90 seeded plants (n = 8 to 24, six seeds,
#: three forms; ``benchmarks/kkt_refinement.py``, its record
#: ``kkt_refinement-population.json``) one step took CVXOPT's dense solver's statuses and
#: iteration counts on 85, two steps on 87; one step's failures showed early (undecided
#: after 20-40 KKT factorisations, a scratch count), so trying it first took less time over
#: the 90 than two steps alone (7.4 s against 8.3 s). Which plants fail with one step
#: changes with round-off (the direct plant of n = 10, seed 2024, lost definiteness near
#: the optimum in one record, not in another), so one step is never the only one: two
#: steps, and then the function form with :data:`REFINEMENT` steps, solve again.
REFINEMENT_DENSE: tuple[int, ...] = (1, 2)
#: With the dense ``G``, a solve whose KKT matrix needed a shift more than this many times
#: raises (and :func:`conelp` solves again with the next count of refinement steps, at last
#: with the function form): repeated shifts mean
#: the matrix has lost definiteness for good (the plant above, with one refinement step);
#: the converging plants needed at most one.
MAX_SHIFTED_DENSE = 3
#: The entries of P whose rows of the KKT matrix are formed at a time.
CHUNK = 64
#: The block of the entries of P is formed whole (one product, four gathers on its lower
#: triangle from the ``n^4`` entries) when ``n^4`` doubles take at most this many bytes
#: (n <= 53), else :data:`CHUNK` rows at a time.
WHOLE_BYTES = 64e6
#: ``G`` is passed to CVXOPT as the dense matrix when that takes at most this many bytes
#: (by scratch measurements on the benchmark plants: the direct form's solve at n = 20,
#: 4.4e6 bytes, took 0.107 s with it against 0.147 s as a function; at n = 30, 2.1e7 bytes,
#: and n = 40 the function was faster, its products being O(n m^2) against the matrix's
#: O(n^2 m^2)).
DENSE_OPERATOR_BYTES = 1e7


@dataclass(frozen=True)
class Block:
    """``F(P, s) = constant + He(left^T P right) + sum_i s_i coefficients[i]`` (m x m)."""

    left: np.ndarray
    right: np.ndarray
    constant: np.ndarray
    coefficients: tuple[np.ndarray, ...]

    @property
    def size(self) -> int:
        return self.constant.shape[0]


@dataclass(frozen=True)
class Operator:
    """The constraints ``G z + s = h`` of the eliminated problem, ``s`` in the cone.

    ``z = (svec P, scalars)``, ``svec P`` the entries ``P[i, j]``, ``i <= j``, in the order
    of ``numpy.triu_indices(n)``. The cone is ``bounds.shape[0]`` nonnegative entries
    (``-scalars[bounds[r]] >= -floors[r]``), then one semidefinite block per
    :class:`Block`: ``G z = (-s_b, vec(He(left^T P right) + sum s F_i))`` and
    ``h = (-floors, -constant - margin I)``.
    """

    n: int
    blocks: tuple[Block, ...]
    bounds: np.ndarray  # scalar index of each linear row
    floors: np.ndarray

    @property
    def scalars(self) -> int:
        return len(self.blocks[0].coefficients) if self.blocks else 0

    @property
    def entries(self) -> int:
        return self.n * (self.n + 1) // 2

    @property
    def variables(self) -> int:
        return self.entries + self.scalars

    def dims(self) -> dict[str, Any]:
        return {"l": int(self.bounds.size), "q": [], "s": [b.size for b in self.blocks]}


def memory_bytes(n: int, variables: int) -> float:
    """About the bytes one structured KKT factorisation holds: ``H`` and its factor, and the
    rows of :data:`CHUNK` entries."""
    return 8.0 * (2.0 * float(variables) ** 2 + 3.0 * CHUNK * float(n) ** 2)


def _svec_indices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    iu, ju = np.triu_indices(n)
    return iu, ju, np.where(iu == ju, 1.0, 2.0)  # tr(E_t S) = weight * S[i, j]


def from_lower(v: np.ndarray, m: int) -> np.ndarray:
    """The symmetric matrix of CVXOPT's ``'L'`` storage (column-major, lower triangle read)."""
    x = v.reshape(m, m, order="F")
    return np.where(_lower_mask(m), x, x.T)


@functools.lru_cache(maxsize=64)
def _lower_mask(m: int) -> np.ndarray:
    return np.tri(m, dtype=bool)


class _Layout:
    """Where each part of a cone vector lives."""

    def __init__(self, op: Operator):
        self.linear = int(op.bounds.size)
        self.offsets = []
        start = self.linear
        for block in op.blocks:
            self.offsets.append((start, start + block.size * block.size))
            start += block.size * block.size
        self.size = start


class Structured:
    """CVXOPT's ``G`` (as a function, or the dense matrix ``dense``) and the structured
    ``kktsolver`` of an :class:`Operator`."""

    def __init__(self, op: Operator, dense: Any = None):
        self.op = op
        self.layout = _Layout(op)
        self.iu, self.ju, self.weight = _svec_indices(op.n)
        n = op.n
        self.rows1 = self.iu * n + self.ju
        self.rows2 = self.ju * n + self.iu
        #: ``G`` as a CVXOPT matrix (:meth:`dense_operator`), or None: the function form
        self.dense = dense if dense is None or _is_cvxopt(dense) else _cvxopt_matrix(dense)
        self.factorisations = 0
        self.shifted = 0

    def dense_operator(self, into: Any = None) -> np.ndarray:
        """``G`` as a dense matrix (rows in the layout of :meth:`apply`), written into the
        CVXOPT matrix ``into`` (zero, of that shape) when given."""
        op, iu, ju = self.op, self.iu, self.ju
        # formed transposed (a row per variable), so that every write is contiguous; a
        # CVXOPT matrix is column-major, so its transpose is such an array
        out = np.zeros((op.variables, self.layout.size)) if into is None else np.asarray(into).T
        out[op.entries + op.bounds, np.arange(self.layout.linear)] = -1.0
        diagonal = iu == ju
        for block, (a, b) in zip(op.blocks, self.layout.offsets, strict=True):
            left, right, m = block.left, block.right, block.size
            # the entry (i, j): He(l_i^T r_j + l_j^T r_i) for the rows l_i, r_j of left and
            # right, the sum of four outer products, formed as one batched product of rank
            # 4 (entries x m x 4 times entries x 4 x m); i = j counted once
            li, lj, ri, rj = left[iu], left[ju], right[iu], right[ju]
            pair = out[: op.entries, a:b].reshape(op.entries, m, m)
            np.matmul(
                np.stack([li, lj, rj, ri], axis=2), np.stack([rj, ri, li, lj], axis=1), out=pair
            )
            pair[diagonal] /= 2
            for index, f in enumerate(block.coefficients):
                out[op.entries + index, a:b] = f.reshape(-1, order="F")
        return out.T

    # --- the operator ---------------------------------------------------------------------

    def smat(self, x: np.ndarray) -> np.ndarray:
        n = self.op.n
        P = np.zeros((n, n))
        P[self.iu, self.ju] = x[: self.op.entries]
        P[self.ju, self.iu] = x[: self.op.entries]
        return P

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``G x`` (full symmetric blocks)."""
        op, out = self.op, np.empty(self.layout.size)
        P, s = self.smat(x), x[op.entries :]
        out[: self.layout.linear] = -s[op.bounds]
        for block, (a, b) in zip(op.blocks, self.layout.offsets, strict=True):
            term = block.left.T @ P @ block.right
            value = term + term.T
            for si, f in zip(s, block.coefficients, strict=True):
                value += si * f
            out[a:b] = value.reshape(-1, order="F")
        return out

    def _adjoint_block(self, block: Block, Z: np.ndarray) -> np.ndarray:
        """``(tr(F_t Z))_t`` over the entries and the scalars of one block, Z symmetric."""
        q = block.right @ Z @ block.left.T
        svec = (q + q.T)[self.iu, self.ju] * self.weight
        scalars = np.array([float(np.vdot(f, Z)) for f in block.coefficients])
        return np.concatenate([svec, scalars])

    def adjoint(self, z: np.ndarray) -> np.ndarray:
        """``G^T z``, the semidefinite parts read from their lower triangles."""
        op = self.op
        out = np.zeros(op.variables)
        np.subtract.at(out, op.entries + op.bounds, z[: self.layout.linear])
        for block, (a, b) in zip(op.blocks, self.layout.offsets, strict=True):
            out += self._adjoint_block(block, from_lower(z[a:b], block.size))
        return out

    def G(self, x: Any, y: Any, trans: str = "N", alpha: float = 1.0, beta: float = 0.0) -> None:
        """CVXOPT's function form: ``y := alpha G x + beta y`` (``trans`` 'T': ``G^T``)."""
        u = np.array(x, dtype=float).ravel()
        value = self.apply(u) if trans == "N" else self.adjoint(u)
        result = alpha * value
        if beta:
            result += beta * np.array(y, dtype=float).ravel()
        _assign(y, result)

    # --- the KKT system -------------------------------------------------------------------

    def _entries_block(self, H: np.ndarray, pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Write into ``H`` the block of the entries of ``P``: ``2 sum_q tr(P1 X_q P2 Y_q)``
        for the pairs ``(X_q, Y_q^T)``, on the basis ``E_t`` of the entries ``t = (i, j)``;
        its lower triangle only (the Cholesky factorisation reads no more).

        The rows of ``kron(X, Y^T)`` for ``P1[j, i]`` and ``P1[i, j]`` are the rowwise
        Kronecker products of the rows ``X[i]``, ``Y^T[j]`` and ``X[j]``, ``Y^T[i]``; their sum
        is formed whole up to :data:`WHOLE_BYTES` (:func:`_whole_entries_block`), above that
        for :data:`CHUNK` entries at a time, and reduced to the columns ``(k, l)`` and
        ``(l, k)`` of the entries up to the chunk's last."""
        n, iu, ju = self.op.n, self.iu, self.ju
        entries = self.op.entries
        half = self.weight / 2  # 1/2 on the diagonal: E_ii has one entry, not two
        if 8.0 * n**4 <= WHOLE_BYTES:
            lower, factors, _ = _whole_indices(n)
            values = _whole_entries_block(n, pairs)
            values *= factors
            H[:entries, :entries][lower] = values  # row by row, as np.tril_indices
            return
        for start in range(0, entries, CHUNK):
            stop = min(start + CHUNK, entries)
            i, j = iu[start:stop], ju[start:stop]
            rows = np.zeros((stop - start, n, n))
            for x, yt in pairs:
                rows += x[i][:, :, None] * yt[j][:, None, :]
                rows += x[j][:, :, None] * yt[i][:, None, :]
            flat = rows.reshape(stop - start, n * n)
            block = flat[:, self.rows1[:stop]] + flat[:, self.rows2[:stop]]
            H[start:stop, :stop] = 2.0 * half[start:stop, None] * block * half[None, :stop]

    def _factor(self, H: np.ndarray) -> Any:
        """Cholesky of ``H``; when round-off has made it indefinite (near the optimum ``H``
        is ill-conditioned, and a sum of Kronecker products, unlike a Gram matrix, is not
        positive semidefinite by construction), of ``H + shift I`` with the least of
        :data:`SHIFTS` (times the mean diagonal) that factors. CVXOPT's iterative
        refinement (:data:`REFINEMENT` steps) corrects the solve for the shift."""
        self.factorisations += 1
        try:
            return scipy.linalg.cho_factor(H, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            pass
        mean = float(np.trace(H)) / H.shape[0]
        for shift in SHIFTS:
            try:
                factor = scipy.linalg.cho_factor(
                    H + shift * mean * np.eye(H.shape[0]), lower=True, check_finite=False
                )
            except np.linalg.LinAlgError:
                continue
            self.shifted += 1
            return factor
        raise ArithmeticError("the structured KKT matrix is not positive definite")

    def kktsolver(self, W: dict[str, Any]) -> Any:
        """Factor ``H = G^T W^-1 W^-T G`` and return CVXOPT's ``solve(x, y, z)``."""
        op = self.op
        entries, count = op.entries, op.variables
        di = np.array(W["di"], dtype=float).ravel()
        scaled: list[tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]] = []
        H = np.zeros((count, count))
        pairs: list[tuple[np.ndarray, np.ndarray]] = []
        for block, rti_c in zip(op.blocks, W["rti"], strict=True):
            rti = np.array(rti_c, dtype=float)
            lt, rt = block.left @ rti, block.right @ rti
            ft = [rti.T @ f @ rti for f in block.coefficients]
            scaled.append((rti, lt, rt, ft))
            a = rt @ lt.T
            pairs += [(a, a.T), (rt @ rt.T, lt @ lt.T)]
            for i, fi in enumerate(ft):
                q = rt @ fi @ lt.T
                column = (q + q.T)[self.iu, self.ju] * self.weight
                H[:entries, entries + i] += column
                for j, fj in enumerate(ft):
                    H[entries + i, entries + j] += float(np.vdot(fi, fj))
        self._entries_block(H, pairs)
        H[entries:, :entries] = H[:entries, entries:].T
        bounds = op.bounds
        np.add.at(H, (entries + bounds, entries + bounds), di**2)
        factor = self._factor(H)
        if self.dense is not None:
            if self.shifted > MAX_SHIFTED_DENSE:
                raise ArithmeticError(
                    f"the structured KKT matrix needed a shift {self.shifted} times"
                )
            return _dense_solve(self.dense, W, factor[0], op.dims())
        layout = self.layout

        def solve(x: Any, y: Any, z: Any) -> None:
            bx = np.array(x, dtype=float).ravel()
            bz = np.array(z, dtype=float).ravel()
            rhs = bx.copy()
            zl = di * bz[: layout.linear]  # W^-T bz on the linear rows
            np.subtract.at(rhs, entries + bounds, di * zl)
            ys = []
            for block, (rti, lt, rt, ft), (a, b) in zip(
                op.blocks, scaled, layout.offsets, strict=True
            ):
                Y = rti.T @ from_lower(bz[a:b], block.size) @ rti  # W^-T bz
                ys.append(Y)
                q = rt @ Y @ lt.T
                rhs[:entries] += (q + q.T)[self.iu, self.ju] * self.weight
                rhs[entries:] += [float(np.vdot(f, Y)) for f in ft]
            ux = scipy.linalg.cho_solve(factor, rhs, check_finite=False)
            out = np.empty(layout.size)
            P, s = self.smat(ux), ux[entries:]
            out[: layout.linear] = di * (-s[bounds]) - zl
            for (_, lt, rt, ft), Y, (a, b) in zip(scaled, ys, layout.offsets, strict=True):
                term = lt.T @ P @ rt
                value = term + term.T - Y
                for si, f in zip(s, ft, strict=True):
                    value += si * f
                out[a:b] = value.reshape(-1, order="F")
            _assign(x, ux)
            _assign(z, out)

        return solve


@functools.lru_cache(maxsize=8)
def _whole_indices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the lower triangle of the entries' block (the positions ``(t, u)``, ``u <= t``, row
    by row, as ``numpy.tril_indices``): its mask, the factor of each position (``2 w_t w_u``,
    ``w`` 1/2 for a diagonal entry of P, else 1: ``E_ii`` has one entry, not two), and the
    flat positions in ``M[a, c, b, d] = sum_q X_q[a, c] Y_q[b, d]`` of ``(i, k, j, h)``,
    ``(i, h, j, k)``, ``(j, k, i, h)`` and ``(j, h, i, k)`` for the entries ``t = (i, j)``,
    ``u = (k, h)`` (``i <= j``, ``k <= h``)."""
    iu, ju = np.triu_indices(n)
    entries = iu.size
    rows, columns = np.tril_indices(entries)
    i, j, k, h = iu[rows], ju[rows], iu[columns], ju[columns]

    def flat(a: np.ndarray, c: np.ndarray, b: np.ndarray, d: np.ndarray) -> np.ndarray:
        return ((a * n + c) * n + b) * n + d

    gathers = np.stack([flat(i, k, j, h), flat(i, h, j, k), flat(j, k, i, h), flat(j, h, i, k)])
    half = np.where(iu == ju, 0.5, 1.0)
    return np.tri(entries, dtype=bool), 2.0 * half[rows] * half[columns], gathers


def _whole_entries_block(n: int, pairs: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """``sum_q tr(E_t X_q E_u Y_q)`` over the entries ``t >= u`` of the lower triangle (each
    ``E`` with both of its off-diagonal ones, in the order of :func:`_whole_indices`), from
    the whole ``n^4`` array: the rows of ``t = (i, j)`` and the columns of ``u = (k, h)`` of
    :meth:`Structured._entries_block`, gathered in four takes."""
    x = np.stack([p[0] for p in pairs]).reshape(len(pairs), n * n)
    y = np.stack([p[1] for p in pairs]).reshape(len(pairs), n * n)
    whole = (x.T @ y).ravel()
    gathers = _whole_indices(n)[2]
    block = whole.take(gathers[0])
    for index in gathers[1:]:
        block += whole.take(index)
    return block


def _dense_solve(G: Any, W: dict[str, Any], lower: np.ndarray, dims: dict[str, Any]) -> Any:
    """CVXOPT's ``solve(x, y, z)`` of the KKT system with the dense ``G`` and the Cholesky
    factor ``lower`` of ``H``: ``ux = H^-1 (bx + G^T W^-1 W^-T bz)``, ``W uz = W^-T (G ux -
    bz)``, in CVXOPT's own operations (its ``kkt_chol`` sequence on the unscaled ``G``)."""
    import cvxopt
    from cvxopt import blas, lapack, misc

    factor = _cvxopt_matrix(lower)
    work = cvxopt.matrix(0.0, (G.size[0], 1))

    def solve(x: Any, y: Any, z: Any) -> None:
        misc.scale(z, W, trans="T", inverse="I")  # z := W^-T bz
        blas.copy(z, work)
        misc.scale(work, W, inverse="I")  # W^-1 W^-T bz
        misc.sgemv(G, work, x, dims, trans="T", beta=1.0)
        lapack.potrs(factor, x)
        misc.sgemv(G, x, work, dims)
        misc.scale(work, W, trans="T", inverse="I")  # W^-T G ux
        blas.axpy(z, work, alpha=-1.0)
        blas.copy(work, z)

    return solve


def _is_cvxopt(value: Any) -> bool:
    import cvxopt

    return isinstance(value, cvxopt.matrix)


def _cvxopt_matrix(values: np.ndarray) -> Any:
    import cvxopt

    return cvxopt.matrix(np.asfortranarray(values, dtype=float))


def _assign(target: Any, values: np.ndarray) -> None:
    """Write ``values`` into the CVXOPT column ``target`` in place."""
    import cvxopt

    target[:] = cvxopt.matrix(np.ascontiguousarray(values, dtype=float))


#: CVXOPT's statuses that decide a problem.
DECIDED = ("optimal", "primal infeasible", "dual infeasible")


def conelp(
    op: Operator, c: np.ndarray, h: np.ndarray, options: dict[str, Any]
) -> tuple[dict[str, Any], Structured, str | None]:
    """CVXOPT's ``conelp`` on ``op`` with the structured KKT solver; its result dictionary
    (``z`` unsplit), the :class:`Structured` it used, and what the runs before it gave when
    they did not decide (their statuses or errors, in words; None when the first decided).

    With ``G`` small enough for the dense matrix (:data:`DENSE_OPERATOR_BYTES`) that is tried
    first, with each count of :data:`REFINEMENT_DENSE` steps in turn; when every one raises
    or ends undecided, the function form with :data:`REFINEMENT` steps solves the problem
    again (on the benchmark's direct plant of n = 16, seed 7, CVXOPT's own dense solver and
    the dense ``G`` end undecided where the function form reaches the optimum:
    ``benchmarks/kkt_refinement.py``). Errors of the function form propagate."""
    failures = []
    rows = _Layout(op).size
    if 8.0 * rows * op.variables <= DENSE_OPERATOR_BYTES:
        import cvxopt

        dense = cvxopt.matrix(0.0, (rows, op.variables))
        Structured(op, dense).dense_operator(dense)  # in place: the matrix CVXOPT is given
        for steps in REFINEMENT_DENSE:
            structured = Structured(op, dense)
            try:
                result = _conelp(structured, c, h, steps, options)
            except (ValueError, ArithmeticError) as error:
                failures.append(f"{_steps(steps)}: {type(error).__name__}: {error}")
                continue
            if result["status"] in DECIDED:
                return result, structured, "; ".join(failures) or None
            failures.append(f"{_steps(steps)}: {result['status']}")
    structured = Structured(op)
    return (
        _conelp(structured, c, h, REFINEMENT, options),
        structured,
        "; ".join(failures) or None,
    )


def _steps(count: int) -> str:
    return f"{count} refinement step{'s' if count != 1 else ''}"


def _conelp(
    structured: Structured, c: np.ndarray, h: np.ndarray, refinement: int, options: dict[str, Any]
) -> dict[str, Any]:
    import cvxopt
    import cvxopt.solvers

    operator = structured.G if structured.dense is None else structured.dense
    return cvxopt.solvers.conelp(
        cvxopt.matrix(c),
        operator,
        cvxopt.matrix(h),
        structured.op.dims(),
        kktsolver=structured.kktsolver,
        options={"refinement": refinement, **options},
    )
