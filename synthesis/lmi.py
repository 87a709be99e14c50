"""The observer LMIs, written once and assembled for picos or for numpy.

Each form is a function of the plant data and the decision values that returns a
:class:`BlockMatrix`: named block rows with their sizes and the upper-triangle blocks. The same
function builds the constraint from picos variables and, for the check of the result, the
numeric matrix from the solver's values (:func:`assemble`), so the matrix that is checked is
the matrix that was solved, term by term.

Notation (paper section 3.2 and ERRATA 13-15): the plant is ``x' = A x + B u + phi + D1 d +
Q1 f``, ``y = C x + D2 d + Q2 f``; ``n`` states, ``p`` outputs, ``k`` disturbances. Block rows
are ``e`` (the error, n), ``g`` (Schur factor of gamma^2 I, n; left out when gamma is a fixed
number, which then enters ``e`` as gamma^2 I), ``p`` (Schur factor of P P,
n), ``x`` (the slack of the projection lemma, n), ``w`` (psi's increment, structured form),
``h`` (Schur factor of gamma^2 H^T H) and ``d`` (the disturbance, k). Blocks of size 0 are
dropped.

Balanced coordinates (:mod:`bgc.synthesis.scaling`)
---------------------------------------------------
The LMIs are posed on a plant in balanced coordinates ``x = Tx xs``, ``y = Ty ys``, ``d = Td
ds`` (positive diagonal, powers of two): ``As = Tx^-1 A Tx``, ``Cs = Ty^-1 C Tx``, ``D1s =
Tx^-1 D1 Td``, ``D2s = Ty^-1 D2 Td``, ``Gs = Tx^-1 G``, ``Hs = H Tx``. The matrix posed there
is ``T^T M T`` for the user's matrix ``M`` and a block-diagonal ``T``, so it is negative
definite exactly when ``M`` is (Sylvester's law of inertia), with the same gamma, eps and tau.
The decision variables map as ``Ps = Tx P Tx``, ``Xs = Tx X Tx``, ``Ns = Tx N Ty``, ``Ys = Tx Y
Ty`` and the gain as ``Ls = Tx^-1 L Ty``: then ``Ys = Ps Ls`` and ``Ns = Xs^T Ls`` as in the
user's units. Block by block, with ``T`` = ``Tx`` on the rows ``e`` and ``x``, ``Td`` on ``d``
and the identity on ``g``, ``p``, ``w``, ``h``:

- every term that is linear in a decision variable keeps its form: ``Tx (A^T P) Tx = As^T
  Ps``, ``Tx (Y C) Tx = Ys Cs``, ``Tx (C^T N^T) Tx = Cs^T Ns^T``, ``Tx (P D1) Td = Ps D1s``,
  ``Tx (Y D2) Td = Ys D2s``, ``Tx (X^T D1 - N D2) Td = Xs^T D1s - Ns D2s``, ``Tx P G = Ps
  Gs``, ``-lambda (X + X^T) -> -lambda (Xs + Xs^T)``, ``P + lambda A_cl^T X - X^T -> Ps +
  lambda As_cl^T Xs - Xs^T``, ``2 beta P -> 2 beta Ps``;
- the constants carry the user's norms as weights: ``C^T C -> Cs^T Ty^2 Cs``, ``C^T D2 ->
  Cs^T Ty^2 D2s``, ``D2^T D2 - eps I -> D2s^T Ty^2 D2s - eps Td^2`` (the d-block's ``mu^2 I``
  becomes ``mu^2 Td^2``);
- the Lipschitz bound holds in the user's 2-norm, ``|phi(x) - phi(x_hat)| <= gamma |x -
  x_hat|``, so Lemma 2's ``gamma^2 I + P P`` becomes ``gamma^2 Tx^2 + Ps Tx^-2 Ps``: the
  block ``e, g`` is ``gamma Tx`` (``g, g`` stays ``-I``), a fixed gamma adds ``gamma^2 Tx^2``
  to ``e, e``, and the block ``e, p`` is ``Ps Tx^-1`` (``p, p`` stays ``-I``);
- structured: ``|psi(Hx) - psi(H x_hat)| <= gamma |H e| = gamma |Hs es|``, so ``e, h`` is
  ``gamma Hs^T`` and ``tau gamma^2 H^T H -> tau gamma^2 Hs^T Hs``; ``w`` is not rescaled
  (``w, w`` is ``-I`` or ``-tau I``).

The identity scalings (``PlantData`` without scales) give the user's LMI itself.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from bgc.synthesis.vocabulary import FORMS


@dataclass(frozen=True)
class PlantData:
    """The numeric plant of the observer design.

    ``G`` (n x r) and ``H`` (s x n) describe ``phi = G psi(H x, u)``; ``lipschitz`` bounds
    phi in x (2-norm) and ``psi_lipschitz`` bounds psi in ``H x``.
    """

    A: np.ndarray
    C: np.ndarray
    D1: np.ndarray
    D2: np.ndarray
    Q1: np.ndarray
    Q2: np.ndarray
    G: np.ndarray
    H: np.ndarray
    lipschitz: float
    psi_lipschitz: float
    #: The diagonals of ``Tx``, ``Ty``, ``Td`` when the plant is in balanced coordinates
    #: (:func:`bgc.synthesis.scaling.balance`); None: the user's units (identity).
    state_scale: np.ndarray | None = None
    output_scale: np.ndarray | None = None
    disturbance_scale: np.ndarray | None = None

    def scales(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The diagonals of ``Tx, Ty, Td`` (ones in the user's units)."""

        def ones(v: np.ndarray | None, size: int) -> np.ndarray:
            return np.ones(size) if v is None else np.asarray(v, dtype=float)

        return (
            ones(self.state_scale, self.n),
            ones(self.output_scale, self.outputs),
            ones(self.disturbance_scale, self.disturbances),
        )

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def outputs(self) -> int:
        return self.C.shape[0]

    @property
    def disturbances(self) -> int:
        return self.D1.shape[1]


@dataclass(frozen=True)
class BlockMatrix:
    """A symmetric block matrix: row names and sizes, and its upper-triangle blocks."""

    rows: tuple[tuple[str, int], ...]
    blocks: Mapping[tuple[str, str], Any]


#: Matrix product for each backend: picos uses ``*`` (its ``@`` is the Kronecker product).
Mul = Callable[[Any, Any], Any]


def picos_mul(a: Any, b: Any) -> Any:
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a @ b
    return a * b


def numpy_mul(a: Any, b: Any) -> Any:
    return a @ b


def _block_matrix(rows: list[tuple[str, int]], blocks: dict[tuple[str, str], Any]) -> BlockMatrix:
    kept = tuple((name, size) for name, size in rows if size > 0)
    names = {name for name, _ in kept}
    return BlockMatrix(kept, {k: v for k, v in blocks.items() if k[0] in names and k[1] in names})


def assemble(matrix: BlockMatrix, backend: str) -> Any:
    """The full symmetric matrix, as a picos expression or a numpy array.

    Parameters
    ----------
    matrix : BlockMatrix
    backend : {"picos", "numpy"}
    """
    sizes = dict(matrix.rows)
    names = [name for name, _ in matrix.rows]
    rows = []
    for i, a in enumerate(names):
        row = []
        for j, b in enumerate(names):
            if (a, b) in matrix.blocks and i <= j:
                row.append(matrix.blocks[a, b])
            elif (b, a) in matrix.blocks and j < i:
                row.append(matrix.blocks[b, a].T)
            else:
                row.append(np.zeros((sizes[a], sizes[b])))
        rows.append(row)
    if backend == "numpy":
        full = np.block([[np.asarray(block, dtype=float) for block in row] for row in rows])
        return (full + full.T) / 2
    import picos

    return picos.block(rows)


@dataclass(frozen=True)
class Values:
    """Decision values of one form (picos variables or numbers); unused ones are None."""

    P: Any
    gamma: Any
    eps: Any
    X: Any = None
    N: Any = None
    Y: Any = None
    tau: Any = None


def block_rows(
    form: str, plant: PlantData, fixed_gamma: bool, nonlinear: bool = True, tau_free: bool = False
) -> list[tuple[str, int]]:
    """The block rows of :func:`lmi`'s matrix and their sizes, in order (same arguments;
    ``fixed_gamma`` when gamma is a number). Blocks of size 0 are later dropped."""
    n, k = plant.n, plant.disturbances
    if form == "structured":
        rows = [("e", n), ("w", plant.G.shape[1] if nonlinear else 0)]
        if not tau_free:
            rows.append(("h", plant.H.shape[0] if nonlinear else 0))
        return [*rows, ("d", k)]
    if form not in FORMS:
        raise ValueError(f"unknown form {form!r}")
    rows = [
        ("e", n),
        ("g", n if nonlinear and not fixed_gamma else 0),
        ("p", n if nonlinear else 0),
    ]
    if form in ("printed", "dilated"):
        rows.append(("x", n))
    return [*rows, ("d", k)]


def lmi_rows(
    form: str, plant: PlantData, fixed_gamma: bool, nonlinear: bool = True, tau_free: bool = False
) -> int:
    """The number of rows of :func:`lmi`'s matrix, without building it."""
    return sum(size for _, size in block_rows(form, plant, fixed_gamma, nonlinear, tau_free))


def lmi(
    form: str,
    plant: PlantData,
    v: Values,
    beta: float,
    lam: float,
    mul: Mul,
    nonlinear: bool = True,
    tau_free: bool = False,
) -> BlockMatrix:
    """The LMI of a form, which must be negative definite.

    Parameters
    ----------
    form : str
        One of :data:`FORMS`.
    plant : PlantData
    v : Values
        ``P, gamma, eps`` and ``X, N`` (printed, dilated), ``Y`` (direct, structured),
        ``tau`` (structured with the S-procedure multiplier).
    beta, lam : float
        Decay rate and the projection-lemma scalar lambda.
    mul : callable
        :func:`picos_mul` or :func:`numpy_mul`.
    nonlinear : bool
        False drops the Schur blocks that bound phi (a plant with phi = 0 and gamma fixed at 0).
    tau_free : bool
        Structured form: use ``tau`` as an S-procedure multiplier with gamma fixed (else tau = 1
        and gamma^2 H^T H enters through a Schur block, linear in gamma).

    Returns
    -------
    BlockMatrix
    """
    A, C, D1, D2 = plant.A, plant.C, plant.D1, plant.D2
    n, k = plant.n, plant.disturbances
    tx, ty, td = plant.scales()
    wy = np.diag(ty * ty)  # Ty^T Ty: the user's output norm
    ctc = C.T @ wy @ C  # C^T C in the user's units, Cs^T Ty^T Ty Cs here
    ctd = C.T @ wy @ D2
    P, gamma, eps = v.P, v.gamma, v.eps
    blocks: dict[tuple[str, str], Any] = {}
    fixed = isinstance(gamma, int | float)  # gamma^2 I is then a constant
    rows = block_rows(form, plant, fixed, nonlinear, tau_free)
    if form in ("printed", "dilated"):
        X, N = v.X, v.N
        ax = mul(A.T, X) - mul(C.T, N.T)  # A_cl^T X
        corner = ctc + 2 * beta * P
        cross = P + lam * ax
        if form == "dilated":  # ERRATA 14: V = [I, lambda I, 0]
            corner = corner + ax + ax.T
            cross = cross - X.T
        if k:  # the disturbance blocks (a plant without disturbances has no d rows)
            xd = mul(X.T, D1) - mul(N, D2)  # X^T D_cl
            blocks["x", "d"] = lam * xd
            blocks["e", "d"] = ctd + xd if form == "dilated" else ctd
        blocks["e", "e"] = corner
        blocks["e", "x"] = cross
        blocks["x", "x"] = -lam * (X + X.T)
    else:  # direct, structured (block_rows refused any other form)
        Y = v.Y
        corner = mul(A.T, P) + mul(P, A) - mul(C.T, Y.T) - mul(Y, C) + 2 * beta * P + ctc
        if k:
            blocks["e", "d"] = mul(P, D1) - mul(Y, D2) + ctd
        if form == "structured" and nonlinear:
            G, H = plant.G, plant.H
            blocks["e", "w"] = mul(P, G)
            if tau_free:
                blocks["w", "w"] = -v.tau * np.eye(G.shape[1])
                corner = corner + (v.tau * float(gamma) ** 2) * (H.T @ H)
            else:
                blocks["w", "w"] = -np.eye(G.shape[1])
                blocks["e", "h"] = gamma * H.T
                blocks["h", "h"] = -np.eye(H.shape[0])
        blocks["e", "e"] = corner
    if form != "structured" and nonlinear:
        if fixed:  # gamma^2 I in the user's units: gamma^2 Tx^T Tx
            blocks["e", "e"] = blocks["e", "e"] + float(gamma) ** 2 * np.diag(tx * tx)
        else:
            blocks["e", "g"] = gamma * np.diag(tx)
            blocks["g", "g"] = -np.eye(n)
        # P P in the user's units: Ps Tx^-1 Tx^-1 Ps, as the Schur factor [Ps Tx^-1; -I]
        blocks["e", "p"] = mul(P, np.diag(1 / tx))
        blocks["p", "p"] = -np.eye(n)
    if k:
        blocks["d", "d"] = D2.T @ wy @ D2 - eps * np.diag(td * td)
    return _block_matrix(rows, blocks)
