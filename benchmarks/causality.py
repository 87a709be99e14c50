"""Time of causality assignment on the chains of N cells, against the greedy SCAP of main.

Cases, for each N:

- ``chain``: ``chain_model_text(N)``, ``assign_causality(model, storage)`` for both
  storage preferences (integral: the state equations);
- ``sensors``: ``chain_model_text(N, velocity_sensors=True)`` dualised as the ARR stage
  does (every flow detector a source of its measurement, all of them optional), for both
  preferences (derivative: the ARR pass);
- ``twins`` (new only takes its slow path here): the chain with a second inertia on every
  mass junction, rigidly coupled to the first, so that half the inertias are in derivative
  causality because of a choice, not of the sources: the fast path does not apply and the
  search (one weighted matching on the whole chain) runs.

The old algorithm is ``bondgraph/causality.py`` of the ``main`` branch (``git show``),
loaded as a temporary module (not kept). Each figure is the best of ``--repeat`` runs of
``assign_causality`` alone (the model is loaded once). Printed: N, seconds and microseconds
per cell (new and old) and their ratio.

Run: ``.venv/bin/python benchmarks/causality.py [--n 100 200 500 1000 2000] [--repeat 3]``.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

from record import Cell, best_of, command_line, machine_stamp, save, table

from bgc.bondgraph.arr import dualise
from bgc.bondgraph.causality import DERIVATIVE, INTEGRAL, assign_causality
from bgc.bondgraph.generators import chain_model_text
from bgc.bondgraph.loader import load_model_text
from bgc.bondgraph.model import Model

ROOT = Path(__file__).resolve().parent.parent


def main_causality(workdir: Path) -> ModuleType | None:
    """The causality module of the ``main`` branch, loaded from a temporary file."""
    shown = subprocess.run(
        ["git", "show", "main:bondgraph/causality.py"], cwd=ROOT, capture_output=True, text=True
    )
    if shown.returncode != 0:
        return None
    path = workdir / "main_causality.py"
    path.write_text(shown.stdout)
    spec = importlib.util.spec_from_file_location("bgc.bondgraph._main_causality", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def twins_text(cells: int) -> str:
    """The chain with a second inertia ``K_<k>`` on every mass junction ``j<k>``."""
    text = chain_model_text(cells)
    for k in range(1, cells + 1):
        text = text.replace(
            f"  I_{k}: {{type: I, inertance: m}}\n",
            f"  I_{k}: {{type: I, inertance: m}}\n  K_{k}: {{type: I, inertance: m}}\n",
        )
    return text + "".join(f"  - j{k} -> K_{k}\n" for k in range(1, cells + 1))


def cases(cells: int) -> list[tuple[str, str, Model, frozenset[str]]]:
    """(kind, storage preference, model, optional sources) for one N."""
    chain = load_model_text(chain_model_text(cells))
    sensors = load_model_text(chain_model_text(cells, velocity_sensors=True))
    dual = dualise(sensors)
    detectors = frozenset(d.id for d in sensors.detectors)
    twins = load_model_text(twins_text(cells))
    return [
        (kind, storage, model, optional)
        for kind, model, optional in (
            ("chain", chain, frozenset()),
            ("sensors", dual, detectors),
            ("twins", twins, frozenset()),
        )
        for storage in (INTEGRAL, DERIVATIVE)
    ]


def main(argv: list[str] | None = None) -> int:
    """Print the table and write the record."""
    parser = command_line("causality", __doc__)
    parser.add_argument("--n", type=int, nargs="+", default=[100, 200, 500, 1000, 2000])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    stamp = machine_stamp()
    columns = ["case", "storage", "N", "new s", "new µs/cell", "old s", "old µs/cell", "new/old"]
    with tempfile.TemporaryDirectory() as workdir:
        old = main_causality(Path(workdir))

        def row(cells: int, kind: str, storage: str, model: Model, optional) -> list[Cell]:
            def timed(function) -> float:
                return best_of(
                    lambda: function(model, storage=storage, optional=optional), args.repeat
                )

            new = timed(assign_causality)
            row: list[Cell] = [kind, storage, cells, round(new, 4), round(1e6 * new / cells, 1)]
            if old is None:
                return [*row, None, None, None]
            was = timed(old.assign_causality)
            return [*row, round(was, 4), round(1e6 * was / cells, 1), round(new / was, 2)]

        rows = (row(cells, *case) for cells in args.n for case in cases(cells))
        save(args, argv, stamp, [table("assign", columns, rows)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
