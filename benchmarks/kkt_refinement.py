"""The refinement steps of the structured KKT solver with the dense ``G``: one against two.

Each run is :func:`bgc.synthesis.eliminated.solve_structured` with ``G`` given to CVXOPT as
the dense matrix (:data:`bgc.synthesis.kronecker.DENSE_OPERATOR_BYTES` raised for the run)
and :data:`bgc.synthesis.kronecker.REFINEMENT_DENSE` set to each of ``--steps``, against
:func:`bgc.synthesis.eliminated.solve_dense` (CVXOPT's own KKT solver), on the eliminated
problems of ``benchmarks/kkt_solvers.py`` for seeded random plants of several seeds. The
table gives, for each plant, CVXOPT's status and iteration count by each, how many KKT
matrices were shifted, the seconds of one run, and whether the structured solve agrees
(the same status, iterations within two). When the dense ``G`` ends undecided (or stops on
:data:`bgc.synthesis.kronecker.MAX_SHIFTED_DENSE`), the cell gives its status and then what
the function form, which solves again, gave; the seconds are those of both. Why bgc takes
one step: see ``REFINEMENT_DENSE``.

Run: ``.venv/bin/python benchmarks/kkt_refinement.py [--n 10 20 30] [--seeds 2024 7 11]
[--forms dilated direct structured] [--steps 1 2]``.
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import sys
import time

from kkt_solvers import BOUNDS, problem_of
from observer_plants import plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, table

from bgc.synthesis import eliminated, kronecker
from bgc.synthesis.threads import one_blas_thread

OBJECTIVE = {"eps": 1.0, "gamma": -1.0}


@one_blas_thread
def run(problem: eliminated.Problem, steps: int | None) -> tuple[float, eliminated.Solution]:
    """One solve (``steps`` None: CVXOPT's dense KKT solver): its seconds and solution."""
    start = time.perf_counter()
    if steps is None:
        found = eliminated.solve_dense(problem, OBJECTIVE, 2e-7, BOUNDS)
        return time.perf_counter() - start, found
    saved = kronecker.REFINEMENT_DENSE, kronecker.DENSE_OPERATOR_BYTES
    kronecker.REFINEMENT_DENSE, kronecker.DENSE_OPERATOR_BYTES = steps, float("inf")
    try:
        found = eliminated.solve_structured(problem, OBJECTIVE, 2e-7, BOUNDS)
    finally:
        kronecker.REFINEMENT_DENSE, kronecker.DENSE_OPERATOR_BYTES = saved
    return time.perf_counter() - start, found


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0 always (it reports, it does not judge)."""
    parser = plant_options(command_line("kkt_refinement", __doc__), [10, 20, 30])
    parser.add_argument("--seeds", type=int, nargs="+", default=[2024, 7, 11])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--steps", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args(argv)
    stamp = machine_stamp("cvxopt")
    columns = ["form", "n", "seed", "dense: status, iterations"]
    for steps in args.steps:
        columns += [f"{steps} step(s): status, iterations, shifted", f"{steps} step(s): s, agrees"]

    def row(form: str, n: int, seed: int) -> list[Cell]:
        problem = problem_of(random_plant(n, seed), form)
        _, dense = run(problem, None)
        cells: list[Cell] = [form, n, seed, f"{dense.status}, {dense.iterations}"]
        for steps in args.steps:
            seconds, found = run(problem, steps)
            first = found.extra.get("dense_operator")  # the dense G's status when it failed
            agrees = (
                first is None
                and found.status == dense.status
                and abs(found.iterations - dense.iterations) <= 2
            )
            said = f"{found.status}, {found.iterations}, {found.extra.get('shifted')}"
            if first is not None:
                said = f"{first}; then the function form: {said}"
            cells += [said, f"{seconds:.3f}, {'yes' if agrees else 'no'}"]
        return cells

    rows = (row(form, n, seed) for n in args.n for seed in args.seeds for form in args.forms)
    save(args, argv, stamp, [table("refinement", columns, rows)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
