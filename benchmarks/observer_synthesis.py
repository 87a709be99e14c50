"""Observer synthesis time: the bgc path (picos + bgc's Clarabel interface) against picos + CVXOPT.

Each run is :func:`bgc.synthesis.observer.design` (pose the LMI in picos, solve, check the
answer with numpy) on a seeded random plant; the table gives the wall time of the whole call
and of picos' ``solve`` inside it, with the status and ``mu`` of each backend, and the ratio
of the CVXOPT path's total time to the Clarabel path's.

Random plant of order ``n`` (the recipe of the issue), drawn from
``numpy.random.default_rng([seed, n])`` in this order: ``M`` with i.i.d. ``N(0, 1/n)``
entries and ``A = M - (max Re eig(M) + 1) I`` (stable, spectral abscissa -1); ``C`` (2
outputs) and ``D1`` (3 columns) with i.i.d. ``N(0, 1)`` entries; ``D2`` with i.i.d.
``N(0, 0.01^2)`` entries; one fault column ``Q1`` with ``N(0, 1)`` entries, ``Q2 = 0``; phi
enters the last state and reads the first (``G = 0.1 e_n``, ``H = e_1^T``: Lipschitz bound
0.1 in x, 1 for psi). Settings: objective ``min-mu``, ``beta = 0.1``, ``lambda = 0.2``, the
other defaults.

CVXOPT runs only up to ``--cvxopt-max-n`` (default 40), to keep larger runs short.

Run: ``.venv/bin/python benchmarks/observer_synthesis.py [--n 4 10 20 40]
[--forms dilated direct structured] [--repeats 1] [--seed 2024] [--cvxopt-max-n 40]
[--clarabel KEY=JSON ...]`` (``--clarabel`` changes bgc's Clarabel settings for the run, e.g.
``iterative_refinement_enable=false``, ``direct_solve_method='"qdldl"'``).
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import numpy as np

from bgc.synthesis.lmi import PlantData
from bgc.synthesis.observer import Design, Settings, design

LIPSCHITZ = 0.1
BETA = 0.1


def random_plant(n: int, seed: int) -> PlantData:
    """The seeded random plant of order ``n`` described in the module docstring."""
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
    return PlantData(A=a, C=c, D1=d1, D2=d2, Q1=q1, Q2=np.zeros((2, 1)),
                     G=g, H=h, lipschitz=LIPSCHITZ, psi_lipschitz=1.0)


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


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0 if every Clarabel design is certified and the backends agree."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[4, 10, 20, 40])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--cvxopt-max-n", type=int, default=40)
    parser.add_argument("--clarabel", nargs="*", default=[], metavar="KEY=JSON",
                        help="extra Clarabel settings for the bgc path, e.g. "
                             "iterative_refinement_enable=false max_threads=2")
    args = parser.parse_args(argv)
    from bgc.synthesis import observer

    for item in args.clarabel:
        key, _, value = item.partition("=")
        observer.CLARABEL_SETTINGS[key] = json.loads(value)

    import clarabel
    import cvxopt
    import picos

    print(f"python {platform.python_version()}, picos {picos.__version__}, clarabel "
          f"{clarabel.__version__}, cvxopt {cvxopt.__version__}, numpy {np.__version__}; "
          f"{platform.machine()}; seed {args.seed}; median of {args.repeats}")
    design(random_plant(3, args.seed), Settings(beta=BETA))  # warm-up: imports, first solve
    design(random_plant(3, args.seed), Settings(beta=BETA, solver="cvxopt"))
    header = (f"{'form':>10} {'n':>3} {'Clarabel s (solve)':>19} {'status':>10} "
              f"{'CVXOPT s (solve)':>19} {'status':>10} {'ratio':>6} {'mu Clarabel':>12} "
              f"{'mu CVXOPT':>12}")
    print(header)
    print("-" * len(header))
    good = True
    for form in args.forms:
        for n in args.n:
            skip_cvxopt = n > args.cvxopt_max_n
            plant = random_plant(n, args.seed)
            settings = Settings(form=form, beta=BETA, lam=0.2)
            ours_total, ours_solve, ours = timed(plant, settings, args.repeats)
            good &= ours.certified
            if skip_cvxopt:
                ref_text, ref_status, ratio, ref_mu = f"{'skipped':>19}", "-", "-", "-"
            else:
                ref_total, ref_solve, ref = timed(
                    plant, Settings(form=form, beta=BETA, lam=0.2, solver="cvxopt"),
                    args.repeats)
                ref_text = f"{ref_total:9.3f} ({ref_solve:7.3f})"
                ref_status = ref.status
                ratio = f"{ref_total / ours_total:6.1f}"
                ref_mu = f"{ref.mu:12.6g}" if ref.mu is not None else "-"
                if ref.certified and ours.certified and ours.mu is not None:
                    good &= abs(ours.mu - ref.mu) <= 1e-4 * max(1.0, ref.mu)
            ours_mu = f"{ours.mu:12.6g}" if ours.mu is not None else "-"
            print(f"{form:>10} {n:>3} {ours_total:9.3f} ({ours_solve:7.3f}) "
                  f"{ours.status:>10} {ref_text} {ref_status:>10} {ratio:>6} "
                  f"{ours_mu:>12} {ref_mu:>12}", flush=True)
    return 0 if good else 1


if __name__ == "__main__":
    sys.exit(main())
