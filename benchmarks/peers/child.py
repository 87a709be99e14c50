"""The child process that times one peer adapter on the chain of N cells.

Run by ``benchmarks/peers.py`` as ``PYTHON -I child.py ADAPTER N`` with the peer's own
interpreter (so it needs only the standard library and sympy, and ``-I`` keeps the
current and the script's folder off ``sys.path``: the repository's ``bondgraph/`` folder
cannot shadow the PyPI package of that name). ``ADAPTER`` is a file of this folder that
defines

``derive(n)``
    build the chain of ``n`` cells in the peer's own terms and derive its state equations
    (this is what is timed);
``state_equations(result, n)``
    turn what ``derive`` returned into ``{"p_k" | "q_k": sympy expression}``, in the
    symbols ``m``, ``b``, ``F``, ``p_k``, ``q_k`` and either ``k_s`` or ``c`` (= 1/k_s).

After the clock is read, the equations are evaluated at a fixed point and compared with
the chain's hand-derived equations ``dp_k = k_s q_{k-1} - b p_k/m - k_s q_k``
(``k_s q_0 := F``), ``dq_k = p_k/m - p_{k+1}/m`` (``p_{N+1} := 0``). The child prints one
line, ``MARKER`` followed by JSON: ``cpu`` (user + system seconds of the whole process up
to the end of ``derive``), ``derive`` (``time.process_time`` around ``derive`` alone),
``states`` and ``error`` (the largest deviation from the reference, ``inf`` if the state
names differ).
"""

from __future__ import annotations

import importlib.util
import json
import resource
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

MARKER = "@@peers-result "
PARAMS = {"m": 1.0, "b": 0.5, "k_s": 2.0, "c": 0.5}


def point(n: int) -> dict[str, float]:
    """The fixed point of the check: ``F``, every ``p_k`` and every ``q_k``."""
    values = {"F": 1.5}
    for k in range(1, n + 1):
        values[f"p_{k}"] = 0.1 * k
        values[f"q_{k}"] = 0.3 - 0.07 * k
    return values


def reference(n: int, values: dict[str, float]) -> dict[str, float]:
    """The hand-derived right-hand sides of the chain at ``values``."""
    m, b, ks = PARAMS["m"], PARAMS["b"], PARAMS["k_s"]
    out = {}
    for k in range(1, n + 1):
        e_in = values["F"] if k == 1 else ks * values[f"q_{k - 1}"]
        p_next = values[f"p_{k + 1}"] if k < n else 0.0
        out[f"p_{k}"] = e_in - b * values[f"p_{k}"] / m - ks * values[f"q_{k}"]
        out[f"q_{k}"] = values[f"p_{k}"] / m - p_next / m
    return out


def numeric(expr: Any, values: dict[str, float]) -> float:
    """Evaluate a sympy expression by substituting its symbols by name."""
    return float(expr.subs({s: values[s.name] for s in expr.free_symbols}))


def load_adapter(path: Path) -> ModuleType:
    """Import the adapter file at ``path`` as a module of its own."""
    spec = importlib.util.spec_from_file_location(f"peer_adapter_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load the adapter {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: list[str]) -> int:
    """Time the adapter ``argv[0]`` at ``n = argv[1]`` and print the report line."""
    adapter, n = load_adapter(Path(argv[0])), int(argv[1])
    start = time.process_time()
    result = adapter.derive(n)
    derive_cpu = time.process_time() - start
    usage = resource.getrusage(resource.RUSAGE_SELF)
    values = {**PARAMS, **point(n)}
    derived = {
        name: numeric(rhs, values) for name, rhs in adapter.state_equations(result, n).items()
    }
    expected = reference(n, values)
    if set(derived) == set(expected):
        error = max(abs(derived[k] - expected[k]) for k in expected)
    else:
        error = float("inf")
    report = {
        "cpu": usage.ru_utime + usage.ru_stime,
        "derive": derive_cpu,
        "states": len(derived),
        "error": error,
    }
    print(MARKER + json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
