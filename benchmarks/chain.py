"""Compile time and peak memory of bgc for the chain of N cells.

Each N runs in a fresh interpreter (``bgc compile`` on the YAML of
``bgc generate chain N``), so peak memory is that process's own. Printed per N:
wall time of the whole process (interpreter start and imports included), CPU
time, bgc's own compile time (the sum of its stages, from ``timings.json``), the
time per stage (``arrs`` is the ARR stage: causality inversion, residual forms, FSM),
peak resident memory, and the compile time per cell. ``--velocity-sensors`` puts a flow
detector on every 1-junction, so that there is one ARR per cell.

Run: ``.venv/bin/python benchmarks/chain.py [--n 10 50 100 200 500 1000]``
(``make bench``). Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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
    text = subprocess.run([sys.executable, "-m", "bgc.cli", "generate", "chain", str(cells),
                           *extra], check=True, capture_output=True, text=True).stdout
    model.write_text(text)
    outdir = workdir / f"out_{cells}"
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", CHILD, str(model), str(outdir)],
                          check=True, capture_output=True, text=True)
    wall = time.perf_counter() - start
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    timings = json.loads((outdir / "timings.json").read_text())
    figures.update(wall=wall, stages=timings["stages_s"],
                   compile=sum(timings["stages_s"].values()))
    return figures


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown cpu"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[10, 50, 100, 200, 500, 1000])
    parser.add_argument("--velocity-sensors", action="store_true",
                        help="a flow detector on every 1-junction")
    args = parser.parse_args()
    extra = ["--velocity-sensors"] if args.velocity_sensors else []
    print(f"bgc chain benchmark: Python {platform.python_version()}, {platform.machine()}, "
          f"{_cpu()}, {os.cpu_count()} cores")
    print()
    print("| N | states | wall s (process) | CPU s | compile s | load | causality | equations "
          "| plant | arrs | peak RSS MB | compile ms/cell |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for cells in args.n:
            f = measure(cells, Path(tmp), extra)
            s = f["stages"]
            print(f"| {cells} | {2 * cells} | {f['wall']:.2f} | {f['cpu']:.2f} | "
                  f"{f['compile']:.2f} | {s['load']:.2f} | {s['causality']:.3f} | "
                  f"{s['equations']:.2f} | {s['plant']:.2f} | {s.get('arrs', 0.0):.2f} | "
                  f"{f['maxrss_kb'] / 1024:.0f} | "
                  f"{1000 * f['compile'] / cells:.2f} |", flush=True)


if __name__ == "__main__":
    main()
