"""The seeded random plants and the settings that the observer benchmarks share.

``observer_synthesis.py``, ``observer_least_norm.py``, ``farkas_certificate.py`` and
``lmi_solvers.py`` (which uses ``A``, ``C`` and ``D1`` only) all run on these plants.

Random plant of order ``n``, drawn from ``numpy.random.default_rng([seed, n])`` in this
order: ``M`` with i.i.d. ``N(0, 1/n)`` entries and ``A = M - (max Re eig(M) + 1) I`` (stable,
spectral abscissa -1); ``C`` (2 outputs) and ``D1`` (3 columns) with i.i.d. ``N(0, 1)``
entries; ``D2`` with i.i.d. ``N(0, 0.01^2)`` entries; one fault column ``Q1`` with ``N(0, 1)``
entries, ``Q2 = 0``; phi enters the last state and reads the first (``G = 0.1 e_n``,
``H = e_1^T``: Lipschitz bound 0.1 in x, 1 for psi). Settings: objective ``min-mu``,
``beta = 0.1``, ``lambda = 0.2``, the other defaults. The scripts take the orders and the base
seed from ``--n`` and ``--seed`` (:func:`plant_options`).
"""

from __future__ import annotations

import argparse

import numpy as np

from bgc.synthesis.lmi import PlantData

SEED = 2024
LIPSCHITZ = 0.1
BETA = 0.1
LAMBDA = 0.2


def random_plant(n: int, seed: int = SEED) -> PlantData:
    """The seeded random plant of order ``n`` described in the module docstring.

    Parameters
    ----------
    n : int
        State dimension.
    seed : int, optional
        Base seed; the generator is ``numpy.random.default_rng([seed, n])``.

    Returns
    -------
    PlantData
        The plant, with ``A`` stable (spectral abscissa -1).

    Examples
    --------
    >>> plant = random_plant(4)
    >>> plant.A.shape, plant.C.shape, plant.D1.shape
    ((4, 4), (2, 4), (4, 3))
    >>> bool(abs(np.linalg.eigvals(plant.A).real.max() + 1.0) < 1e-12)
    True
    """
    rng = np.random.default_rng([seed, n])
    m = rng.normal(scale=1.0 / np.sqrt(n), size=(n, n))
    a = m - (np.linalg.eigvals(m).real.max() + 1.0) * np.eye(n)
    c = rng.normal(size=(2, n))
    d1 = rng.normal(size=(n, 3))
    d2 = rng.normal(scale=0.01, size=(2, 3))
    q1 = rng.normal(size=(n, 1))
    g = np.zeros((n, 1))
    g[n - 1, 0] = LIPSCHITZ
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    return PlantData(
        A=a,
        C=c,
        D1=d1,
        D2=d2,
        Q1=q1,
        Q2=np.zeros((2, 1)),
        G=g,
        H=h,
        lipschitz=LIPSCHITZ,
        psi_lipschitz=1.0,
    )


def plant_options(parser: argparse.ArgumentParser, sizes: list[int]) -> argparse.ArgumentParser:
    """Add ``--n`` (orders of the plants, default ``sizes``) and ``--seed`` to ``parser``."""
    parser.add_argument("--n", type=int, nargs="+", default=sizes, help="plant orders")
    parser.add_argument("--seed", type=int, default=SEED, help="base seed of the plants")
    return parser
