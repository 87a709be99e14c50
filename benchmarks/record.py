"""The benchmarks' record: JSON results with a machine stamp, and the tables made from them.

Every benchmark that keeps a record writes one JSON document (format ``bgc-bench/1``)::

    {"format": "bgc-bench/1", "benchmark": "peers", "command": "make bench-peers",
     "machine": {...}, "tables": [{"id": "cpu", "columns": [...], "rows": [[...], ...]}],
     "notes": ["...", ...]}

laid out by :func:`dumps` (a line for each field, table row and note). A benchmark takes
its options from a :func:`command_line` parser, prints each :func:`table` as it measures
it (timing with :func:`best_of`) and writes the record with :func:`save`. ``machine`` is
the stamp of :func:`machine_stamp` (CPU model, cores, memory, OS, Python, numpy and its
BLAS, load average before and after the run, date, git commit); a record transcribed from an
older write-up has the fields that write-up gave and ``"source"``. A cell is a number, a
string or ``null`` (printed ``-``).

The committed records are ``benchmarks/results/*.json``. ``docs/performance.md`` holds, for
each table it shows, a block ::

    <!-- bench: peers.json cpu -->
    ... generated: the table and its "Measured ..." line ...
    <!-- /bench -->

Run ``.venv/bin/python benchmarks/record.py`` to regenerate those blocks from the records,
``--check`` to only compare (exit 1 if a block differs; ``tests/test_performance_doc.py``
runs the same check). The prose around the blocks is written by hand and explains the
tables; the numbers live in the records.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS = HERE / "results"
DOC = REPO / "docs" / "performance.md"
FORMAT = "bgc-bench/1"
BLOCK = re.compile(
    r"^<!-- bench: (?P<file>[\w.-]+\.json) (?P<table>[\w-]+) -->\n(?P<body>.*?)^<!-- /bench -->$",
    re.MULTILINE | re.DOTALL,
)

Cell = float | int | str | None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str | None:
    """HEAD's hash, with ``+dirty`` if a tracked file differs from it."""
    try:
        done = subprocess.run(
            ["git", "describe", "--always", "--abbrev=40", "--exclude=*", "--dirty=+dirty"],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
    except OSError:
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _blas() -> list[dict[str, Any]]:
    try:
        import numpy  # noqa: F401  (loads the BLAS that threadpoolctl reports)
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    return [
        {key: pool.get(key) for key in ("internal_api", "version", "architecture", "num_threads")}
        for pool in threadpool_info()
        if pool.get("user_api") == "blas"
    ]


def machine_stamp(*packages: str, **versions: str) -> dict[str, Any]:
    """Describe the machine and the software a benchmark runs on, now.

    Parameters
    ----------
    *packages : str
        Distributions whose installed versions to record (e.g. ``"picos"``).
    **versions : str
        Further versions to record as given (e.g. ``cc="cc (Debian 12.2.0) 12.2.0"``).

    Returns
    -------
    dict
        ``date`` (UTC, ISO 8601), ``cpu``, ``cores``, ``memory_gib``, ``os``, ``python``,
        ``numpy``, ``blas`` (threadpoolctl's BLAS pools), ``load_average`` (1, 5, 15
        minutes), ``commit`` (``+dirty`` if the work tree differs) and ``versions``.

    Examples
    --------
    >>> stamp = machine_stamp("sympy")
    >>> sorted(stamp)[:4], list(stamp["versions"])
    (['blas', 'commit', 'cores', 'cpu'], ['sympy'])
    """
    return {
        "date": datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat(),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_gib": round(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**30, 1),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": metadata.version("numpy"),
        "blas": _blas(),
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "commit": _git_commit(),
        "versions": {**{name: metadata.version(name) for name in packages}, **versions},
    }


def dumps(record: Mapping[str, Any]) -> str:
    """``record`` as JSON with a line for each field, table row and note.

    Examples
    --------
    >>> print(dumps({"benchmark": "x", "tables": [{"id": "t", "rows": [[1, None]]}]}), end="")
    {"benchmark": "x",
     "tables": [
      {"id": "t", "rows": [
       [1, null]]}]}
    """

    def js(value: Any) -> str:
        return json.dumps(value, ensure_ascii=False)

    def table(t: Mapping[str, Any]) -> str:
        head = js({k: v for k, v in t.items() if k != "rows"})[1:-1]
        rows = ",\n   ".join(map(js, t["rows"]))
        return "{" + head + (", " if head else "") + f'"rows": [\n   {rows}]}}'

    fields = []
    for key, value in record.items():
        if key == "tables" or (key == "notes" and value):
            items = map(table, value) if key == "tables" else map(js, value)
            fields.append(f"{js(key)}: [\n  " + ",\n  ".join(items) + "]")
        else:
            fields.append(f"{js(key)}: {js(value)}")
    return "{" + ",\n ".join(fields) + "}\n"


def command_line(benchmark: str, doc: str) -> argparse.ArgumentParser:
    """The parser of a benchmark's options, described by ``doc``'s first line, with ``--json``.

    A run writes its record to ``--json`` (default ``build/bench/<benchmark>.json``); to make it
    the one the documentation shows, copy it to ``benchmarks/results/`` and run this module.
    """
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument(
        "--json",
        type=Path,
        default=REPO / "build" / "bench" / f"{benchmark}.json",
        help="where to write the record (JSON with the machine stamp)",
    )
    parser.set_defaults(benchmark=benchmark)
    return parser


def save(
    args: argparse.Namespace,
    argv: Sequence[str] | None,
    machine: Mapping[str, Any],
    tables: Sequence[Mapping[str, Any]],
    notes: Sequence[str] = (),
) -> dict[str, Any]:
    """Write a run's record to ``args.json`` (see the module docstring) and return it.

    Parameters
    ----------
    args : argparse.Namespace
        The options parsed by a :func:`command_line` parser.
    argv : sequence of str or None
        The arguments of the run (``None``: ``sys.argv[1:]``), recorded in its command.
    machine : mapping
        The stamp of :func:`machine_stamp`, taken at the start of the run; the load at the
        end is added (``load_average_end``).
    tables : sequence of mapping
        Each with ``id``, ``columns`` (list of str) and ``rows`` (list of lists of cells).
    notes : sequence of str
        Facts about the run that a table cannot hold (versions of peers, skip reasons).

    Returns
    -------
    dict
        The record as written.
    """
    command = " ".join(
        [f"benchmarks/{args.benchmark}.py", *(sys.argv[1:] if argv is None else argv)]
    )
    record = {
        "format": FORMAT,
        "benchmark": args.benchmark,
        "command": command,
        "machine": {**machine, "load_average_end": [round(v, 2) for v in os.getloadavg()]},
        "tables": list(tables),
        "notes": list(notes),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(dumps(record), encoding="utf-8")
    print(f"record: {args.json}")
    return record


def table(name: str, columns: Sequence[str], rows: Iterable[Sequence[Cell]]) -> dict[str, Any]:
    """Print a table as its rows are measured (each flushed, for long runs) and return it.

    Parameters
    ----------
    name : str
        The table's id in the record.
    columns : sequence of str
        Its header.
    rows : iterable of sequences of cells
        Its rows, each printed when it comes (a generator measures them one by one).

    Returns
    -------
    dict
        ``id`` (``name``), ``columns`` and ``rows``, as a record keeps a table.
    """
    print("\n".join(markdown_table(columns, [])), flush=True)
    kept = []
    for row in rows:
        print(markdown_table(columns, [row])[-1], flush=True)
        kept.append(list(row))
    return {"id": name, "columns": list(columns), "rows": kept}


def best_of(function: Callable[[], Any], repeats: int) -> float:
    """The shortest of ``repeats`` wall times of ``function()``, in seconds."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def significant(value: float, digits: int = 3) -> float:
    """``value`` rounded to ``digits`` significant digits, as a record keeps a measurement.

    Examples
    --------
    >>> significant(0.0123456), significant(123456.0), significant(2.0 / 3.0, 4)
    (0.0123, 123000.0, 0.6667)
    """
    return float(f"{value:.{digits}g}")


def format_cell(value: Cell) -> str:
    """Print one cell: ``-`` for null, integers as they are, floats to 6 significant digits.

    Examples
    --------
    >>> [format_cell(v) for v in (None, 3, 0.319484, 5.26e9, 1.5e-5, "ok")]
    ['-', '3', '0.319484', '5.26e9', '1.5e-5', 'ok']
    """
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = f"{value:.6g}"
        return re.sub(r"e([+-])0*(\d)", lambda m: "e" + m[1].replace("+", "") + m[2], text)
    return str(value)


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[Cell]]) -> list[str]:
    """Lay out a markdown table (no padding: the documents' tables are written so)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        if len(row) != len(columns):
            raise ValueError(f"a row has {len(row)} cells, the table {len(columns)} columns")
        lines.append("| " + " | ".join(format_cell(cell) for cell in row) + " |")
    return lines


def _loads(values: Any) -> str | None:
    if not values:
        return None
    if isinstance(values, str):
        return values
    return "/".join(format_cell(float(v)) for v in values)


def caption(record: Mapping[str, Any]) -> str:
    """The line under a table: command, date, machine, software and load of its record."""
    m = record.get("machine", {})
    machine = ", ".join(
        part
        for part in (
            m.get("cpu"),
            f"{m['cores']} cores" if m.get("cores") else None,
            f"{format_cell(m['memory_gib'])} GiB" if m.get("memory_gib") else None,
            m.get("os"),
        )
        if part
    )
    software = [f"Python {m['python']}"] if m.get("python") else []
    if m.get("numpy"):
        blas = m.get("blas") or []
        names = ", ".join(
            f"{b.get('internal_api')} {b.get('version')} ({b.get('num_threads')} threads)"
            for b in blas
        )
        software.append(f"numpy {m['numpy']}" + (f" with {names}" if names else ""))
    software += [f"{name} {version}" for name, version in (m.get("versions") or {}).items()]
    load = _loads(m.get("load_average"))
    load_end = _loads(m.get("load_average_end"))
    parts = [f"Measured {m['date']}" if m.get("date") else "Measured"]
    if machine:
        parts.append(f"on {machine}")
    if software:
        parts.append("; " + ", ".join(software))
    if load:
        parts.append(f"; load average {load}" + (f" (end: {load_end})" if load_end else ""))
    if m.get("commit"):
        commit = str(m["commit"])
        parts.append(
            f"; commit {commit[:12]}" + (" with changes" if commit.endswith("+dirty") else "")
        )
    if m.get("source"):
        parts.append(f"; {m['source']}")
    text = " ".join(parts[:2]) + "".join(parts[2:])
    return f"*{text}. Command: `{record.get('command', '?')}`.*"


def render_block(record: Mapping[str, Any], table_id: str) -> str:
    """The generated text of one ``<!-- bench: FILE TABLE -->`` block.

    The table, the caption of :func:`caption` and, under the record's first table, its notes
    as a list.
    """
    tables = {table["id"]: table for table in record.get("tables", [])}
    if table_id not in tables:
        raise KeyError(f"{record.get('benchmark')}: no table {table_id!r} (has {sorted(tables)})")
    table = tables[table_id]
    lines = [*markdown_table(table["columns"], table["rows"]), "", caption(record)]
    notes = record.get("notes") or []
    if notes and table_id == record["tables"][0]["id"]:
        lines += ["", *(f"- {note}" for note in notes)]
    return "\n".join(lines) + "\n"


def load_record(path: Path) -> dict[str, Any]:
    """Read one record and check its format."""
    record = json.loads(path.read_text(encoding="utf-8"))
    if record.get("format") != FORMAT:
        raise ValueError(f"{path}: format {record.get('format')!r}, expected {FORMAT!r}")
    return record


def render_doc(text: str, results: Path = RESULTS) -> str:
    """Return ``text`` with every bench block regenerated from the records in ``results``."""
    cache: dict[str, dict[str, Any]] = {}

    def block(match: re.Match[str]) -> str:
        name = match["file"]
        if name not in cache:
            cache[name] = load_record(results / name)
        head = f"<!-- bench: {name} {match['table']} -->\n"
        return head + render_block(cache[name], match["table"]) + "<!-- /bench -->"

    return BLOCK.sub(block, text)


def main(argv: list[str] | None = None) -> int:
    """Regenerate (or, with ``--check``, compare) the tables of docs/performance.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if stale")
    parser.add_argument("--doc", type=Path, default=DOC)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    text = args.doc.read_text(encoding="utf-8")
    new = render_doc(text, args.results)
    if args.check:
        if new != text:
            print(f"{args.doc}: tables differ from {args.results}; run benchmarks/record.py")
            return 1
        return 0
    if new != text:
        args.doc.write_text(new, encoding="utf-8")
        print(f"{args.doc}: tables regenerated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
