"""The eliminated observer LMI's solve by its two KKT solvers: bgc's structured one against
CVXOPT's dense one.

Each run is :func:`bgc.synthesis.eliminated.solve_structured` or
:func:`bgc.synthesis.eliminated.solve_dense` on the eliminated problem of a seeded random
plant of ``benchmarks/observer_plants.py`` (balanced, the weights of the observer's route,
``min-mu``: gamma fixed at the Lipschitz bound times 1.01, margin ``2e-7``), with one BLAS
thread. The repeats are interleaved. The table gives the median seconds of each, their ratio,
CVXOPT's status and iteration count by each, the relative difference of the objective, the
dense Gram matrix's flops per iteration (what the ``auto`` choice of
:data:`bgc.synthesis.eliminated.KKT` compares with
:data:`bgc.synthesis.eliminated.STRUCTURED_FLOPS`) and that choice.

Run: ``.venv/bin/python benchmarks/kkt_solvers.py [--n 10 20 30 40]
[--forms dilated direct structured] [--repeats 3] [--seed 2024]``.
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np
from observer_plants import BETA, LAMBDA, plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, table

from bgc.synthesis import eliminated
from bgc.synthesis import lmi as forms
from bgc.synthesis.scaling import balance
from bgc.synthesis.threads import one_blas_thread

SOLVERS = ("structured", "dense")
BOUNDS = {"eps": 0.0, "gamma": 0.0, "tau": 1e-7}


def problem_of(plant: forms.PlantData, form: str) -> eliminated.Problem:
    """The eliminated problem the observer's route poses for ``plant``."""
    scaled, _ = balance(plant)
    tx, ty, td = scaled.scales()
    weights = eliminated.Weights(x=np.diag(tx * tx), y=np.diag(ty * ty), d=np.diag(td * td))
    s = eliminated.structure(form, scaled, BETA, LAMBDA, plant.lipschitz * 1.01, True, weights)
    return eliminated.eliminate(s, plant.n)


@one_blas_thread
def run(problem: eliminated.Problem, solver: str) -> tuple[float, eliminated.Solution]:
    """One solve: its wall seconds and the solution."""
    call = eliminated.solve_structured if solver == "structured" else eliminated.solve_dense
    start = time.perf_counter()
    found = call(problem, {"eps": 1.0, "gamma": -1.0}, 2e-7, BOUNDS)
    return time.perf_counter() - start, found


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0 if both solvers agree on every status."""
    parser = plant_options(command_line("kkt_solvers", __doc__), [10, 20, 30, 40])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    stamp = machine_stamp("cvxopt")
    for form in args.forms:  # warm-up
        for solver in SOLVERS:
            run(problem_of(random_plant(3, args.seed), form), solver)
    columns = [
        "form",
        "n",
        "structured s",
        "dense s",
        "dense / structured",
        "status (both)",
        "iterations structured / dense",
        "objective rel. difference",
        "dense Gram flops",
        "auto picks",
    ]
    agree: list[bool] = []

    def row(form: str, n: int) -> list[Cell]:
        problem = problem_of(random_plant(n, args.seed), form)
        times: dict[str, list[float]] = {s: [] for s in SOLVERS}
        last: dict[str, eliminated.Solution] = {}
        for _ in range(args.repeats):
            for solver in SOLVERS:
                seconds, found = run(problem, solver)
                times[solver].append(seconds)
                last[solver] = found
        ours, theirs = last["structured"], last["dense"]
        agree.append(ours.status == theirs.status)
        difference: Cell = None
        if ours.scalars and theirs.scalars:
            a, b = ours.scalars["eps"], theirs.scalars["eps"]
            difference = f"{abs(a - b) / max(abs(b), 1e-300):.1e}"
        median = {s: statistics.median(times[s]) for s in SOLVERS}
        return [
            form,
            n,
            round(median["structured"], 3),
            round(median["dense"], 3),
            round(median["dense"] / median["structured"], 1),
            ours.status if ours.status == theirs.status else f"{ours.status} / {theirs.status}",
            f"{ours.iterations} / {theirs.iterations}",
            difference,
            f"{problem.dense_flops():.2g}",
            eliminated.kkt_choice(problem),
        ]

    rows = (row(form, n) for form in args.forms for n in args.n)
    save(args, argv, stamp, [table("kkt", columns, rows)])
    return 0 if all(agree) else 1


if __name__ == "__main__":
    sys.exit(main())
