"""Time of the example's fault scenarios end to end: simulate, detect, evaluate; plots apart.

For each scenario of ``models/single_link_manipulator.yaml`` (five, 10 s at dt = 1e-4 s:
100,001 samples each), the seconds of the plant's integration (both passes: the loose one
that sets each state's tolerance and the one at rtol 1e-8), of the generated Python
detectors (the ARRs, the streaming Detector's observer, EARRs and sliding IEARRs, J_L of
every residual) and of the rest (noise, thresholds, evaluation), measured inside one
:func:`bgc.simulation.study.study` call; then the whole study, and the figures and files
(:func:`bgc.simulation.output.study_files`) timed apart. The model is compiled once before
(not timed).

Run: ``.venv/bin/python benchmarks/scenarios.py [--repeat 1]``.
"""

from __future__ import annotations

import time
from pathlib import Path

from record import Cell, command_line, machine_stamp, save, significant, table

from bgc.pipeline import run
from bgc.simulation import study
from bgc.simulation.output import study_files

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "single_link_manipulator.yaml"


def _timed(module, name: str, spent: dict[str, float]):
    """Wrap ``module.name`` to add its wall time to ``spent[name]``."""
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        began = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - began

    setattr(module, name, wrapper)
    return original


def main(argv: list[str] | None = None) -> int:
    parser = command_line("scenarios", __doc__)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args(argv)
    stamp = machine_stamp("numpy", "scipy", "matplotlib")
    compiled = run(MODEL, until=("arrs", "observer", "ir"))
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        spent: dict[str, float] = {}
        originals = {
            "simulate_plant": _timed(study, "simulate_plant", spent),
            "residuals": _timed(study, "residuals", spent),
        }
        began = time.perf_counter()
        result = study.study(compiled)
        whole = time.perf_counter() - began
        for name, original in originals.items():
            setattr(study, name, original)
        began = time.perf_counter()
        files = study_files(result, "npz", plots=True)
        written = time.perf_counter() - began
        spent = {**spent, "study": whole, "files": written}
        best = {k: min(v, best.get(k, float("inf"))) for k, v in spent.items()}
    rows: list[list[Cell]] = [
        [
            len(result.results),
            sum(r.scenario.samples + 1 for r in result.results),
            significant(best["simulate_plant"]),
            significant(best["residuals"]),
            significant(best["study"] - best["simulate_plant"] - best["residuals"]),
            significant(best["study"]),
            significant(best["files"]),
            len(files),
        ]
    ]
    columns = [
        "scenarios",
        "samples",
        "plant s",
        "detectors s",
        "rest s",
        "study s",
        "files and figures s",
        "files",
    ]
    save(args, argv, stamp, [table("study", columns, rows)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
