"""Cost of proving infeasibility: the certificate check of ``synthesis/farkas.py``.

For the seeded random plants of ``benchmarks/observer_plants.py`` (order ``n``), the
``printed`` form (always infeasible) and the ``dilated`` form with gamma fixed above its
ceiling ``1/lambda - beta`` (infeasible, ERRATA 14), the table gives the seconds of: the solve
(picos + Clarabel, which reports PrimalInfeasible), the extraction of the affine coefficients
(:func:`~bgc.synthesis.farkas.lmi_system`), the check of Clarabel's duals
(:func:`~bgc.synthesis.farkas.verify`), the auxiliary problem
(:func:`~bgc.synthesis.farkas.auxiliary`) and its check, with the margin and radius of each
certificate. Median of ``--repeats`` runs.

Run: ``.venv/bin/python benchmarks/farkas_certificate.py [--n 4 10 20] [--repeats 3]
[--seed 2024]``. Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import replace
from typing import Any

from observer_plants import BETA, LAMBDA, plant_options, random_plant
from record import Cell, command_line, machine_stamp, save, table

from bgc.synthesis import farkas
from bgc.synthesis import observer as ob


def _timed(function, *args):
    start = time.perf_counter()
    value = function(*args)
    return value, time.perf_counter() - start


def run(n: int, seed: int, form: str) -> dict[str, Any]:
    plant = random_plant(n, seed)
    if form == "dilated":  # gamma above the ceiling 1/lambda - beta
        plant = replace(plant, G=plant.G * 60, lipschitz=plant.lipschitz * 60)
    s = ob.Settings(form=form, beta=BETA, lam=LAMBDA)
    gamma = plant.lipschitz * (1 + s.margin)
    problem, _ = ob._pose(plant, s, gamma, True, s.strictness)
    outcome, solve = _timed(ob._solve, problem, s.solver)
    system, extract = _timed(farkas.lmi_system, plant, form, s.beta, s.lam, gamma, True, False)
    duals = ob._duals(problem)
    checked, check = _timed(farkas.verify, system, duals, "duals") if duals else (None, 0.0)
    found, aux = _timed(farkas.auxiliary, system)
    mine, aux_check = _timed(farkas.verify, system, found, "aux") if found else (None, 0.0)
    return {
        "solve": solve,
        "extract": extract,
        "check": check,
        "aux": aux,
        "aux_check": aux_check,
        "status": outcome.solution.info.get("clarabel_status") if outcome.solution else "-",
        "duals": checked,
        "mine": mine,
        "vars": len(system.variables),
        "rows": system.blocks[1].size,
    }


def _cert(c: Any) -> str | None:
    if c is None:
        return None
    return f"{'yes' if c.verified else 'no'} {c.margin:.2g}/{c.radius:.1e}"


def main(argv: list[str] | None = None) -> int:
    """Print the table and write the record."""
    parser = plant_options(command_line("farkas_certificate", __doc__), [4, 10, 20])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    stamp = machine_stamp()
    columns = [
        "form",
        "n",
        "vars",
        "LMI rows",
        "Clarabel",
        "solve s",
        "extract s",
        "check duals s",
        "duals verified margin/radius",
        "auxiliary s",
        "check s",
        "auxiliary verified",
    ]

    def row(form: str, n: int) -> list[Cell]:
        runs = [run(n, args.seed, form) for _ in range(args.repeats)]
        med = {
            k: round(statistics.median(r[k] for r in runs), 3)
            for k in ("solve", "extract", "check", "aux", "aux_check")
        }
        r = runs[-1]
        return [
            form,
            n,
            r["vars"],
            r["rows"],
            r["status"],
            med["solve"],
            med["extract"],
            med["check"],
            _cert(r["duals"]),
            med["aux"],
            med["aux_check"],
            _cert(r["mine"]),
        ]

    rows = (row(form, n) for form in ("printed", "dilated") for n in args.n)
    save(args, argv, stamp, [table("certificates", columns, rows)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
