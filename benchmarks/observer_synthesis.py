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
import os
import platform
import statistics
import sys
import time

import numpy as np
from observer_plants import BETA, LAMBDA, random_plant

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


def _norm(found: Design) -> str:
    return f"{np.linalg.norm(found.L, 2):9.3g}" if found.L is not None else f"{'-':>9}"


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
    args = parser.parse_args(argv)
    from bgc.synthesis import observer

    for item in args.clarabel:
        key, _, value = item.partition("=")
        observer.CLARABEL_SETTINGS[key] = json.loads(value)

    import clarabel
    import cvxopt
    import picos

    print(
        f"python {platform.python_version()}, picos {picos.__version__}, clarabel "
        f"{clarabel.__version__}, cvxopt {cvxopt.__version__}, numpy {np.__version__}; "
        f"{platform.machine()}; seed {args.seed}; median of {args.repeats}; load average "
        f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )
    for solver in ("clarabel", "cvxopt"):  # warm-up: imports, first solves
        design(random_plant(3, args.seed), Settings(beta=BETA, solver=solver))
        _full(random_plant(3, args.seed), Settings(beta=BETA, solver=solver), 1)
    header = (
        f"{'form':>10} {'n':>3} | {'eliminated s':>12} {'status':>10} {'mu':>10} "
        f"{'||L||':>9} | {'picos+CVXOPT s':>14} {'status':>10} {'mu':>10} {'||L||':>9} "
        f"{'ratio':>6} | {'picos+Clarabel s':>16} {'ratio':>6}"
    )
    print(header)
    print("-" * len(header))
    good = True
    for form in args.forms:
        for n in args.n:
            plant = random_plant(n, args.seed)
            settings = Settings(form=form, beta=BETA, lam=LAMBDA)
            ours_total, _, ours = timed(plant, settings, args.repeats)
            route = ours.solver.get("route", "-")
            line = (
                f"{form:>10} {n:>3} | {ours_total:12.3f} {ours.status:>10} "
                f"{_mu(ours):>10} {_norm(ours)} |"
            )
            if n <= args.cvxopt_max_n:
                ref_total, _, ref = _full(
                    plant, Settings(form=form, beta=BETA, lam=LAMBDA, solver="cvxopt"), args.repeats
                )
                line += (
                    f" {ref_total:14.3f} {ref.status:>10} {_mu(ref):>10} {_norm(ref)} "
                    f"{ref_total / ours_total:6.1f} |"
                )
                good &= ref.status == ours.status
                if ref.mu is not None and ours.mu is not None:
                    good &= abs(ours.mu**2 - ref.mu**2) <= 1e-5 * max(1.0, ref.mu**2)
            else:
                line += f" {'skipped':>14} {'-':>10} {'-':>10} {'-':>9} {'-':>6} |"
            if n <= args.clarabel_max_n:
                cl_total, _, cl = _full(plant, settings, args.repeats)
                line += f" {cl_total:16.3f} {cl_total / ours_total:6.1f}"
                good &= cl.status == ours.status
            else:
                line += f" {'skipped':>16} {'-':>6}"
            print(line + f"  ({route})", flush=True)
    return 0 if good else 1


def _mu(found: Design) -> str:
    return f"{found.mu:10.6g}" if found.mu is not None else f"{'-':>10}"


if __name__ == "__main__":
    sys.exit(main())
