"""The least-norm gain step: its time beside the solve's, and the norms it gives.

On the seeded random plants of ``benchmarks/observer_plants.py`` (its settings),
:func:`bgc.synthesis.observer.design` runs with ``least_norm`` off and on; the table
gives the whole call's wall time for each, the solve's time and the least-norm step's (both
from the design's record), ``||L||_2`` of the solver's gain and of the reported one, and
whether the step's gain was used.

Run: ``.venv/bin/python benchmarks/observer_least_norm.py [--n 4 10 20] [--forms dilated
direct structured] [--seed 2024]``. Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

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

from bgc.synthesis.observer import Settings, design


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[4, 10, 20])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--seed", type=int, default=2024)
    add_json_option(parser, "observer_least_norm")
    args = parser.parse_args(argv)
    stamp = machine_stamp(_versions())
    columns = [
        "n",
        "form",
        "status",
        "off: total s",
        "on: total s",
        "solve s",
        "least-norm s",
        "‖L‖ solved",
        "‖L‖ used",
        "applied",
    ]
    print_head(columns)
    rows: list[list[Cell]] = []
    base = Settings(objective="min-mu", beta=BETA, lam=LAMBDA)
    for n in args.n:
        plant = random_plant(n, args.seed)
        for form in args.forms:
            began = time.perf_counter()
            off = design(plant, replace(base, form=form, least_norm=False))
            middle = time.perf_counter()
            on = design(plant, replace(base, form=form))
            end = time.perf_counter()
            record = on.least_norm
            norms: list[Cell] = (
                [
                    significant(record["norm_solved"], 4),
                    significant(record["norm"], 4),
                    "yes" if record["applied"] else "no",
                ]
                if record
                else [None, None, None]
            )
            row: list[Cell] = [
                n,
                form,
                on.status,
                round(middle - began, 3),
                round(end - middle, 3),
                round(on.solve_seconds, 3),
                round(on.least_norm_seconds, 3),
                *norms,
            ]
            print_row(row)
            rows.append(row)
            assert off.status == on.status
    command = "benchmarks/observer_least_norm.py " + " ".join(argv or sys.argv[1:])
    table = {"id": "least-norm", "columns": columns, "rows": rows}
    write_record(args.json, "observer_least_norm", command.strip(), [table], stamp)
    print(f"record: {args.json}")
    return 0


def _versions() -> dict[str, str]:
    import clarabel
    import cvxopt
    import picos

    return {
        "picos": picos.__version__,
        "clarabel": clarabel.__version__,
        "cvxopt": cvxopt.__version__,
    }


if __name__ == "__main__":
    raise SystemExit(main())
