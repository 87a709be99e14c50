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
import platform
import sys
import time
from dataclasses import replace

from observer_plants import BETA, LAMBDA, random_plant

from bgc.synthesis.observer import Settings, design


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[4, 10, 20])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args(argv)
    print(f"python {sys.version.split()[0]}, {platform.machine()}, seed {args.seed}")
    print(
        "| n | form | status | off: total s | on: total s | solve s | least-norm s | "
        "norm solved | norm used | applied |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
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
            norms = (
                (f"{record['norm_solved']:.4g} | {record['norm']:.4g} | {record['applied']}")
                if record
                else "- | - | -"
            )
            print(
                f"| {n} | {form} | {on.status} | {middle - began:.3f} | {end - middle:.3f} | "
                f"{on.solve_seconds:.3f} | {on.least_norm_seconds:.3f} | {norms} |"
            )
            assert off.status == on.status
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
