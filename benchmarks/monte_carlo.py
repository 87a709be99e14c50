"""Time of a Monte-Carlo calibration of the example: N runs of a 1 s scenario, detectors included.

The model is ``models/single_link_manipulator.yaml`` with one scenario added to a copy of its
text (``one_second``: 1 s at dt = 1e-4 s, 10,001 samples, the input and the disturbances (79)
of the paper's scenarios, 2 % measurement noise). Its parameters declare no uncertainty, and
declaring one would change the observer's design (a parameter's uncertainty is a design
disturbance); so the runs draw K, B and Jl uniformly within +-5 % of their values (a box given
to :func:`bgc.calibrate.monte_carlo`), with the example's observer gain unchanged. The observer
starts at the plant's initial state (x_hat0 = x0 = 0: no burn-in), so a 1 s run's J_L sits
in no start-up transient of the estimate. Each run integrates the plant (LSODA, rtol 1e-8,
the absolute tolerances of one pilot pass of the nominal plant per worker), adds fresh noise,
and runs the ARRs (numpy) and the streaming detector (the observer, EARRs, sliding IEARR; the
generated C, or the generated Python) with J_L of every residual. Each row is one
:func:`~bgc.calibrate.monte_carlo` call, all its costs included (the worker processes'
start, each worker's build of the plant, module and C library; the model compiled once
before, not timed); the rows interleaved in each repeat, each its best.

Run: ``.venv/bin/python benchmarks/monte_carlo.py [--runs 1000] [--workers 2]
[--python-runs 20] [--repeat 1]``.
"""

from __future__ import annotations

import time
from pathlib import Path

from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.calibrate import monte_carlo
from bgc.pipeline import COMPILE, run_text
from bgc.simulation import montecarlo as mc

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "single_link_manipulator.yaml"
SCENARIO = """\
  - name: one_second
    description: 1 s of the paper's input and disturbances (79), 2 % noise (benchmark)
    duration: 1
    inputs: {u: "2*sin(t)"}
    disturbances: *d79
    noise: {all: {relative: 2%}}
"""
UNCERTAIN = ("K", "B", "Jl")
SPREAD = 0.05


def model_text() -> str:
    """The example's text with the benchmark's scenario appended to its scenarios."""
    text = MODEL.read_text(encoding="utf-8")
    return text.rstrip("\n") + "\n" + SCENARIO


def main(argv: list[str] | None = None) -> int:
    parser = command_line("monte_carlo", __doc__)
    parser.add_argument("--runs", type=int, default=1000, help="runs of the C rows (1000)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (2)")
    parser.add_argument(
        "--python-runs", type=int, default=20, help="runs of the Python-detector row (20; 0: none)"
    )
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args(argv)
    stamp = machine_stamp("numpy", "scipy")
    compiled = run_text(
        model_text(), str(MODEL.with_name("single_link_manipulator_mc.yaml")), (*COMPILE, "ir")
    )
    values = {p.name: p.value for p in compiled.model.parameters}
    box = mc.Box(
        UNCERTAIN,
        tuple(values[n] for n in UNCERTAIN),
        tuple(values[n] * (1 - SPREAD) for n in UNCERTAIN),
        tuple(values[n] * (1 + SPREAD) for n in UNCERTAIN),
    )
    scenario = mc.scenario_named(compiled.model, "one_second")
    steps = scenario.samples + 1
    plans = [("c", args.workers, args.runs), ("c", 1, max(args.runs // 5, 2))]
    if args.python_runs:
        plans.append(("python", args.workers, args.python_runs))
    best: dict[tuple[str, int, int], float] = {}
    for _ in range(args.repeat):
        for plan in plans:  # interleaved, so that the load weighs on each alike
            engine, workers, runs = plan
            began = time.perf_counter()
            monte_carlo(compiled, "one_second", runs, engine=engine, workers=workers, box=box)
            spent = time.perf_counter() - began
            best[plan] = min(spent, best.get(plan, float("inf")))

    def rows():
        for plan in plans:
            engine, workers, runs = plan
            seconds = best[plan]
            cells: list[Cell] = [
                engine,
                workers,
                runs,
                runs * steps,
                significant(seconds),
                significant(1e3 * seconds / runs),
            ]
            yield cells

    columns = [
        "detector",
        "workers",
        "runs",
        "detector steps",
        "seconds",
        "ms per run",
    ]
    notes = [
        f"scenario one_second: {steps} samples per run, dt = {scenario.dt:g} s; K, B, Jl "
        f"uniform within +-{SPREAD:.0%}; x_hat0 = x0 (no burn-in)"
    ]
    save(args, argv, stamp, [table("runs", columns, list(rows()))], notes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
