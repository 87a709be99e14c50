"""Solve time of the H-infinity observer LMI: picos + Clarabel (bgc) against picos + CVXOPT.

The LMI is the direct form of the observer synthesis: find ``P = P' > 0`` and ``Y``
(``n x 2``) minimising ``mu2`` subject to ::

    [[A'P + P A - C'Y' - Y C + I,  P D1     ],
     [D1' P,                       -mu2 I_3 ]]  <  0

(the gain is ``L = P^-1 Y``, and ``mu2`` bounds the squared gain from the disturbance
``D1 w`` to the estimation error). The strict inequalities are posed as ``P >= 0`` and
``<= 0``: the ``+ I`` term keeps the optimum away from the boundary.

The plant of order ``n`` is ``A``, ``C`` and ``D1`` of the seeded random plant of
``benchmarks/observer_plants.py`` (``A`` stable with spectral abscissa -1, 2 outputs, 3
disturbance columns).

For each ``n`` and backend the problem is built afresh ``--repeats`` times (the build time,
the same picos code for both, is reported apart) and ``problem.solve`` is timed through
:func:`bgc.synthesis.clarabel_picos.solve_safely`; the table gives the median wall time of
that call (picos' reformulation, the import into the backend and the search) and, in a
column of its own, the median search time the backend reports. ``ratio`` is CVXOPT's wall
time over Clarabel's. Each solution is checked with numpy: ``P > 0``, the LMI's largest eigenvalue
``<= 1e-6 (1 + mu2)``, ``A - L C`` stable, and the two backends' ``mu2`` equal to 1e-5
relative. One small warm-up solve per backend comes first, so that loading the libraries is
not charged to the first ``n``.

Run: ``.venv/bin/python benchmarks/lmi_solvers.py [--n 4 10 20 40] [--repeats 3]
[--seed 2024]``. Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import picos
from observer_plants import plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.synthesis.clarabel_picos import ClarabelSolver, solve_safely
from bgc.synthesis.lmi import PlantData

BACKENDS: dict[str, Any] = {"Clarabel": ClarabelSolver, "CVXOPT": "cvxopt"}
LMI_TOL = 1e-6
MU2_REL_TOL = 1e-5


@dataclass(frozen=True)
class Run:
    """Medians over the repeats of one backend at one ``n``, and the last solution's check."""

    wall: float
    search: float
    build: float
    mu2: float | None
    verified: bool
    status: str


def observer_lmi(plant: PlantData) -> tuple[picos.Problem, Any, Any, Any]:
    """Pose the direct H-infinity observer LMI for ``plant``.

    Parameters
    ----------
    plant : PlantData
        The matrices ``A``, ``C``, ``D1``.

    Returns
    -------
    tuple
        The picos problem and its variables ``P``, ``Y`` and ``mu2``.
    """
    n, p = plant.A.shape[0], plant.C.shape[0]
    w = plant.D1.shape[1]
    pv = picos.SymmetricVariable("P", n)
    y = picos.RealVariable("Y", (n, p))
    mu2 = picos.RealVariable("mu2")
    a, c, d1 = plant.A, plant.C, plant.D1
    corner = a.T * pv + pv * a - c.T * y.T - y * c + np.eye(n)
    lmi = picos.block([[corner, pv * d1], [d1.T * pv, -mu2 * np.eye(w)]])
    problem = picos.Problem()
    problem += pv >> 0
    problem += lmi << 0
    problem.minimize = mu2
    return problem, pv, y, mu2


def verify(plant: PlantData, p: np.ndarray, y: np.ndarray, mu2: float) -> bool:
    """Check a solution with numpy eigenvalues.

    Parameters
    ----------
    plant : PlantData
        The plant the LMI was posed for.
    p, y : numpy.ndarray
        The solution's ``P`` and ``Y``.
    mu2 : float
        The solution's ``mu2``.

    Returns
    -------
    bool
        Whether ``P > 0``, the LMI holds to ``LMI_TOL (1 + mu2)`` and ``A - P^-1 Y C`` is
        stable.
    """
    a, c, d1 = plant.A, plant.C, plant.D1
    n, w = a.shape[0], d1.shape[1]
    corner = a.T @ p + p @ a - c.T @ y.T - y @ c + np.eye(n)
    block = np.block([[corner, p @ d1], [d1.T @ p, -mu2 * np.eye(w)]])
    gain = np.linalg.solve(p, y)
    return bool(
        np.linalg.eigvalsh(p).min() > 0
        and np.linalg.eigvalsh((block + block.T) / 2).max() <= LMI_TOL * (1 + abs(mu2))
        and np.linalg.eigvals(a - gain @ c).real.max() < 0
    )


def measure(plant: PlantData, backend: Any, repeats: int) -> Run:
    """Build and solve the observer LMI ``repeats`` times with one backend.

    Parameters
    ----------
    plant : PlantData
        The plant.
    backend : str or type
        ``"cvxopt"`` or :class:`~bgc.synthesis.clarabel_picos.ClarabelSolver`.
    repeats : int
        Number of fresh builds and solves.

    Returns
    -------
    Run
        Median times, and the last solution's ``mu2``, check and picos status.
    """
    walls, searches, builds = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        problem, p, y, mu2 = observer_lmi(plant)
        builds.append(time.perf_counter() - start)
        outcome = solve_safely(problem, backend)
        walls.append(outcome.wall_time)
        searches.append(outcome.search_time or float("nan"))
    verified = outcome.optimal and verify(
        plant, np.array(p.value), np.array(y.value), float(mu2.value)
    )
    return Run(
        wall=statistics.median(walls),
        search=statistics.median(searches),
        build=statistics.median(builds),
        mu2=float(mu2.value) if outcome.optimal else None,
        verified=verified,
        status=outcome.problem_status if outcome.error is None else repr(outcome.error),
    )


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 if every solution was verified and the backends agree, else 1.
    """
    parser = plant_options(command_line("lmi_solvers", __doc__), [4, 10, 20, 40])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    stamp = machine_stamp("picos", "clarabel", "cvxopt", "scipy")
    for backend in BACKENDS.values():  # warm-up: library loading is not charged to any n
        measure(random_plant(3, args.seed), backend, 1)
    columns = [
        "n",
        "vars",
        "build s",
        "Clarabel s",
        "Clarabel search s",
        "CVXOPT s",
        "CVXOPT search s",
        "ratio",
        "mu2 Clarabel",
        "mu2 CVXOPT",
        "check",
    ]
    checks: list[bool] = []

    def row(n: int) -> list[Cell]:
        plant = random_plant(n, args.seed)
        runs = {name: measure(plant, backend, args.repeats) for name, backend in BACKENDS.items()}
        ours, ref = runs["Clarabel"], runs["CVXOPT"]
        agree = (
            ours.mu2 is not None
            and ref.mu2 is not None
            and abs(ours.mu2 - ref.mu2) <= MU2_REL_TOL * max(1.0, abs(ref.mu2))
        )
        checks.append(ours.verified and ref.verified and agree)
        return [
            n,
            n * (n + 1) // 2 + 2 * n + 1,
            round(ours.build, 3),
            round(ours.wall, 3),
            round(ours.search, 3),
            round(ref.wall, 3),
            round(ref.search, 3),
            round(ref.wall / ours.wall, 2),
            None if ours.mu2 is None else significant(ours.mu2, 7),
            None if ref.mu2 is None else significant(ref.mu2, 7),
            "ok" if checks[-1] else f"FAILED ({ours.status}, {ref.status})",
        ]

    save(args, argv, stamp, [table("solve", columns, map(row, args.n))])
    return 0 if all(checks) else 1


if __name__ == "__main__":
    sys.exit(main())
