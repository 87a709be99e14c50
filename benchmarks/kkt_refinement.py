"""The refinement steps of the structured KKT solver with the dense ``G``: which to try.

Each run is :func:`bgc.synthesis.eliminated.solve_structured` with ``G`` given to CVXOPT as
the dense matrix (:data:`bgc.synthesis.kronecker.DENSE_OPERATOR_BYTES` raised for the run)
and :data:`bgc.synthesis.kronecker.REFINEMENT_DENSE` set to each policy of ``--policies``
(the step counts tried in turn, ``1,2``: one step, then two when one does not decide),
against :func:`bgc.synthesis.eliminated.solve_dense` (CVXOPT's own KKT solver), on the
eliminated problems of ``benchmarks/kkt_solvers.py`` for seeded random plants of several
seeds. The table ``refinement`` gives, for each plant, CVXOPT's status and iteration count
by each, how many KKT matrices the deciding run shifted, the seconds of one run, and
whether the structured solve agrees (the same status, iterations within two, decided by
the policy's first run). When a run ends undecided (or stops on
:data:`bgc.synthesis.kronecker.MAX_SHIFTED_DENSE`), the cell gives what it gave and then
what the next run (the next step count, at last the function form) gave; the seconds are
those of all. The table ``total`` gives, for each policy, the seconds over all the plants
and how many its first run decided as the dense solver did. Why bgc tries one step first:
see ``REFINEMENT_DENSE``.

Run: ``.venv/bin/python benchmarks/kkt_refinement.py [--n 10 20 30] [--seeds 2024 7 11]
[--forms dilated direct structured] [--policies 1 2 1,2]``.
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
def run(
    problem: eliminated.Problem, policy: tuple[int, ...] | None
) -> tuple[float, eliminated.Solution]:
    """One solve (``policy`` None: CVXOPT's dense KKT solver): its seconds and solution."""
    start = time.perf_counter()
    if policy is None:
        found = eliminated.solve_dense(problem, OBJECTIVE, 2e-7, BOUNDS)
        return time.perf_counter() - start, found
    saved = kronecker.REFINEMENT_DENSE, kronecker.DENSE_OPERATOR_BYTES
    kronecker.REFINEMENT_DENSE, kronecker.DENSE_OPERATOR_BYTES = policy, float("inf")
    try:
        found = eliminated.solve_structured(problem, OBJECTIVE, 2e-7, BOUNDS)
    finally:
        kronecker.REFINEMENT_DENSE, kronecker.DENSE_OPERATOR_BYTES = saved
    return time.perf_counter() - start, found


def _policy(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in text.split(","))


def _name(policy: tuple[int, ...]) -> str:
    return ", then ".join(str(steps) for steps in policy) + " step(s)"


def main(argv: list[str] | None = None) -> int:
    """Print the tables; 0 always (they report, they do not judge)."""
    parser = plant_options(command_line("kkt_refinement", __doc__), [10, 20, 30])
    parser.add_argument("--seeds", type=int, nargs="+", default=[2024, 7, 11])
    parser.add_argument("--forms", nargs="+", default=["dilated", "direct", "structured"])
    parser.add_argument("--policies", type=_policy, nargs="+", default=[(1,), (2,), (1, 2)])
    args = parser.parse_args(argv)
    stamp = machine_stamp("cvxopt")
    columns = ["form", "n", "seed", "dense: status, iterations"]
    for policy in args.policies:
        name = _name(policy)
        columns += [f"{name}: status, iterations, shifted", f"{name}: s, agrees"]
    seconds_of = {policy: 0.0 for policy in args.policies}
    agreed = {policy: 0 for policy in args.policies}
    plants = 0

    def row(form: str, n: int, seed: int) -> list[Cell]:
        nonlocal plants
        problem = problem_of(random_plant(n, seed), form)
        _, dense = run(problem, None)
        plants += 1
        cells: list[Cell] = [form, n, seed, f"{dense.status}, {dense.iterations}"]
        for policy in args.policies:
            seconds, found = run(problem, policy)
            first = found.extra.get("dense_operator")  # the runs that did not decide
            agrees = (
                first is None
                and found.status == dense.status
                and abs(found.iterations - dense.iterations) <= 2
            )
            seconds_of[policy] += seconds
            agreed[policy] += int(agrees)
            said = f"{found.status}, {found.iterations}, {found.extra.get('shifted')}"
            if first is not None:
                then = "the function form" if found.extra.get("operator") == "function" else ""
                said = f"{first}; then {then or 'the dense G'}: {said}"
            cells += [said, f"{seconds:.3f}, {'yes' if agrees else 'no'}"]
        return cells

    rows = (row(form, n, seed) for n in args.n for seed in args.seeds for form in args.forms)
    refinement = table("refinement", columns, rows)
    totals = table(
        "total",
        ["policy", "plants", "seconds, all plants", "first run agrees"],
        [
            [_name(policy), plants, round(seconds_of[policy], 3), agreed[policy]]
            for policy in args.policies
        ],
    )
    save(args, argv, stamp, [refinement, totals])
    return 0


if __name__ == "__main__":
    sys.exit(main())
