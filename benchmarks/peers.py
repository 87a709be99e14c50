"""Time bgc against the PyPI bond-graph packages on the chain of N cells.

Every tool derives the state equations of the same mechanical chain of ``N`` identical cells
(``bgc generate chain N``; default ``N = 5, 20, 50``)::

    Se(F) -> 1:j1 ; j_k -> I_k (m), j_k -> R_k (b), j_k -> 0:c_k, c_k -> C_k (1/k_s),
    c_k -> j_{k+1} for k < N ; c_N ends at C_N (spring to a wall)

All storage is in integral causality: ``2N`` states (``p_k`` of each I, ``q_k`` of each C).

Each tool has an adapter in ``benchmarks/peers/`` (``bgc_peer.py``, ``bondgraph_peer.py``,
``bondgraphtools_peer.py``, ``pybondgraph_peer.py``): real files that build the chain in the
tool's own terms, derive its equations, and name them back. ``benchmarks/peers/child.py``
runs one adapter for one ``N`` in a child process, ``PYTHON -I child.py ADAPTER N``, killed
after ``--timeout`` seconds; it reports the whole process's CPU seconds up to the end of the
derivation (start-up and imports included) and the CPU seconds of the derivation alone, then
checks the equations against the hand-derived ones at a fixed point (a mismatch reads
``WRONG``). A failure or a timeout is a table cell, never a crash; after a timeout the larger
N of that tool are skipped.

bgc runs with the project's interpreter (``.venv/bin/python``). Each peer gets its own
virtual environment under ``benchmarks/.peers/<peer>/`` (git-ignored), made on first use with
pip (the only network the set-up needs) and reused afterwards; delete the folder to rebuild
it. pyBondGraph needs Python >= 3.13: the interpreter is ``--interpreter pybondgraph=PATH``,
else the first ``python3.13`` that starts, under ``~/.pyenv/versions``, on ``PATH`` or in
``/usr/bin``. pip cannot provide one: no package on PyPI was found that installs a CPython from
the registry alone (``uv python install`` and ``pbs-installer`` download python-build-standalone
from GitHub, which a machine reaching only package registries cannot), so on a machine
without one the peer is skipped and the table says why.

The run prints the tables and writes them with a machine stamp as JSON (``--json``, default
``build/bench/peers.json``; ``benchmarks/record.py`` explains the record and how
docs/performance.md is made from ``benchmarks/results/peers.json``).

Run: ``.venv/bin/python benchmarks/peers.py [--n 5 20 50] [--timeout 200] [--peers ...]
[--json PATH]`` (``make bench-peers``). Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from record import command_line, machine_stamp, save, table

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
ADAPTERS = HERE / "peers"
CHILD = ADAPTERS / "child.py"
PEERS_DIR = HERE / ".peers"
MARKER = "@@peers-result "


@dataclass(frozen=True)
class Peer:
    """A tool to time.

    Parameters
    ----------
    name : str
        Name on the command line, in the table and as the venv's folder; the adapter is
        ``benchmarks/peers/<name, lower case>_peer.py``.
    parameters : str
        How the chain's parameters are given to this tool.
    requirement : str
        pip requirement of its venv, ``DISTRIBUTION==VERSION`` (empty: bgc, which runs in
        the project's venv).
    python_min : tuple of int
        The oldest Python the tool installs on.
    """

    name: str
    parameters: str
    requirement: str = ""
    python_min: tuple[int, int] = (3, 11)

    @property
    def distribution(self) -> str:
        """The distribution whose version is recorded."""
        return self.requirement.partition("==")[0] or self.name

    @property
    def adapter(self) -> Path:
        """The adapter's file."""
        return ADAPTERS / f"{self.name.lower()}_peer.py"


BGC = Peer("bgc", "m, b, k_s, capacitance 1/k_s, input F")
PEERS: dict[str, Peer] = {
    peer.name: peer
    for peer in (
        Peer("bondgraph", "symbolic m, b, F; compliance 1/k_s", "bondgraph==0.2.0"),
        Peer(
            "BondGraphTools",
            "symbolic m, b; compliance symbol c (= 1/k_s); F = control u_0",
            "BondGraphTools==0.4.6",
        ),
        Peer(
            "pybondgraph",
            "symbolic m, b, F; compliance symbol c (= 1/k_s)",
            "pyBondGraph==0.4.1",
            python_min=(3, 13),
        ),
    )
}


@dataclass(frozen=True)
class Cell:
    """One (tool, N) measurement, or why there is none.

    Parameters
    ----------
    cpu : float or None
        Whole-process CPU seconds up to the end of the derivation.
    derive : float or None
        CPU seconds of the derivation alone.
    note : str
        Why there is no number, or a flag on it (``WRONG ...``).
    """

    cpu: float | None = None
    derive: float | None = None
    note: str = ""


@dataclass(frozen=True)
class PeerEnv:
    """A tool's interpreter, or why it cannot run (``skip``, at length ``reason`` if that
    differs), and the versions found in it."""

    python: Path | None
    skip: str = ""
    reason: str = ""
    versions: dict[str, str] = field(default_factory=dict)


def run_timed(cmd: list[str], timeout: float) -> subprocess.CompletedProcess[str] | None:
    """Run ``cmd`` in its own session; ``None`` if the group was killed after ``timeout`` s."""
    proc = subprocess.Popen(
        cmd,
        cwd=ADAPTERS,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return None
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def last_line(text: str) -> str:
    """The last non-empty line of ``text``, at most 80 characters, without ``|``."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return (lines[-1] if lines else "no output").replace("|", "/")[:80]


def _runs_as(candidate: str, minimum: tuple[int, int]) -> bool:
    """Whether ``candidate`` is an executable that starts and is at least version ``minimum``."""
    try:
        done = subprocess.run(
            [candidate, "-I", "-c", "import sys; print(*sys.version_info[:2])"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    words = done.stdout.split()
    return done.returncode == 0 and len(words) == 2 and tuple(map(int, words)) >= minimum


def find_python(minimum: tuple[int, int]) -> Path | None:
    """Find an interpreter of at least version ``minimum``.

    Parameters
    ----------
    minimum : tuple of int
        ``(major, minor)``.

    Returns
    -------
    Path or None
        The running interpreter if new enough, else the first of
        ``~/.pyenv/versions/X.Y*/bin/pythonX.Y``, ``pythonX.Y`` on ``PATH`` (pyenv's shims
        left out: they answer only where pyenv selects that version) and
        ``/usr/bin/pythonX.Y`` that starts and reports a version new enough; ``None`` if
        there is none.
    """
    if sys.version_info[:2] >= minimum:
        return Path(sys.executable)
    exe = f"python{minimum[0]}.{minimum[1]}"
    pyenv = Path.home() / ".pyenv" / "versions"
    candidates = [str(p) for p in sorted(pyenv.glob(f"{minimum[0]}.{minimum[1]}*/bin/{exe}"))]
    on_path = shutil.which(exe)
    if on_path and "/shims/" not in on_path:
        candidates.append(on_path)
    candidates.append(f"/usr/bin/{exe}")
    for candidate in candidates:
        if _runs_as(candidate, minimum):
            return Path(candidate)
    return None


def _versions(python: Path, distribution: str) -> dict[str, str] | str:
    query = (
        "import json, platform; from importlib.metadata import version; "
        f"print(json.dumps({{{distribution!r}: version({distribution!r}), "
        "'sympy': version('sympy'), 'Python': platform.python_version()}))"
    )
    done = subprocess.run(
        [str(python), "-I", "-c", query], capture_output=True, text=True, cwd=ADAPTERS
    )
    if done.returncode != 0:
        return f"error: version query: {last_line(done.stderr)}"
    return dict(json.loads(done.stdout))


def prepare(peer: Peer, venvs: Path = PEERS_DIR, given: Path | None = None) -> PeerEnv:
    """Make (or reuse) the tool's interpreter and environment.

    The tool's distribution is installed when its version cannot be read in the venv (every
    query runs with ``-I`` in ``benchmarks/peers/``, so no folder of the repository can stand
    in for the package).

    Parameters
    ----------
    peer : Peer
        The tool.
    venvs : Path, optional
        The folder of the peers' venvs (default ``benchmarks/.peers``).
    given : Path, optional
        A base interpreter named on the command line.

    Returns
    -------
    PeerEnv
        The interpreter and versions, or the reason the tool is skipped.
    """
    if not peer.requirement:
        found = _versions(Path(sys.executable), peer.distribution)
        if isinstance(found, str):
            return PeerEnv(None, skip=found)
        return PeerEnv(Path(sys.executable), versions=found)
    venv = venvs / peer.name
    python = venv / "bin" / "python"
    needed = ".".join(map(str, peer.python_min))
    if not python.exists():
        base = given or find_python(peer.python_min)
        if base is None:
            reason = (
                f"needs Python >= {needed}; none found (python{needed} under ~/.pyenv/versions, "
                "on PATH or in /usr/bin), and pip cannot install one; "
                f"name one with --interpreter {peer.name}=PATH"
            )
            return PeerEnv(None, skip=f"skipped: no Python {needed}", reason=reason)
        print(f"[peers] creating {venv} with {base}", file=sys.stderr)
        made = subprocess.run([str(base), "-m", "venv", str(venv)], capture_output=True, text=True)
        if made.returncode != 0:
            skip = f"error: venv: {last_line(made.stderr)}"
            return PeerEnv(None, skip=skip)
    found = _versions(python, peer.distribution)
    if isinstance(found, str):
        print(f"[peers] pip install {peer.requirement} into {venv}", file=sys.stderr)
        pip = subprocess.run(
            [str(python), "-I", "-m", "pip", "install", "-q", peer.requirement],
            capture_output=True,
            text=True,
        )
        if pip.returncode != 0:
            skip = f"error: pip install: {last_line(pip.stderr)}"
            return PeerEnv(None, skip=skip)
        found = _versions(python, peer.distribution)
        if isinstance(found, str):
            return PeerEnv(None, skip=found)
    return PeerEnv(python, versions=found)


def time_one(python: Path, peer: Peer, n: int, timeout: float) -> Cell:
    """Run the tool's adapter for ``n`` cells in a child process.

    Parameters
    ----------
    python : Path
        The tool's interpreter.
    peer : Peer
        The tool.
    n : int
        Number of cells.
    timeout : float
        Seconds before the child is killed.

    Returns
    -------
    Cell
        The child's CPU seconds (whole process and derivation), or the failure.
    """
    outcome = run_timed([str(python), "-I", str(CHILD), str(peer.adapter), str(n)], timeout)
    if outcome is None:
        return Cell(note=f"timeout (>{timeout:g} s)")
    reports = [line for line in outcome.stdout.splitlines() if line.startswith(MARKER)]
    if outcome.returncode != 0 or not reports:
        return Cell(note=f"error: {last_line(outcome.stderr or outcome.stdout)}")
    report = json.loads(reports[-1][len(MARKER) :])
    note = ""
    if report["states"] != 2 * n or not report["error"] < 1e-9:
        note = f"WRONG ({report['states']} states, max error {report['error']:.3g})"
    return Cell(cpu=report["cpu"], derive=report["derive"], note=note)


def _seconds(cell: Cell, value: float | None) -> float | str | None:
    if value is None:
        return cell.note or None
    rounded = float(f"{value:.3g}")
    return f"{rounded:g} {cell.note}" if cell.note else rounded


def _ratio(peer: Cell, bgc: Cell) -> float | None:
    if peer.cpu is None or bgc.cpu is None or bgc.cpu <= 0 or peer.note or bgc.note:
        return None
    return float(f"{peer.cpu / bgc.cpu:.2g}")


def tables(
    sizes: list[int], tools: list[Peer], cells: dict[tuple[str, int], Cell]
) -> list[dict[str, object]]:
    """The two tables of the record: whole-process CPU with ratios, and the derivation alone.

    Parameters
    ----------
    sizes : list of int
        The N values.
    tools : list of Peer
        bgc first, then the peers, in column order.
    cells : dict
        Each (tool name, N) cell.

    Returns
    -------
    list of dict
        Tables ``cpu`` and ``derive`` (see :mod:`record`), printed.
    """
    bgc, peers = tools[0], tools[1:]
    cpu_columns = ["N", f"{bgc.name} CPU s"]
    for peer in peers:
        cpu_columns += [f"{peer.name} CPU s", f"{peer.name} / bgc"]
    cpu_rows = []
    for n in sizes:
        row: list[object] = [n, _seconds(cells[bgc.name, n], cells[bgc.name, n].cpu)]
        for peer in peers:
            cell = cells[peer.name, n]
            row += [_seconds(cell, cell.cpu), _ratio(cell, cells[bgc.name, n])]
        cpu_rows.append(row)
    derive_rows = [
        [n, *(_seconds(cells[t.name, n], cells[t.name, n].derive) for t in tools)] for n in sizes
    ]
    return [
        table("cpu", cpu_columns, cpu_rows),
        table("derive", ["N", *(f"{t.name} derive s" for t in tools)], derive_rows),
    ]


def notes(tools: list[Peer], envs: dict[str, PeerEnv], timeout: float) -> list[str]:
    """One line per tool: its versions and parameters, or why it was skipped."""
    lines = [f"timeout {timeout:g} s per run"]
    for tool in tools:
        env = envs[tool.name]
        if env.python is None:
            lines.append(f"{tool.name}: {env.reason or env.skip}")
        else:
            versions = ", ".join(f"{name} {version}" for name, version in env.versions.items())
            lines.append(f"{tool.name}: {versions}; parameters: {tool.parameters}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the tables and write the record.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        0 (failures are cells of the table), 2 for a bad ``--interpreter``.
    """
    parser = command_line("peers", __doc__)
    parser.add_argument("--n", type=int, nargs="+", default=[5, 20, 50], help="chain sizes")
    parser.add_argument("--timeout", type=float, default=200.0, help="seconds per run")
    parser.add_argument(
        "--peers", nargs="+", default=list(PEERS), choices=list(PEERS), help="peers to time"
    )
    parser.add_argument(
        "--interpreter",
        nargs="*",
        default=[],
        metavar="PEER=PATH",
        help="base interpreter for a peer's venv, e.g. pybondgraph=/opt/py313/bin/python3.13",
    )
    parser.add_argument(
        "--venvs", type=Path, default=PEERS_DIR, help="folder of the peers' venvs (made if absent)"
    )
    args = parser.parse_args(argv)
    given: dict[str, Path] = {}
    for item in args.interpreter:
        name, sep, path = item.partition("=")
        if not sep or name not in PEERS or not Path(path).is_file():
            print(
                f"peers.py: --interpreter {item!r}: expected PEER=PATH of a file", file=sys.stderr
            )
            return 2
        given[name] = Path(path)
    sizes = sorted(set(args.n))
    tools = [BGC, *(PEERS[name] for name in args.peers)]
    stamp = machine_stamp()
    args.venvs.mkdir(parents=True, exist_ok=True)
    cells: dict[tuple[str, int], Cell] = {}
    envs: dict[str, PeerEnv] = {}
    for tool in tools:
        envs[tool.name] = env = prepare(tool, args.venvs, given.get(tool.name))
        timed_out_at: int | None = None
        for n in sizes:
            if env.python is None:
                cells[tool.name, n] = Cell(note=env.skip)
            elif timed_out_at is not None:
                cells[tool.name, n] = Cell(note=f"skipped (timeout at N={timed_out_at})")
            else:
                print(f"[peers] {tool.name} N={n}", file=sys.stderr)
                cells[tool.name, n] = cell = time_one(env.python, tool, n, args.timeout)
                if cell.note.startswith("timeout"):
                    timed_out_at = n
    made = tables(sizes, tools, cells)
    lines = notes(tools, envs, args.timeout)
    print("\n".join(f"- {line}" for line in lines))
    save(args, argv, stamp, made, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
