"""Adapter for the PyPI package ``pyBondGraph`` (Python >= 3.13).

``BondGraph.get_solution_equations()``: SCAP causality, then ``sympy.solve`` of all
element and junction equations. Element values are symbol names, so the chain gets ``m``,
``b``, ``F`` and a compliance symbol ``c`` standing for ``1/k_s``. Run by ``child.py`` in
the peer's own environment.
"""

from __future__ import annotations

from typing import Any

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


def derive(n: int) -> Any:
    """Build the chain of ``n`` cells and solve its equations."""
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


def state_equations(result: Any, n: int) -> dict[str, Any]:
    """The solved derivatives of the states, renamed from ``p_I_k``/``q_C_k`` to ``p_k``/``q_k``."""
    graph, solution = result
    renaming = {}
    for k in range(1, n + 1):
        renaming[sp.Symbol(f"p_I_{k}")] = sp.Symbol(f"p_{k}")
        renaming[sp.Symbol(f"q_C_{k}")] = sp.Symbol(f"q_{k}")
    out = {}
    for var in graph.state_vars:
        kind, _, k = var.name.split("_")
        rhs = solution[sp.Derivative(var, "t")]
        out[f"{kind}_{k}"] = rhs.subs(
            {s: renaming.get(sp.Symbol(s.name), s) for s in rhs.free_symbols}
        )
    return out
