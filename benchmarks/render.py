"""Where ``bgc compile`` spends its time after the stages: rendering the outputs.

For the chain of N cells (``bgc generate chain N``, optionally with a velocity sensor on
every 1-junction and with parameters of its own for every cell), compiles the model
in-process and times, best of ``--repeats``: the model digest, the generated-code IR
(``sympy.cse`` per function), the Python module text, the C header and source, the JSON and
the Markdown report.

Run: ``.venv/bin/python benchmarks/render.py [--n 200 1000] [--velocity-sensors]
[--cell-parameters] [--repeats 3]``. Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from record import best_of, command_line, machine_stamp, save, table

from bgc.bondgraph.generators import chain_model_text
from bgc.codegen.c_module import c_files
from bgc.codegen.ir import model_digest, residual_kernels
from bgc.codegen.json_report import compiled_json
from bgc.codegen.markdown import compiled_markdown
from bgc.codegen.python_module import python_module
from bgc.pipeline import certified, run


def timings(
    cells: int, velocity_sensors: bool, repeats: int, cell_parameters: bool = False
) -> list[float]:
    """Seconds of each rendering step for the chain of ``cells`` cells (see the docstring)."""
    with tempfile.TemporaryDirectory() as scratch:
        model = Path(scratch) / f"chain_{cells}.yaml"
        model.write_text(
            chain_model_text(cells, velocity_sensors, cell_parameters), encoding="utf-8"
        )
        compiled = run(model)
    plant, diagnosis = compiled.plant, compiled.diagnosis
    gain = certified(compiled)
    ir = residual_kernels(plant, diagnosis, gain)
    steps: list[Callable[[], Any]] = [
        lambda: model_digest(plant),
        lambda: residual_kernels(plant, diagnosis, gain),
        lambda: python_module(ir),
        lambda: c_files(ir),
        lambda: compiled_json(plant, diagnosis, compiled.diagnosis_error, compiled.observer),
        lambda: compiled_markdown(plant, diagnosis, compiled.diagnosis_error, compiled.observer),
    ]
    return [best_of(step, repeats) for step in steps]


def main(argv: list[str] | None = None) -> int:
    """Print the table of the rendering steps and write the record."""
    parser = command_line("render", __doc__)
    parser.add_argument("--n", type=int, nargs="+", default=[200, 1000])
    parser.add_argument("--velocity-sensors", action="store_true")
    parser.add_argument(
        "--cell-parameters",
        action="store_true",
        help="parameters of its own for every cell (3N parameters)",
    )
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    stamp = machine_stamp()
    columns = ["N", "digest", "IR (cse)", "Python module", "C files", "JSON", "Markdown"]
    rows = (
        [
            n,
            *(
                round(v, 3)
                for v in timings(n, args.velocity_sensors, args.repeats, args.cell_parameters)
            ),
        ]
        for n in args.n
    )
    save(args, argv, stamp, [table("steps", columns, rows)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
