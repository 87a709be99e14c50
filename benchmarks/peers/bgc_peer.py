"""Adapter for bgc itself: ``bgc compile`` of the chain, in-process, through the CLI.

The chain is ``bgc generate chain N`` (parameters ``m``, ``b``, ``k_s``, the capacitance
``1/k_s``, input ``F``); ``derive`` runs ``bgc compile MODEL -o OUTDIR -q`` (every stage and
every output, the generated code included) and reads back the compiled JSON, whose
``state_equations`` are checked like every peer's. Run by ``child.py`` with the
project's own interpreter (``.venv/bin/python``).
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from pathlib import Path
from typing import Any

import sympy

from bgc.cli import main as bgc_main


def derive(n: int) -> Any:
    """Generate the chain of ``n`` cells, compile it, and return the compiled JSON."""
    with tempfile.TemporaryDirectory(prefix="bgc-peer-") as scratch:
        folder = Path(scratch)
        model = folder / f"chain_{n}.yaml"
        with model.open("w", encoding="utf-8") as out, contextlib.redirect_stdout(out):
            status = bgc_main(["generate", "chain", str(n)])
        if status != 0:
            raise RuntimeError(f"bgc generate chain {n} exited {status}")
        status = bgc_main(["compile", str(model), "-o", str(folder / "out"), "-q"])
        if status != 0:
            raise RuntimeError(f"bgc compile exited {status}")
        return json.loads((folder / "out" / f"chain_{n}.json").read_text(encoding="utf-8"))


def state_equations(result: Any, n: int) -> dict[str, Any]:
    """Parse the JSON's ``state_equations`` and name the states ``p_k``, ``q_k``."""
    names = {name: sympy.Symbol(name) for name in ("m", "b", "k_s", "F")}
    renaming = {}
    for k in range(1, n + 1):
        names[f"p_I_{k}"] = sympy.Symbol(f"p_I_{k}")
        names[f"q_C_{k}"] = sympy.Symbol(f"q_C_{k}")
        renaming[names[f"p_I_{k}"]] = sympy.Symbol(f"p_{k}")
        renaming[names[f"q_C_{k}"]] = sympy.Symbol(f"q_{k}")
    out = {}
    for state, text in result["state_equations"].items():
        rhs = sympy.sympify(text, locals=names).xreplace(renaming)
        out[str(renaming[names[state]])] = rhs
    return out
