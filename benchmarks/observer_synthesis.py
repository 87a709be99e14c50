"""Observer synthesis time: the gain eliminated (CVXOPT, dense) against the full LMI in picos.

Each run is the whole :func:`bgc.synthesis.observer.design` (pose, solve, recover the gain,
every independent check; one BLAS thread, as ``design`` always runs) on a seeded random plant,
by three routes in one process: bgc's default (the projection lemma's eliminated LMI solved by
CVXOPT directly, :mod:`bgc.synthesis.eliminated`), and the full LMI posed in picos and solved
by CVXOPT or by bgc's Clarabel interface (``eliminated.ENABLED = False``). The table gives the
median wall time of each, the status, ``mu`` and ``||L||_2``, and the ratios of the full
routes' times to the eliminated one's.

The plants and settings are those of ``benchmarks/observer_plants.py`` (seeded random plants
with a stable ``A``, two outputs, three disturbances, one fault and a Lipschitz nonlinearity;
``min-mu``, ``beta = 0.1``, ``lambda = 0.2``).

The full routes run only up to ``--full-max-n`` (default 40).

Run: ``.venv/bin/python benchmarks/observer_synthesis.py [--n 4 10 20 40]
[--forms dilated direct structured] [--repeats 1] [--seed 2024] [--full-max-n 40]
[--clarabel KEY=JSON ...]`` (``--clarabel`` changes bgc's Clarabel
settings for the run, e.g.
``iterative_refinement_enable=false``, ``direct_solve_method='"qdldl"'``).
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np
from observer_plants import BETA, LAMBDA, plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.synthesis import eliminated, observer
from bgc.synthesis.lmi import PlantData
from bgc.synthesis.observer import Design, Settings, design


def timed(
    plant: PlantData, settings: Settings, repeats: int, full: bool = False
) -> tuple[float, Design]:
    """Median seconds of ``repeats`` designs (``full``: the full LMI), and the last design."""
    totals = []
    eliminated.ENABLED = not full
    try:
        for _ in range(repeats):
            start = time.perf_counter()
            found = design(plant, settings)
            totals.append(time.perf_counter() - start)
    finally:
        eliminated.ENABLED = True
    return statistics.median(totals), found


def _mu(found: Design) -> float | None:
    return significant(found.mu, 6) if found.mu is not None else None


def _norm(found: Design) -> float | None:
    return significant(float(np.linalg.norm(found.L, 2))) if found.L is not None else None


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0 if the routes agree on the verdict and on mu."""
    parser = plant_options(command_line("observer_synthesis", __doc__), [4, 10, 20, 40])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--full-max-n", type=int, default=40, help="largest n of the full routes")
    parser.add_argument(
        "--clarabel",
        nargs="*",
        default=[],
        metavar="KEY=JSON",
        help="extra Clarabel settings for the full problem, e.g. "
        "iterative_refinement_enable=false max_threads=2",
    )
    args = parser.parse_args(argv)
    for item in args.clarabel:
        key, _, value = item.partition("=")
        observer.CLARABEL_SETTINGS[key] = json.loads(value)
    stamp = machine_stamp("picos", "clarabel", "cvxopt")
    for solver in ("clarabel", "cvxopt"):  # warm-up: imports, first solves
        for full in (False, True):
            timed(random_plant(3, args.seed), Settings(beta=BETA, solver=solver), 1, full)
    columns = [
        "form",
        "n",
        "eliminated s",
        "status",
        "mu",
        "‖L‖",
        "picos + CVXOPT s (full)",
        "status",
        "mu",
        "‖L‖",
        "ratio",
        "picos + Clarabel s (full)",
        "ratio",
        "route",
    ]
    checks: list[bool] = []

    def row(form: str, n: int) -> list[Cell]:
        plant = random_plant(n, args.seed)
        settings = Settings(form=form, beta=BETA, lam=LAMBDA)
        ours_total, ours = timed(plant, settings, args.repeats)
        cells: list[Cell] = [form, n, round(ours_total, 3), ours.status, _mu(ours), _norm(ours)]
        route = str(ours.solver.get("route", "-"))
        if n > args.full_max_n:
            return [*cells, "skipped", None, None, None, None, "skipped", None, route]
        cvxopt = Settings(form=form, beta=BETA, lam=LAMBDA, solver="cvxopt")
        ref_total, ref = timed(plant, cvxopt, args.repeats, full=True)
        cl_total, cl = timed(plant, settings, args.repeats, full=True)
        checks.append(ref.status == ours.status == cl.status)
        if ref.mu is not None and ours.mu is not None:
            checks.append(abs(ours.mu**2 - ref.mu**2) <= 1e-5 * max(1.0, ref.mu**2))
        return [
            *cells,
            round(ref_total, 3),
            ref.status,
            _mu(ref),
            _norm(ref),
            round(ref_total / ours_total, 1),
            round(cl_total, 3),
            round(cl_total / ours_total, 1),
            route,
        ]

    rows = (row(form, n) for form in args.forms for n in args.n)
    save(args, argv, stamp, [table("routes", columns, rows)])
    return 0 if all(checks) else 1


if __name__ == "__main__":
    sys.exit(main())
