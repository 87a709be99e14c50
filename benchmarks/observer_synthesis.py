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

The full routes run only up to ``--cvxopt-max-n`` and ``--clarabel-max-n`` (default 40).

Run: ``.venv/bin/python benchmarks/observer_synthesis.py [--n 4 10 20 40]
[--forms dilated direct structured] [--repeats 1] [--seed 2024] [--cvxopt-max-n 40]
[--clarabel-max-n 40] [--clarabel KEY=JSON ...]`` (``--clarabel`` changes bgc's Clarabel
settings for the run, e.g.
``iterative_refinement_enable=false``, ``direct_solve_method='"qdldl"'``).
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
from observer_plants import BETA, LAMBDA, random_plant
from record import (
    Cell,
    add_json_option,
    machine_stamp,
    print_head,
    print_row,
    significant,
    write_record,
)

from bgc.synthesis.lmi import PlantData
from bgc.synthesis.observer import Design, Settings, design


def timed(plant: PlantData, settings: Settings, repeats: int) -> tuple[float, float, Design]:
    """Median total and solve seconds of ``repeats`` designs, and the last design."""
    totals, solves = [], []
    found = None
    for _ in range(repeats):
        start = time.perf_counter()
        found = design(plant, settings)
        totals.append(time.perf_counter() - start)
        solves.append(found.solve_seconds)
    assert found is not None
    return statistics.median(totals), statistics.median(solves), found


def _full(plant: PlantData, settings: Settings, repeats: int):
    from bgc.synthesis import eliminated

    eliminated.ENABLED = False
    try:
        return timed(plant, settings, repeats)
    finally:
        eliminated.ENABLED = True


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0 if the routes agree on the verdict and on mu."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[4, 10, 20, 40])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--cvxopt-max-n", type=int, default=40)
    parser.add_argument("--clarabel-max-n", type=int, default=40)
    parser.add_argument(
        "--clarabel",
        nargs="*",
        default=[],
        metavar="KEY=JSON",
        help="extra Clarabel settings for the full problem, e.g. "
        "iterative_refinement_enable=false max_threads=2",
    )
    add_json_option(parser, "observer_synthesis")
    args = parser.parse_args(argv)
    from bgc.synthesis import observer

    for item in args.clarabel:
        key, _, value = item.partition("=")
        observer.CLARABEL_SETTINGS[key] = json.loads(value)

    import clarabel
    import cvxopt
    import picos

    stamp = machine_stamp(
        {"picos": picos.__version__, "clarabel": clarabel.__version__, "cvxopt": cvxopt.__version__}
    )
    for solver in ("clarabel", "cvxopt"):  # warm-up: imports, first solves
        design(random_plant(3, args.seed), Settings(beta=BETA, solver=solver))
        _full(random_plant(3, args.seed), Settings(beta=BETA, solver=solver), 1)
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
    print_head(columns)
    rows: list[list[Cell]] = []
    good = True
    for form in args.forms:
        for n in args.n:
            plant = random_plant(n, args.seed)
            settings = Settings(form=form, beta=BETA, lam=LAMBDA)
            ours_total, _, ours = timed(plant, settings, args.repeats)
            row: list[Cell] = [form, n, round(ours_total, 3), ours.status, _mu(ours), _norm(ours)]
            if n <= args.cvxopt_max_n:
                ref_total, _, ref = _full(
                    plant, Settings(form=form, beta=BETA, lam=LAMBDA, solver="cvxopt"), args.repeats
                )
                row += [
                    round(ref_total, 3),
                    ref.status,
                    _mu(ref),
                    _norm(ref),
                    round(ref_total / ours_total, 1),
                ]
                good &= ref.status == ours.status
                if ref.mu is not None and ours.mu is not None:
                    good &= abs(ours.mu**2 - ref.mu**2) <= 1e-5 * max(1.0, ref.mu**2)
            else:
                row += ["skipped", None, None, None, None]
            if n <= args.clarabel_max_n:
                cl_total, _, cl = _full(plant, settings, args.repeats)
                row += [round(cl_total, 3), round(cl_total / ours_total, 1)]
                good &= cl.status == ours.status
            else:
                row += ["skipped", None]
            row.append(str(ours.solver.get("route", "-")))
            print_row(row)
            rows.append(row)
    command = "benchmarks/observer_synthesis.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    table = {"id": "routes", "columns": columns, "rows": rows}
    write_record(args.json, "observer_synthesis", command.strip(), [table], stamp)
    print(f"record: {args.json}")
    return 0 if good else 1


def _mu(found: Design) -> float | None:
    return significant(found.mu, 6) if found.mu is not None else None


def _norm(found: Design) -> float | None:
    return significant(float(np.linalg.norm(found.L, 2))) if found.L is not None else None


if __name__ == "__main__":
    sys.exit(main())
