"""The least-norm gain step: its time beside the solve's, and the norms it gives.

On the seeded random plants of ``benchmarks/observer_plants.py`` (its settings),
:func:`bgc.synthesis.observer.design` runs with ``least_norm`` off and on; the table
gives the whole call's wall time for each, the solve's time and the least-norm step's (both
from the design's record), ``||L||_2`` of the solver's gain and of the reported one, and
whether the step's gain was used. The table ``feasibility`` takes the same plants without
disturbances (min-mu is then a feasibility problem, and the solver's P is arbitrary) and
times, on the solve's answer, the fixed-P step alone and the whole least-norm step (the
normalised problem, then the fixed-P one from the better of its answer and the solve's), with
the balanced norm ``||Ls||_2`` each gives (``-`` when a step gave no certified gain).

Run: ``.venv/bin/python benchmarks/observer_least_norm.py [--n 4 10 20] [--forms dilated
direct structured] [--seed 2024]``. Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np
from observer_plants import BETA, LAMBDA, plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.synthesis import observer
from bgc.synthesis.lmi import PlantData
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
    least = table("least-norm", columns, rows)
    feasibility = table(
        "feasibility",
        [
            "n",
            "form",
            "solve s",
            "‖Ls‖ solved",
            "fixed P: s",
            "‖Ls‖",
            "normalised + fixed P: s",
            "‖Ls‖",
        ],
        (_feasibility_row(n, form, base, args.seed) for n in args.n for form in args.forms),
    )
    save(args, argv, stamp, [least, feasibility])
    return 0


def _captured(plant: PlantData, settings: Settings) -> dict[str, Any]:
    """What design() hands to the least-norm step: context, found design, values, delta."""
    seen: dict[str, Any] = {}
    step = observer._least_norm

    def capture(c: Any, found: Any, v: Any, delta: float) -> Any:
        seen.update(c=c, found=found, v=v, delta=delta)
        return found

    observer._least_norm = capture
    try:
        design(plant, settings)
    finally:
        observer._least_norm = step
    return seen


def _feasibility_row(n: int, form: str, base: Settings, seed: int) -> list[Cell]:
    plant = random_plant(n, seed)
    plant = replace(plant, D1=np.zeros((n, 0)), D2=np.zeros((plant.outputs, 0)))
    seen = _captured(plant, replace(base, form=form))
    if not seen:
        return [n, form, None, None, None, None, None, None]
    c, found, v, delta = seen["c"], seen["found"], seen["v"], seen["delta"]
    common = observer.carried(found)

    def norm(candidate: Any) -> float | None:
        if candidate is None or not candidate.certified:
            return None
        return significant(float(np.linalg.norm(c.scaling.gain_to_balanced(candidate.L), 2)), 4)

    began = time.perf_counter()
    alone = observer._fixed_p_step(c, found, v, delta, common)[0]
    middle = time.perf_counter()
    # the chain: normalised, then fixed P (also from the solve's P when normalised applied)
    after = observer._least_norm(c, found, v, delta)
    end = time.perf_counter()
    assert {"normalised", "fixed_p"} <= set(after.least_norm["steps"])
    return [
        n,
        form,
        round(found.solve_seconds, 3),
        norm(found),
        round(middle - began, 3),
        norm(alone),
        round(end - middle, 3),
        norm(after),
    ]


if __name__ == "__main__":
    sys.exit(main())
