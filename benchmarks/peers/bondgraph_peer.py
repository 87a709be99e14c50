"""Adapter for the PyPI package ``bondgraph``: ``BondGraph.get_state_equations()``.

Parameters: symbolic ``m``, ``b``, ``F`` and the compliance ``1/k_s`` (a sympy expression).
Run by ``child.py`` in the peer's own environment.
"""

from __future__ import annotations

import importlib
from typing import Any

from sympy import Symbol

# The PyPI package has the name of the repository's bondgraph/ folder: it is imported by name,
# so that a type checker run in the repository does not read the folder for it.
core = importlib.import_module("bondgraph.core")
elements = importlib.import_module("bondgraph.elements")
junctions = importlib.import_module("bondgraph.junctions")
Bond, BondGraph = core.Bond, core.BondGraph
Element_C, Element_I, Element_R = elements.Element_C, elements.Element_I, elements.Element_R
Source_effort = elements.Source_effort
JunctionEqualEffort, JunctionEqualFlow = junctions.JunctionEqualEffort, junctions.JunctionEqualFlow


def derive(n: int) -> Any:
    """Build the chain of ``n`` cells and derive its state equations."""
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


def state_equations(result: Any, n: int) -> dict[str, Any]:
    """The derived right-hand sides by state name (the package names them ``p_k``, ``q_k``)."""
    return {str(var): rhs for var, rhs in result.items()}
