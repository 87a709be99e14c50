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

import sys
import time
from dataclasses import replace

from observer_plants import BETA, LAMBDA, plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.synthesis.observer import Settings, design


def _norms(step: dict) -> list[Cell]:
    applied = "yes" if step["applied"] else "no"
    return [significant(step["norm_solved"], 4), significant(step["norm"], 4), applied]


def main(argv: list[str] | None = None) -> int:
    """Print the table and write the record."""
    parser = plant_options(command_line("observer_least_norm", __doc__), [4, 10, 20])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    args = parser.parse_args(argv)
    stamp = machine_stamp("picos", "clarabel", "cvxopt")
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
    base = Settings(objective="min-mu", beta=BETA, lam=LAMBDA)

    def row(n: int, form: str) -> list[Cell]:
        plant = random_plant(n, args.seed)
        began = time.perf_counter()
        off = design(plant, replace(base, form=form, least_norm=False))
        middle = time.perf_counter()
        on = design(plant, replace(base, form=form))
        end = time.perf_counter()
        assert off.status == on.status
        step = on.least_norm
        return [
            n,
            form,
            on.status,
            round(middle - began, 3),
            round(end - middle, 3),
            round(on.solve_seconds, 3),
            round(on.least_norm_seconds, 3),
            *(_norms(step) if step else [None, None, None]),
        ]

    rows = (row(n, form) for n in args.n for form in args.forms)
    save(args, argv, stamp, [table("least-norm", columns, rows)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
