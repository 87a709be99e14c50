"""Adapter for the PyPI package ``bondgraph``: ``BondGraph.get_state_equations()``.

Parameters: symbolic ``m``, ``b``, ``F`` and the compliance ``1/k_s`` (a sympy expression).
Run by ``child.py`` in the peer's own environment.
"""

from __future__ import annotations

from typing import Any

from bondgraph.core import Bond, BondGraph
from bondgraph.elements import Element_C, Element_I, Element_R, Source_effort
from bondgraph.junctions import JunctionEqualEffort, JunctionEqualFlow
from sympy import Symbol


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
