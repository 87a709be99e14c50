"""Time of the example's fault scenarios end to end: simulate, detect, evaluate; plots apart.

For each scenario of ``models/single_link_manipulator.yaml`` (five, 10 s at dt = 1e-4 s:
100,001 samples each), the seconds of the plant's integration (both passes: the loose one
that sets each state's tolerance and the one at rtol 1e-8), of the generated Python
detectors (the ARRs, the streaming detector's observer, EARRs and sliding IEARRs, J_L of
every residual), of building the generated C (engine ``c``: render, compile, load) and of the
rest (noise, thresholds, evaluation), measured inside one :func:`bgc.simulation.study.study`
call; then the whole study, and the figures and files
(:func:`bgc.simulation.output.study_files`) timed apart. One row per detector engine: the
generated Python module's ``Detector.run`` or the generated C's ``detector_run``, the
engines interleaved in each repeat. The model is compiled once before (not timed).

Run: ``.venv/bin/python benchmarks/scenarios.py [--repeat 1] [--engine python --engine c]
[--no-files]``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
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


def _measure(compiled, engine: str, files: bool) -> tuple[dict[str, float], study.Study, int]:
    """One study with ``engine``: the seconds of each part, the study and its files' count."""
    spent: dict[str, float] = {}
    originals = {
        name: _timed(study, name, spent) for name in ("simulate_plant", "residuals", "generated_c")
    }
    began = time.perf_counter()
    result = study.study(compiled, engine=engine)
    whole = time.perf_counter() - began
    for name, original in originals.items():
        setattr(study, name, original)
    written, count = float("nan"), 0
    if files:
        began = time.perf_counter()
        count = len(study_files(result, "npz", plots=True))
        written = time.perf_counter() - began
    return {**spent, "study": whole, "files": written}, result, count


def main(argv: list[str] | None = None) -> int:
    parser = command_line("scenarios", __doc__)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument(
        "--engine",
        action="append",
        choices=study.ENGINES,
        help="the detector engine (repeatable; default python and c, interleaved)",
    )
    parser.add_argument("--no-files", action="store_true", help="do not time the files and figures")
    args = parser.parse_args(argv)
    engines, files = args.engine or ["python", "c"], not args.no_files
    stamp = machine_stamp("numpy", "scipy", "matplotlib")
    compiled = run(MODEL, until=("arrs", "observer", "ir"))
    best: dict[str, dict[str, float]] = {engine: {} for engine in engines}
    ran: dict[str, tuple[study.Study, int]] = {}
    for _ in range(args.repeat):
        for engine in engines:  # interleaved, so that the load weighs on each alike
            spent, result, count = _measure(compiled, engine, files)
            best[engine] = {k: min(v, best[engine].get(k, float("inf"))) for k, v in spent.items()}
            ran[engine] = (result, count)

    def rows() -> Iterator[list[Cell]]:
        for engine in engines:
            b, (result, count) = best[engine], ran[engine]
            build = b.get("generated_c", 0.0)
            yield [
                result.engine,
                len(result.results),
                sum(r.scenario.samples + 1 for r in result.results),
                significant(b["simulate_plant"]),
                significant(b["residuals"]),
                significant(build) if build else "-",
                significant(b["study"] - b["simulate_plant"] - b["residuals"] - build),
                significant(b["study"]),
                *([significant(b["files"]), count] if files else []),
            ]

    columns = [
        "engine",
        "scenarios",
        "samples",
        "plant s",
        "detectors s",
        "C build s",
        "rest s",
        "study s",
        *(["files and figures s", "files"] if files else []),
    ]
    save(args, argv, stamp, [table("study", columns, list(rows()))])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
