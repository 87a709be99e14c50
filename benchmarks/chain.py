"""Compile time and peak memory of bgc for the chain of N cells.

Each N runs in a fresh interpreter (``bgc compile`` on the YAML of
``bgc generate chain N``), so peak memory is that process's own. Printed per N:
wall time of the whole process (interpreter start and imports included), CPU
time, bgc's own compile time (the sum of its stages, from ``timings.json``), the
time per stage (``arrs`` is the ARR stage: causality inversion, residual forms, FSM),
peak resident memory, and the compile time per cell. ``--velocity-sensors`` puts a flow
detector on every 1-junction, so that there is one ARR per cell. ``--cell-parameters``
gives every cell parameters of its own (``m_<k>``, ``b_<k>``, ``k_s_<k>``: 3N parameters, with
the values of the shared ``m``, ``b``, ``k_s``) instead of the three shared by all cells.

``--compare`` prints instead one table with both chains for each N, compiled one after the
other in the same run (the shared chain first, then the per-cell one, ``--repeats`` times,
best of each): wall time of the whole process, bgc's own time (its stages plus rendering
the outputs, ``total_s`` of ``timings.json``), the ratio per-cell / shared of each, and bgc's
own time per cell of both.

Run: ``.venv/bin/python benchmarks/chain.py [--n 10 50 100 200 500 1000] [--velocity-sensors]
[--cell-parameters | --compare [--repeats 3]]`` (``make bench``). Timings are on demand only;
tests never assert on them. The run writes its record (``--json``, see ``record.py``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from record import Cell, command_line, machine_stamp, save, table

CHILD = r"""
import json, resource, sys, time
from bgc.cli import main
start_cpu = time.process_time(); start = time.perf_counter()
status = main(["compile", sys.argv[1], "-o", sys.argv[2], "-q"])
print(json.dumps({"status": status, "wall_in_process": time.perf_counter() - start,
                  "cpu": time.process_time(), "maxrss_kb": resource.getrusage(
                  resource.RUSAGE_SELF).ru_maxrss}))
"""


def measure(cells: int, workdir: Path, extra: list[str]) -> dict:
    """Compile the chain of ``cells`` cells in a fresh interpreter; return the figures."""
    model = workdir / f"chain_{cells}.yaml"
    text = subprocess.run(
        [sys.executable, "-m", "bgc.cli", "generate", "chain", str(cells), *extra],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    model.write_text(text)
    outdir = workdir / f"out_{cells}"
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(model), str(outdir)],
        check=True,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    timings = json.loads((outdir / "timings.json").read_text())
    figures.update(
        wall=wall,
        stages=timings["stages_s"],
        compile=sum(timings["stages_s"].values()),
        total=timings["total_s"],
    )
    return figures


def compare_row(cells: int, workdir: Path, extra: list[str], repeats: int) -> list[Cell]:
    """Best of ``repeats`` of the shared and the per-cell chain, one after the other."""
    runs: dict[str, list[dict]] = {"shared": [], "cell": []}
    for _ in range(repeats):
        runs["shared"].append(measure(cells, workdir, extra))
        runs["cell"].append(measure(cells, workdir, [*extra, "--cell-parameters"]))
    shared, cell = (
        {key: min(f[key] for f in runs[kind]) for key in ("wall", "total")}
        for kind in ("shared", "cell")
    )
    figures = (
        shared["wall"],
        cell["wall"],
        cell["wall"] / shared["wall"],
        shared["total"],
        cell["total"],
        cell["total"] / shared["total"],
        1000 * shared["total"] / cells,
        1000 * cell["total"] / cells,
    )
    return [cells, f"3 / {3 * cells}", *(round(v, 2) for v in figures)]


def stages_row(cells: int, workdir: Path, extra: list[str]) -> list[Cell]:
    """The figures of one compile of the chain of ``cells`` cells, stage by stage."""
    f = measure(cells, workdir, extra)
    s = f["stages"]
    return [
        cells,
        2 * cells,
        round(f["wall"], 2),
        round(f["cpu"], 2),
        round(f["compile"], 2),
        round(s["load"], 2),
        round(s["causality"], 3),
        round(s["equations"], 2),
        round(s["plant"], 2),
        round(s.get("arrs", 0.0), 2),
        round(f["maxrss_kb"] / 1024),
        round(1000 * f["compile"] / cells, 2),
    ]


COMPARE = [
    "N",
    "parameters shared / per-cell",
    "wall s shared",
    "wall s per-cell",
    "ratio",
    "bgc s shared",
    "bgc s per-cell",
    "ratio",
    "bgc ms/cell shared",
    "bgc ms/cell per-cell",
]
STAGES = [
    "N",
    "states",
    "wall s (process)",
    "CPU s",
    "compile s",
    "load",
    "causality",
    "equations",
    "plant",
    "arrs",
    "peak RSS MB",
    "compile ms/cell",
]


def main(argv: list[str] | None = None) -> int:
    """Print the table and write the record."""
    parser = command_line("chain", __doc__)
    parser.add_argument("--n", type=int, nargs="+", default=[10, 50, 100, 200, 500, 1000])
    parser.add_argument(
        "--velocity-sensors", action="store_true", help="a flow detector on every 1-junction"
    )
    kind = parser.add_mutually_exclusive_group()
    kind.add_argument(
        "--cell-parameters",
        action="store_true",
        help="parameters of its own for every cell (3N parameters)",
    )
    kind.add_argument(
        "--compare",
        action="store_true",
        help="the shared and the per-cell chain side by side, in the same run",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="with --compare: best of this many runs of each chain",
    )
    args = parser.parse_args(argv)
    extra = ["--velocity-sensors"] * args.velocity_sensors
    extra += ["--cell-parameters"] * args.cell_parameters
    stamp = machine_stamp()
    with tempfile.TemporaryDirectory() as tmp:
        if args.compare:
            rows = (compare_row(n, Path(tmp), extra, args.repeats) for n in args.n)
            made = table("compare", COMPARE, rows)
        else:
            made = table("stages", STAGES, (stages_row(n, Path(tmp), extra) for n in args.n))
    save(args, argv, stamp, [made])
    return 0


if __name__ == "__main__":
    sys.exit(main())
