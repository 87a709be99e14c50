"""Observer synthesis time: the gain eliminated (CVXOPT, dense) against the full LMI in picos.

Each run is the whole :func:`bgc.synthesis.observer.design` (pose, solve, recover the gain,
every independent check; one BLAS thread, as ``design`` always runs) on a seeded random plant,
by three routes in one process: bgc's default (the projection lemma's eliminated LMI solved by
CVXOPT directly, :mod:`bgc.synthesis.eliminated`), and the full LMI posed in picos and solved
by CVXOPT or by bgc's Clarabel interface (``eliminated.ENABLED = False``: the least-norm step
is then posed in picos too). The repeats are interleaved (one run of each route in turn). The
table ``routes`` gives the median wall time of each, the ratios of the full routes' times to
the eliminated one's, the status, ``mu``, ``||L||_2`` and how the least-norm step was solved;
``split`` the medians of the solve's time, the least-norm step's and the rest (the checks,
posing, the gain) of each route.

The plants and settings are those of ``benchmarks/observer_plants.py`` (seeded random plants
with a stable ``A``, two outputs, three disturbances, one fault and a Lipschitz nonlinearity;
``min-mu``, ``beta = 0.1``, ``lambda = 0.2``).

The full routes run only up to ``--full-max-n`` (default 40). With ``--full-timeout T`` each
run of a full route is made in a forked process and stopped after T seconds: its cells then
say ``> T (stopped)``, its ratio is a lower bound and its status ``not finished``. The exit
status is 0 when the routes that decided (not stopped, not ``too-large``) agree on the
verdict and, where both give one, the eliminated route and picos + CVXOPT on mu.

Run: ``.venv/bin/python benchmarks/observer_synthesis.py [--n 4 10 20 40]
[--forms dilated direct structured] [--repeats 1] [--seed 2024] [--full-max-n 40]
[--full-timeout SECONDS] [--clarabel KEY=JSON ...]`` (``--clarabel`` changes bgc's Clarabel
settings for the run, e.g.
``iterative_refinement_enable=false``, ``direct_solve_method='"qdldl"'``).
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import json
import multiprocessing
import statistics
import sys
import time
from collections.abc import Sequence

import numpy as np
from observer_plants import BETA, LAMBDA, plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.synthesis import eliminated, observer
from bgc.synthesis.lmi import PlantData
from bgc.synthesis.observer import TOO_LARGE, Design, Settings, design

ROUTES = ("eliminated", "cvxopt", "clarabel")


def run(plant: PlantData, form: str, route: str) -> tuple[float, Design]:
    """One whole ``design()`` by a route: its wall seconds and the design."""
    solver = "cvxopt" if route == "cvxopt" else "clarabel"
    settings = Settings(form=form, beta=BETA, lam=LAMBDA, solver=solver)
    eliminated.ENABLED = route == "eliminated"
    try:
        start = time.perf_counter()
        found = design(plant, settings)
        return time.perf_counter() - start, found
    finally:
        eliminated.ENABLED = True


def run_limited(
    plant: PlantData, form: str, route: str, limit: float
) -> tuple[float, Design | None]:
    """:func:`run` in a forked process, stopped after ``limit`` seconds: its wall seconds and
    design, or ``(limit, None)`` when it did not finish."""
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)

    def child() -> None:
        sender.send(run(plant, form, route))

    process = context.Process(target=child)
    process.start()
    try:
        if receiver.poll(limit):
            return receiver.recv()
        return limit, None
    finally:
        process.kill()
        process.join()


def _mu(found: Design | None) -> float | None:
    return significant(found.mu, 6) if found is not None and found.mu is not None else None


def _norm(found: Design | None) -> str:
    return f"{np.linalg.norm(found.L, 2):.3g}" if found is not None and found.L is not None else "-"


def _status(found: Design | None) -> str:
    return found.status if found is not None else "not finished"


def _same(values: Sequence[Cell]) -> Cell:
    """One value when all agree, else all of them."""
    return values[0] if len(set(values)) == 1 else " / ".join(str(v) for v in values)


def _split(times: list[tuple[float, float, float] | None]) -> str:
    """``solve / least-norm / rest`` (medians of the repeats) of one route."""
    finished = [t for t in times if t is not None]
    if len(finished) < len(times):
        return "not finished"
    return " / ".join(f"{statistics.median(t[i] for t in finished):.3f}" for i in range(3))


def main(argv: list[str] | None = None) -> int:
    """Print the tables; 0 if the routes agree on the verdict and on mu."""
    parser = plant_options(command_line("observer_synthesis", __doc__), [4, 10, 20, 40])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--full-max-n", type=int, default=40, help="largest n of the full routes")
    parser.add_argument(
        "--full-timeout",
        type=float,
        default=None,
        help="stop each run of a full route after this many seconds (in a forked process)",
    )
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
    for form in args.forms:  # warm-up: imports, first solves
        for route in ROUTES:
            run(random_plant(3, args.seed), form, route)
    columns = [
        "form",
        "n",
        "eliminated s",
        "picos + CVXOPT s (full)",
        "ratio",
        "picos + Clarabel s (full)",
        "ratio",
        "status (all three)",
        "mu (all three)",
        "‖L‖ eliminated / CVXOPT full",
        "least-norm route",
    ]
    split_columns = [
        "form",
        "n",
        "eliminated: solve / least-norm / rest s",
        "picos + CVXOPT: solve / least-norm / rest s",
        "picos + Clarabel: solve / least-norm / rest s",
    ]
    checks: list[bool] = []
    splits: list[list[Cell]] = []

    def row(form: str, n: int) -> list[Cell]:
        plant = random_plant(n, args.seed)
        routes = ROUTES if n <= args.full_max_n else ROUTES[:1]
        totals: dict[str, list[float]] = {route: [] for route in routes}
        parts: dict[str, list[tuple[float, float, float] | None]] = {r: [] for r in routes}
        last: dict[str, Design | None] = {}
        for _ in range(args.repeats):  # interleaved, so that load affects every route alike
            for route in routes:
                if route == "eliminated" or args.full_timeout is None:
                    seconds, found = run(plant, form, route)
                else:
                    seconds, found = run_limited(plant, form, route, args.full_timeout)
                totals[route].append(seconds)
                last[route] = found
                if found is None:
                    parts[route].append(None)
                    continue
                rest = seconds - found.solve_seconds - found.least_norm_seconds
                parts[route].append((found.solve_seconds, found.least_norm_seconds, rest))
        median = {route: statistics.median(totals[route]) for route in routes}
        stopped = {route for route in routes if None in parts[route]}
        ours = last["eliminated"]
        assert ours is not None
        ln_route = ",".join(sorted(set(ours.least_norm.get("routes", {}).values()))) or None
        splits.append([form, n, *(_split(parts[route]) for route in routes)])
        if len(routes) == 1:
            splits[-1] += ["skipped", "skipped"]
            return [
                form,
                n,
                round(median["eliminated"], 3),
                "skipped",
                None,
                "skipped",
                None,
                ours.status,
                _mu(ours),
                _norm(ours),
                ln_route,
            ]
        ref, cl = last["cvxopt"], last["clarabel"]
        decided = [d for d in (ours, ref, cl) if d is not None and d.status != TOO_LARGE]
        checks.append(len({d.status for d in decided}) == 1)
        if ref is not None and ref.mu is not None and ours.mu is not None:
            checks.append(abs(ours.mu**2 - ref.mu**2) <= 1e-5 * max(1.0, ref.mu**2))
        mus = [_mu(d) for d in (ours, ref, cl)]
        numbers = [m for m in mus if m is not None]
        if len(numbers) == 3 and max(numbers) - min(numbers) <= 2e-6 * max(numbers):
            mus = mus[:1]  # the same to solver accuracy

        def time_cell(route: str) -> Cell:
            value = round(median[route], 3)
            return f"> {value:g} (stopped)" if route in stopped else value

        def ratio_cell(route: str) -> Cell:
            value = round(median[route] / median["eliminated"], 1)
            return f"> {value:g}" if route in stopped else value

        return [
            form,
            n,
            round(median["eliminated"], 3),
            time_cell("cvxopt"),
            ratio_cell("cvxopt"),
            time_cell("clarabel"),
            ratio_cell("clarabel"),
            _same([_status(d) for d in (ours, ref, cl)]),
            _same(mus),
            f"{_norm(ours)} / {_norm(ref)}",
            ln_route,
        ]

    rows = (row(form, n) for form in args.forms for n in args.n)
    routes_table = table("routes", columns, rows)
    save(args, argv, stamp, [routes_table, table("split", split_columns, splits)])
    return 0 if all(checks) else 1


if __name__ == "__main__":
    sys.exit(main())
