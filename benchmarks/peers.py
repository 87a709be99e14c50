"""Time bgc against open-source PyPI bond-graph packages on a chain of N cells.

peers_README
============

What is measured
----------------
Every tool derives the state equations of the same mechanical chain of ``N``
identical cells (default ``N = 5, 20, 50``)::

    Se(F) -> 1:j1 ; j_k -> I_k (m), j_k -> R_k (b), j_k -> 0:c_k, c_k -> C_k (1/k_s),
    c_k -> j_{k+1} for k < N ; c_N ends at C_N (spring to a wall)

All storage is in integral causality, so there are ``2N`` states (``p_k`` of
each I, ``q_k`` of each C).

* **bgc** -- the model is written as bgc YAML (``bgc: 1`` format) and compiled
  with ``.venv/bin/bgc compile MODEL.yaml -o OUTDIR -q``.  A run counts as a
  success only if it exits 0 *and* writes at least one file into ``OUTDIR``.
  Its CPU time is the ``RUSAGE_CHILDREN`` delta around the subprocess (whole
  process: interpreter start-up, imports, parsing, derivation, code
  generation); its wall time is measured too.  The second table also shows
  ``total_s`` from the ``timings.json`` bgc writes (its own in-process timer,
  start-up and imports excluded), or ``-`` if there is none.
* **bondgraph** (PyPI ``bondgraph``) -- ``BondGraph.get_state_equations()``.
  Symbolic ``m``, ``b``, ``F`` and compliance ``1/k_s`` (a SymPy expression).
* **BondGraphTools** (PyPI ``BondGraphTools``) -- ``model.constitutive_relations``
  (implicit ODEs ``dx_i + ... = 0`` in the states ``x_i`` and the control
  ``u_0`` = effort of the ``Se``).  Its parameters must be numbers or single
  symbols (an expression such as ``1/k_s`` is rejected or turned into a
  control variable), so it gets symbolic ``m``, ``b`` and a compliance symbol
  ``c`` standing for ``1/k_s``.  Works with SymPy 1.14 for these calls; no pin
  is needed.
* **pybondgraph** (PyPI ``pyBondGraph``, requires Python >= 3.13) --
  ``BondGraph.get_solution_equations()`` (SCAP causality, then ``sympy.solve``
  of all element and junction equations).  Element values are symbol *names*,
  so it gets ``m``, ``b``, ``F`` and a compliance symbol ``c`` = ``1/k_s``.
  The interpreter is looked up as ``python3.13`` on ``PATH``,
  ``/usr/bin/python3.13`` or ``~/.pyenv/versions/3.13*/bin/python3.13``; if
  none exists the column reads ``skipped: needs Python 3.13``.

Each peer lives in its own virtual environment under ``benchmarks/.peers/<peer>/``
(created on first use, reused afterwards; git-ignored).  Each (peer, N) is one
child process ``<venv>/bin/python <script> N`` killed after ``--timeout``
seconds (default 200).  The child reports

* **CPU s** -- its own ``RUSAGE_SELF`` user+system time taken right after the
  derivation returns (whole process: start-up, imports, model building and
  derivation; comparable to the bgc number), and
* **derive s** -- ``time.process_time()`` around model building plus
  derivation only (imports excluded).

After the clock is read, the child checks its result: it evaluates the
derived right-hand sides at a fixed point (``m = 1``, ``b = 0.5``,
``k_s = 2``, ``F = 1.5``, fixed ``p_k``, ``q_k``) and compares them with the
hand-derived chain equations ``dp_k = k_s q_{k-1} - b p_k/m - k_s q_k``
(``k_s q_0 := F``), ``dq_k = p_k/m - p_{k+1}/m`` (``p_{N+1} := 0``).  A
mismatch is flagged as ``WRONG`` in the table.  A failure or timeout is a
table cell, never a crash; after a timeout the larger N of that peer are
skipped.

Usage
-----
::

    python3 benchmarks/peers.py                        # N = 5 20 50, all peers
    python3 benchmarks/peers.py --n 5 20 --timeout 60 --peers bondgraph

Runs take several minutes on two cores (the slow peers dominate).  Delete
``benchmarks/.peers/<peer>`` to rebuild a venv from scratch.

Measured
--------
Two cores, host Python 3.11.7; bondgraph 0.2.0 and BondGraphTools 0.4.6 on
Python 3.11.7, pyBondGraph 0.4.1 on Python 3.13.0 (pyenv); SymPy 1.14.0 in
every venv, no pins needed.  Whole-process CPU seconds:

====  =====  =========  ==============  ===========
N     bgc    bondgraph  BondGraphTools  pybondgraph
====  =====  =========  ==============  ===========
5     1.04   0.44       4.24            1.76
20    1.23   1.28       27.2            7.56
50    1.30   65.1       159.1           70.3
====  =====  =========  ==============  ===========

All three peers give the right equations for every N.  bgc's number is mostly
interpreter start-up and imports (its own ``total_s`` is 0.29 s at N = 50),
which is why bondgraph beats it at N = 5.  BondGraphTools at N = 50 uses about
160 of its 200 s timeout, so on a slower machine that cell may read
``timeout``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from bgc.bondgraph.generators import chain_model_text

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
PEERS_DIR = HERE / ".peers"
BGC = REPO / ".venv" / "bin" / "bgc"
MARKER = "@@peers-result "

CHILD_HELPERS = r'''
import json
import resource
import sys
import time

PARAMS = {"m": 1.0, "b": 0.5, "k_s": 2.0, "c": 0.5}



def _numeric(expr, values):
    """Evaluate a SymPy expression by substituting its symbols by name."""
    return float(expr.subs({s: values[s.name] for s in expr.free_symbols}))


def _point(n):
    point = {"F": 1.5}
    for k in range(1, n + 1):
        point[f"p_{k}"] = 0.1 * k
        point[f"q_{k}"] = 0.3 - 0.07 * k
    return point


def _reference(n, pt):
    m, b, ks = PARAMS["m"], PARAMS["b"], PARAMS["k_s"]
    out = {}
    for k in range(1, n + 1):
        e_in = pt["F"] if k == 1 else ks * pt[f"q_{k - 1}"]
        p_next = pt[f"p_{k + 1}"] if k < n else 0.0
        out[f"p_{k}"] = e_in - b * pt[f"p_{k}"] / m - ks * pt[f"q_{k}"]
        out[f"q_{k}"] = pt[f"p_{k}"] / m - p_next / m
    return out
'''

CHILD_MAIN = r"""

def _main():
    n = int(sys.argv[1])
    t0 = time.process_time()
    result = derive(n)
    derive_cpu = time.process_time() - t0
    usage = resource.getrusage(resource.RUSAGE_SELF)
    point = _point(n)
    values = evaluate(result, n, {**PARAMS, **point})
    ref = _reference(n, point)
    if set(values) == set(ref):
        error = max(abs(values[k] - ref[k]) for k in ref)
    else:
        error = float("inf")
    report = {
        "cpu": usage.ru_utime + usage.ru_stime,
        "derive": derive_cpu,
        "states": len(values),
        "error": error,
    }
    print(MARKER + json.dumps(report), flush=True)


_main()
"""

BONDGRAPH_CODE = r"""
from sympy import Symbol

from bondgraph.core import Bond, BondGraph
from bondgraph.elements import Element_C, Element_I, Element_R, Source_effort
from bondgraph.junctions import JunctionEqualEffort, JunctionEqualFlow


def derive(n):
    m, b, k_s = Symbol("m"), Symbol("b"), Symbol("k_s")
    graph = BondGraph()
    j = JunctionEqualFlow("j1")
    graph.add(Bond(Source_effort("src", Symbol("F")), j))
    for k in range(1, n + 1):
        graph.add(Bond(j, Element_I(f"I_{k}", m, Symbol(f"p_{k}"))))
        graph.add(Bond(j, Element_R(f"R_{k}", b)))
        c = JunctionEqualEffort(f"c{k}")
        graph.add(Bond(j, c))
        graph.add(Bond(c, Element_C(f"C_{k}", 1 / k_s, Symbol(f"q_{k}"))))
        if k < n:
            j = JunctionEqualFlow(f"j{k + 1}")
            graph.add(Bond(c, j))
    return graph.get_state_equations()


def evaluate(equations, n, values):
    return {str(var): _numeric(rhs, values) for var, rhs in equations.items()}
"""

BONDGRAPHTOOLS_CODE = r"""
import sympy as sp

import BondGraphTools as bgt


def derive(n):
    m, b, c = sp.Symbol("m"), sp.Symbol("b"), sp.Symbol("c")
    model = bgt.new(name="chain")
    src = bgt.new("Se", name="src")
    j = bgt.new("1", name="j1")
    bgt.add(model, src, j)
    bgt.connect(src, j)
    for k in range(1, n + 1):
        inertia = bgt.new("I", name=f"I_{k}", value=m)
        resistor = bgt.new("R", name=f"R_{k}", value=b)
        zero = bgt.new("0", name=f"c{k}")
        spring = bgt.new("C", name=f"C_{k}", value=c)
        bgt.add(model, inertia, resistor, zero, spring)
        bgt.connect(j, inertia)
        bgt.connect(j, resistor)
        bgt.connect(j, zero)
        bgt.connect(zero, spring)
        if k < n:
            j = bgt.new("1", name=f"j{k + 1}")
            bgt.add(model, j)
            bgt.connect(zero, j)
    return model, model.constitutive_relations


def evaluate(result, n, values):
    model, relations = result
    values = dict(values)
    rate_of = {}
    for x, (component, var) in model.state_vars.items():
        name = f"{var[0]}_{component.name.split('_')[1]}"
        values[x] = values[name]
        rate_of[f"d{x}"] = name
    for u in model.control_vars:
        values[u] = values["F"]
    out = {}
    for rel in relations:
        (dx,) = [s for s in rel.free_symbols if s.name in rate_of]
        rel = sp.expand(rel.subs({s: values[s.name] for s in rel.free_symbols if s != dx}))
        coeff = rel.coeff(dx)
        out[rate_of[dx.name]] = float(-(rel - coeff * dx) / coeff)
    return out
"""

PYBONDGRAPH_CODE = r"""
import sympy as sp

from pyBondGraph import (
    BondGraph,
    Capacitor,
    Inductor,
    OneJunction,
    Resistor,
    SourceEffort,
    ZeroJunction,
)


def derive(n):
    graph = BondGraph()
    j = OneJunction("j1")
    graph.connect(SourceEffort("src", "F"), j)
    for k in range(1, n + 1):
        graph.connect(j, Inductor(f"I_{k}", "m"))
        graph.connect(j, Resistor(f"R_{k}", "b"))
        c = ZeroJunction(f"c{k}")
        graph.connect(j, c)
        graph.connect(c, Capacitor(f"C_{k}", "c"))
        if k < n:
            j = OneJunction(f"j{k + 1}")
            graph.connect(c, j)
    return graph, graph.get_solution_equations()


def evaluate(result, n, values):
    graph, solution = result
    values = dict(values)
    for k in range(1, n + 1):
        values[f"p_I_{k}"] = values[f"p_{k}"]
        values[f"q_C_{k}"] = values[f"q_{k}"]
    out = {}
    for var in graph.state_vars:
        kind, _, k = var.name.split("_")
        out[f"{kind}_{k}"] = _numeric(solution[sp.Derivative(var, "t")], values)
    return out
"""


@dataclass(frozen=True)
class Peer:
    """A PyPI bond-graph package to benchmark.

    Parameters
    ----------
    name : str
        Name used on the command line, in the table and as venv folder.
    distribution : str
        PyPI distribution name (for version look-up).
    module : str
        Top-level import name (to check that the venv is usable).
    requirements : tuple of str
        pip requirement specifiers installed into the venv.
    code : str
        Child-process code defining ``derive(n)`` and ``evaluate(result, n, values)``.
    parameters : str
        How the chain's parameters are given to this package.
    python_min : tuple of int
        Minimum Python version the package requires.
    """

    name: str
    distribution: str
    module: str
    requirements: tuple[str, ...]
    code: str
    parameters: str
    python_min: tuple[int, int] = (3, 11)


PEERS: dict[str, Peer] = {
    peer.name: peer
    for peer in (
        Peer(
            name="bondgraph",
            distribution="bondgraph",
            module="bondgraph",
            requirements=("bondgraph==0.2.0",),
            code=BONDGRAPH_CODE,
            parameters="symbolic m, b, F; compliance 1/k_s",
        ),
        Peer(
            name="BondGraphTools",
            distribution="BondGraphTools",
            module="BondGraphTools",
            requirements=("BondGraphTools==0.4.6",),
            code=BONDGRAPHTOOLS_CODE,
            parameters="symbolic m, b; compliance symbol c (= 1/k_s); F = control u_0",
        ),
        Peer(
            name="pybondgraph",
            distribution="pyBondGraph",
            module="pyBondGraph",
            requirements=("pyBondGraph==0.4.1",),
            code=PYBONDGRAPH_CODE,
            parameters="symbolic m, b, F; compliance symbol c (= 1/k_s)",
            python_min=(3, 13),
        ),
    )
}


@dataclass
class Outcome:
    """Result of one timed subprocess.

    Parameters
    ----------
    returncode : int or None
        Exit status, or ``None`` if the process was killed on timeout.
    stdout, stderr : str
        Captured output.
    cpu : float
        User plus system CPU seconds of the process (``RUSAGE_CHILDREN`` delta).
    wall : float
        Wall-clock seconds.
    """

    returncode: int | None
    stdout: str
    stderr: str
    cpu: float
    wall: float


@dataclass
class Cell:
    """One (tool, N) measurement, or the reason there is none.

    Parameters
    ----------
    cpu : float or None
        Whole-process CPU seconds.
    derive : float or None
        Seconds of the work alone, start-up and imports excluded (peers: CPU
        of building and deriving; bgc: its own ``total_s``).
    wall : float or None
        Wall-clock seconds (bgc only).
    note : str
        Why there is no number, or a flag on the number (e.g. ``WRONG``).
    """

    cpu: float | None = None
    derive: float | None = None
    wall: float | None = None
    note: str = ""


@dataclass
class PeerEnv:
    """A peer's prepared virtual environment.

    Parameters
    ----------
    python : Path or None
        The venv's interpreter, or ``None`` if the peer cannot run.
    skip : str
        Reason the peer cannot run (empty if it can).
    versions : dict of str to str
        Versions of the peer, SymPy and Python inside the venv.
    """

    python: Path | None
    skip: str = ""
    versions: dict[str, str] = field(default_factory=dict)


def run_timed(cmd: list[str], timeout: float, cwd: Path | None = None) -> Outcome:
    """Run a command, killing its process group after ``timeout`` seconds.

    Parameters
    ----------
    cmd : list of str
        Command and arguments.
    timeout : float
        Seconds before the process group is killed.
    cwd : Path, optional
        Working directory.

    Returns
    -------
    Outcome
        Exit status (``None`` on timeout), output, CPU and wall seconds.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.Popen(
        cmd,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
        returncode: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        returncode = None
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Outcome(returncode, stdout, stderr, cpu, wall)


def last_line(text: str) -> str:
    """Return the last non-empty line of ``text``, shortened for a table cell.

    Parameters
    ----------
    text : str
        Process output.

    Returns
    -------
    str
        At most 60 characters, without ``|`` (which would break the table).
    """
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    line = lines[-1] if lines else "no output"
    return line.replace("|", "/")[:60]


def time_bgc(n: int, timeout: float, workdir: Path) -> Cell:
    """Compile the chain of ``n`` cells with bgc and time it.

    Parameters
    ----------
    n : int
        Number of cells.
    timeout : float
        Seconds before bgc is killed.
    workdir : Path
        Scratch directory for the model and the generated code.

    Returns
    -------
    Cell
        CPU and wall seconds, or ``note`` = ``error: ...`` / ``timeout``.
    """
    if not BGC.exists():
        return Cell(note=f"error: {BGC} missing")
    model = workdir / f"chain_{n}.yaml"
    model.write_text(chain_model_text(n))
    outdir = workdir / f"out_{n}"
    shutil.rmtree(outdir, ignore_errors=True)
    outcome = run_timed([str(BGC), "compile", str(model), "-o", str(outdir), "-q"], timeout)
    if outcome.returncode is None:
        return Cell(note=f"timeout (>{timeout:g} s)")
    if outcome.returncode != 0:
        return Cell(note=f"error: exit {outcome.returncode}: {last_line(outcome.stderr)}")
    if not outdir.is_dir() or not any(outdir.iterdir()):
        return Cell(note="error: exit 0 but no output written")
    return Cell(cpu=outcome.cpu, wall=outcome.wall, derive=bgc_own_total(outdir))


def bgc_own_total(outdir: Path) -> float | None:
    """Read bgc's own in-process total time from ``OUTDIR/timings.json``.

    Parameters
    ----------
    outdir : Path
        bgc's output directory.

    Returns
    -------
    float or None
        ``total_s`` (load to generated code, start-up and imports excluded),
        or ``None`` if bgc wrote no such file.
    """
    try:
        total = json.loads((outdir / "timings.json").read_text())["total_s"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return float(total) if isinstance(total, int | float) else None


def find_python(minimum: tuple[int, int]) -> Path | None:
    """Find an interpreter of at least version ``minimum``.

    Parameters
    ----------
    minimum : tuple of int
        ``(major, minor)``.

    Returns
    -------
    Path or None
        The running interpreter if new enough, else ``pythonX.Y`` on ``PATH``,
        in ``/usr/bin`` or under ``~/.pyenv/versions``; ``None`` if none exists.
    """
    if sys.version_info[:2] >= minimum:
        return Path(sys.executable)
    exe = f"python{minimum[0]}.{minimum[1]}"
    candidates = [shutil.which(exe), f"/usr/bin/{exe}"]
    pyenv = Path.home() / ".pyenv" / "versions"
    candidates += [str(p) for p in sorted(pyenv.glob(f"{minimum[0]}.{minimum[1]}*/bin/{exe}"))]
    for candidate in candidates:
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return Path(candidate)
    return None


def prepare_peer(peer: Peer) -> PeerEnv:
    """Create (or reuse) the peer's venv and install the peer into it.

    Parameters
    ----------
    peer : Peer
        The package to prepare.

    Returns
    -------
    PeerEnv
        The venv interpreter and versions, or the reason the peer is skipped.
    """
    venv = PEERS_DIR / peer.name
    python = venv / "bin" / "python"
    if not python.exists():
        base = find_python(peer.python_min)
        if base is None:
            needed = ".".join(map(str, peer.python_min))
            return PeerEnv(None, skip=f"skipped: needs Python {needed}")
        print(f"[peers] creating venv {venv} with {base}", file=sys.stderr)
        made = subprocess.run([str(base), "-m", "venv", str(venv)], capture_output=True, text=True)
        if made.returncode != 0:
            return PeerEnv(None, skip=f"error: venv: {last_line(made.stderr)}")
    probe = subprocess.run([str(python), "-c", f"import {peer.module}"], capture_output=True)
    if probe.returncode != 0:
        print(f"[peers] pip install {' '.join(peer.requirements)}", file=sys.stderr)
        pip = subprocess.run(
            [str(python), "-m", "pip", "install", "-q", *peer.requirements],
            capture_output=True,
            text=True,
        )
        if pip.returncode != 0:
            return PeerEnv(None, skip=f"error: pip install: {last_line(pip.stderr)}")
    query = (
        "import json, platform; from importlib.metadata import version; "
        f"print(json.dumps({{'{peer.distribution}': version('{peer.distribution}'), "
        "'sympy': version('sympy'), 'Python': platform.python_version()}))"
    )
    versions = subprocess.run([str(python), "-c", query], capture_output=True, text=True)
    if versions.returncode != 0:
        return PeerEnv(None, skip=f"error: version query: {last_line(versions.stderr)}")
    return PeerEnv(python, versions=json.loads(versions.stdout))


def child_script(peer: Peer) -> str:
    """Return the source of the child process that times ``peer``.

    Parameters
    ----------
    peer : Peer
        The package to time.

    Returns
    -------
    str
        Helpers, the peer's ``derive``/``evaluate`` code and the driver; run as
        ``python SCRIPT N``, it prints one ``MARKER`` line of JSON.
    """
    return f"MARKER = {MARKER!r}\n" + CHILD_HELPERS + peer.code + CHILD_MAIN


def time_peer(python: Path, script: Path, n: int, timeout: float) -> Cell:
    """Run one peer child process for ``n`` cells.

    Parameters
    ----------
    python : Path
        The peer venv's interpreter.
    script : Path
        The child script (peer code plus driver).
    n : int
        Number of cells.
    timeout : float
        Seconds before the child is killed.

    Returns
    -------
    Cell
        CPU seconds (whole process and derivation only), or the failure.
    """
    outcome = run_timed([str(python), str(script), str(n)], timeout, cwd=script.parent)
    if outcome.returncode is None:
        return Cell(note=f"timeout (>{timeout:g} s)")
    reports = [line for line in outcome.stdout.splitlines() if line.startswith(MARKER)]
    if outcome.returncode != 0 or not reports:
        return Cell(note=f"error: {last_line(outcome.stderr or outcome.stdout)}")
    report = json.loads(reports[-1][len(MARKER) :])
    cell = Cell(cpu=report["cpu"], derive=report["derive"])
    if report["states"] != 2 * n or not report["error"] < 1e-9:
        cell.note = f"WRONG ({report['states']} states, max error {report['error']:.3g})"
    return cell


def fmt_seconds(cell: Cell, value: float | None) -> str:
    """Format a time for the table, or the cell's note if there is none.

    Parameters
    ----------
    cell : Cell
        The measurement.
    value : float or None
        The number to show (one of the cell's times).

    Returns
    -------
    str
        E.g. ``12.34``, ``0.512 WRONG (...)`` or ``timeout (>200 s)``.
    """
    if value is None:
        return cell.note
    text = f"{value:.3g}" if value < 10 else f"{value:.1f}"
    return f"{text} {cell.note}".strip()


def fmt_ratio(peer: Cell, bgc: Cell) -> str:
    """Format the ratio of a peer's CPU time to bgc's.

    Parameters
    ----------
    peer, bgc : Cell
        The two measurements for the same N.

    Returns
    -------
    str
        E.g. ``41.2x``, or ``-`` if either number is missing.
    """
    if peer.cpu is None or bgc.cpu is None or bgc.cpu <= 0 or peer.note:
        return "-"
    ratio = peer.cpu / bgc.cpu
    return f"{ratio:.3g}x" if ratio < 100 else f"{ratio:.0f}x"


def render(
    sizes: list[int],
    bgc: dict[int, Cell],
    peers: list[Peer],
    envs: dict[str, PeerEnv],
    cells: dict[tuple[str, int], Cell],
    timeout: float,
) -> str:
    """Render the results as markdown tables plus version notes.

    Parameters
    ----------
    sizes : list of int
        The N values.
    bgc : dict
        bgc's cell for each N.
    peers : list of Peer
        The peers, in column order.
    envs : dict
        Each peer's prepared venv.
    cells : dict
        Each (peer name, N) cell.
    timeout : float
        The per-run timeout (for the notes).

    Returns
    -------
    str
        The report.
    """
    header = ["N", "bgc CPU s", "bgc wall s"]
    for peer in peers:
        header += [f"{peer.name} CPU s", f"{peer.name}/bgc"]
    rows = []
    for n in sizes:
        wall = "-" if bgc[n].wall is None else fmt_seconds(bgc[n], bgc[n].wall)
        row = [str(n), fmt_seconds(bgc[n], bgc[n].cpu), wall]
        for peer in peers:
            row += [
                fmt_seconds(cells[peer.name, n], cells[peer.name, n].cpu),
                fmt_ratio(cells[peer.name, n], bgc[n]),
            ]
        rows.append(row)
    derive_header = ["N", "bgc own s"] + [f"{peer.name} derive s" for peer in peers]
    derive_rows = [
        [str(n), "-" if bgc[n].derive is None else fmt_seconds(bgc[n], bgc[n].derive)]
        + [fmt_seconds(cells[p.name, n], cells[p.name, n].derive) for p in peers]
        for n in sizes
    ]
    lines = [
        f"Chain of N cells, 2N states; CPU = user+system s of the whole process; "
        f"timeout {timeout:g} s per run; host Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs.",
        "",
        *markdown_table(header, rows),
        "",
        "In-process seconds, start-up and imports excluded (bgc: total_s of its "
        "timings.json; peers: CPU of model building + derivation):",
        "",
        *markdown_table(derive_header, derive_rows),
        "",
        "Peers:",
    ]
    for peer in peers:
        env = envs[peer.name]
        if env.skip:
            lines.append(f"- {peer.name}: {env.skip}")
            continue
        versions = ", ".join(f"{name} {version}" for name, version in env.versions.items())
        lines.append(f"- {peer.name}: {versions}; parameters: {peer.parameters}")
    return "\n".join(lines)


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Lay out a markdown table with aligned columns.

    Parameters
    ----------
    header : list of str
        Column titles.
    rows : list of list of str
        Cells, one list per row.

    Returns
    -------
    list of str
        The table's lines.
    """
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    return [line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the command line.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    argparse.Namespace
        ``n``, ``timeout`` and ``peers``.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[5, 20, 50], help="chain sizes")
    parser.add_argument("--timeout", type=float, default=200.0, help="seconds per run")
    parser.add_argument(
        "--peers", nargs="+", default=list(PEERS), choices=list(PEERS), help="peers to time"
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the report.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        Exit status (0; failures are reported in the table).
    """
    args = parse_args(argv)
    sizes = sorted(set(args.n))
    peers = [PEERS[name] for name in args.peers]
    PEERS_DIR.mkdir(parents=True, exist_ok=True)
    cells: dict[tuple[str, int], Cell] = {}
    envs: dict[str, PeerEnv] = {}
    with tempfile.TemporaryDirectory(prefix="bgc-peers-") as tmp:
        workdir = Path(tmp)
        bgc = {}
        for n in sizes:
            print(f"[peers] bgc N={n}", file=sys.stderr)
            bgc[n] = time_bgc(n, args.timeout, workdir)
        for peer in peers:
            envs[peer.name] = env = prepare_peer(peer)
            script = workdir / f"child_{peer.name}.py"
            script.write_text(child_script(peer))
            timed_out_at: int | None = None
            for n in sizes:
                if env.python is None:
                    cells[peer.name, n] = Cell(note=env.skip)
                elif timed_out_at is not None:
                    cells[peer.name, n] = Cell(note=f"skipped (timeout at N={timed_out_at})")
                else:
                    print(f"[peers] {peer.name} N={n}", file=sys.stderr)
                    cells[peer.name, n] = cell = time_peer(env.python, script, n, args.timeout)
                    if cell.note.startswith("timeout"):
                        timed_out_at = n
    print(render(sizes, bgc, peers, envs, cells, args.timeout))
    return 0


if __name__ == "__main__":
    sys.exit(main())
