"""Balance the observer plant before its LMI is solved: diagonal powers of two.

A plant written in SI units can have entries from 1e-14 to 1e13 (a hydraulic chamber's
compliance, the pressure it produces): an interior-point solver then loses the problem in
round-off, and a rank test without a scale calls a visible mode invisible. :func:`balance`
chooses diagonal scalings of the states, the outputs and the disturbances,

    x = Tx xs,   y = Ty ys,   d = Td ds,

from the plant's own magnitudes, and returns the plant in those coordinates together with
the scalings as *weights*, so that the LMI posed on the scaled plant is an exact congruence of
the LMI in the user's units (see :mod:`bgc.synthesis.lmi` for every block): gamma, mu and the
verdict are those of the user's problem, by construction, whatever the scalings are.

The scalings are powers of two, so every scaled entry is the user's entry with its exponent
shifted: no rounding (barring overflow past 1e308 or underflow below 1e-308), and the map
back ``L = Tx Ls Ty^-1`` is exact.

How the exponents are chosen
----------------------------
Write ``Tx = diag(2^a)``, ``Ty = diag(2^b)``, ``Td = diag(2^c)``. The scaled entries are

    As_ij = A_ij 2^(a_j - a_i),  Cs_kj = C_kj 2^(a_j - b_k),
    D1s_ij = D1_ij 2^(c_j - a_i),  D2s_kj = D2_kj 2^(c_j - b_k).

The exponents minimise, in least squares, ``sum (log2 |entry_s|)^2`` over the nonzero
off-diagonal entries of A (the diagonal does not change under a similarity) and every nonzero
entry of C, D1 and D2, plus a small pull (:data:`PULL`) of every exponent towards 0 (a state
that nothing couples keeps its unit). The solution has one free direction: adding one number
to every exponent changes no scaled entry; it multiplies the whole LMI by a power of four and
so moves its distance to the absolute margin delta. It is fixed by ``mean(b) = 0``: the
outputs are not rescaled on average, and the LMI's constant terms ``Cs^T Ty^2 Cs = Tx C^T C
Tx`` are then of the size of ``Cs^T Cs``. The exponents are rounded to integers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .lmi import PlantData

#: Weight of the pull of every exponent towards 0, against the weight 1 of every entry.
PULL = 1e-3
#: Weight of the gauge equation mean(b) = 0.
GAUGE = 10.0


@dataclass(frozen=True)
class Scaling:
    """Exponents of the diagonal scalings ``x = Tx xs``, ``y = Ty ys``, ``d = Td ds``.

    Examples
    --------
    >>> s = Scaling(states=(-20,), outputs=(0,), disturbances=())
    >>> float(s.tx[0]) == 2.0 ** -20
    True
    """

    states: tuple[int, ...]
    outputs: tuple[int, ...]
    disturbances: tuple[int, ...]

    @property
    def tx(self) -> np.ndarray:
        """The diagonal of Tx."""
        return np.ldexp(1.0, np.array(self.states, dtype=int))

    @property
    def ty(self) -> np.ndarray:
        """The diagonal of Ty."""
        return np.ldexp(1.0, np.array(self.outputs, dtype=int))

    @property
    def td(self) -> np.ndarray:
        """The diagonal of Td."""
        return np.ldexp(1.0, np.array(self.disturbances, dtype=int))

    @property
    def identity(self) -> bool:
        return not any((*self.states, *self.outputs, *self.disturbances))

    def gain_to_user(self, ls: np.ndarray) -> np.ndarray:
        """``L = Tx Ls Ty^-1``."""
        return (self.tx[:, None] * ls) / self.ty[None, :]

    def gain_to_balanced(self, gain: np.ndarray) -> np.ndarray:
        """``Ls = Tx^-1 L Ty``."""
        return (gain / self.tx[:, None]) * self.ty[None, :]

    def states_to_user(self, ms: np.ndarray) -> np.ndarray:
        """A matrix of a quadratic form in the state, ``P = Tx^-1 Ps Tx^-1`` (also X)."""
        return ms / self.tx[:, None] / self.tx[None, :]

    def state_output_to_user(self, ms: np.ndarray) -> np.ndarray:
        """``Y = Tx^-1 Ys Ty^-1`` (also N): from ``Ys = Tx Y Ty``."""
        return ms / self.tx[:, None] / self.ty[None, :]


def _exponents(plant: PlantData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n, p, k = plant.n, plant.outputs, plant.disturbances
    unknowns = n + p + k
    a, b, c = 0, n, n + p  # where each group of exponents starts
    rows: list[np.ndarray] = []
    rhs: list[float] = []

    def entries(matrix: np.ndarray, row0: int, col0: int, skip_diagonal: bool = False):
        for i, j in zip(*np.nonzero(matrix), strict=True):
            if skip_diagonal and i == j:
                continue
            value = abs(float(matrix[i, j]))
            if not np.isfinite(value):
                continue
            row = np.zeros(unknowns)
            row[row0 + i] -= 1.0  # the row's exponent divides
            row[col0 + j] += 1.0  # the column's exponent multiplies
            rows.append(row)
            rhs.append(-np.log2(value))

    entries(plant.A, a, a, skip_diagonal=True)
    entries(plant.C, b, a)
    entries(plant.D1, a, c)
    entries(plant.D2, b, c)
    for i in range(unknowns):
        row = np.zeros(unknowns)
        row[i] = PULL
        rows.append(row)
        rhs.append(0.0)
    if p:
        row = np.zeros(unknowns)
        row[b : b + p] = GAUGE / p
        rows.append(row)
        rhs.append(0.0)
    solution = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    exponents = np.rint(solution).astype(int)
    return exponents[:n], exponents[n : n + p], exponents[n + p :]


def balance(plant: PlantData) -> tuple[PlantData, Scaling]:
    """The plant in balanced coordinates, with its scalings as weights.

    Parameters
    ----------
    plant : PlantData
        The plant in the user's units (no weights).

    Returns
    -------
    (PlantData, Scaling)
        ``As = Tx^-1 A Tx``, ``Cs = Ty^-1 C Tx``, ``D1s = Tx^-1 D1 Td``, ``D2s = Ty^-1 D2 Td``,
        ``Q1s = Tx^-1 Q1``, ``Q2s = Ty^-1 Q2`` (faults are not scaled: they are not in the
        LMI), ``Gs = Tx^-1 G``, ``Hs = H Tx``; the Lipschitz bounds are unchanged (they hold
        in the user's 2-norm, which the weights carry).

    Examples
    --------
    A one-state RC circuit in SI units: charge in coulombs, pressure in volts.

    >>> plant = PlantData(A=np.array([[-1e3]]), C=np.array([[1e6]]), D1=np.zeros((1, 0)),
    ...                   D2=np.zeros((1, 0)), Q1=np.zeros((1, 0)), Q2=np.zeros((1, 0)),
    ...                   G=np.zeros((1, 0)), H=np.zeros((0, 1)), lipschitz=0.0,
    ...                   psi_lipschitz=0.0)
    >>> scaled, scaling = balance(plant)
    >>> scaling.states, scaling.outputs
    ((-20,), (0,))
    >>> float(scaled.C[0, 0])   # 1e6 * 2^-20
    0.95367431640625
    """
    a, b, c = _exponents(plant)
    scaling = Scaling(tuple(int(v) for v in a), tuple(int(v) for v in b), tuple(int(v) for v in c))
    tx, ty, td = scaling.tx, scaling.ty, scaling.td
    scaled = replace(
        plant,
        A=plant.A / tx[:, None] * tx[None, :],
        C=plant.C / ty[:, None] * tx[None, :],
        D1=plant.D1 / tx[:, None] * td[None, :],
        D2=plant.D2 / ty[:, None] * td[None, :],
        Q1=plant.Q1 / tx[:, None],
        Q2=plant.Q2 / ty[:, None],
        G=plant.G / tx[:, None],
        H=plant.H * tx[None, :],
        state_scale=tx,
        output_scale=ty,
        disturbance_scale=td,
    )
    return scaled, scaling
