"""Solving a causal system of assignments ``variable := expression`` by substitution.

The bond graph's causal order gives one assignment per unknown variable. They are
resolved in topological order of their dependencies, so the cost grows with the
size of the graph, not with the square of it; strongly connected groups (zero-order
or algebraic loops) are solved together, symbolically, when they are linear.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import networkx as nx
import sympy
from sympy.solvers.solveset import NonlinearError

from .errors import NoSolutionError


def solve_linear(
    equations: Sequence[sympy.Expr], unknowns: Sequence[sympy.Symbol]
) -> dict[sympy.Symbol, sympy.Expr] | None:
    """The unique solution of linear equations (each ``= 0``), or None if there is none.

    Uses sympy's sparse Gauss-Jordan elimination over the field of rational functions of
    the other symbols (``linsolve``), whose results are already reduced fractions: much
    faster than LU with simplification on the coupled systems of bond graphs.

    Raises
    ------
    NonlinearError
        If an equation is not linear in the unknowns.
    """
    solutions = sympy.linsolve(list(equations), list(unknowns))
    if not solutions:
        return None
    (solution,) = solutions
    if any(x.has(*unknowns) for x in solution):
        return None  # free unknowns: the equations do not determine them
    return {u: tidy(x) for u, x in zip(unknowns, solution, strict=True)}


def tidy(expression: sympy.Expr) -> sympy.Expr:
    """A bounded-cost normal form: one fraction, common factors pulled out.

    ``sympy.simplify`` can take minutes on the rational functions of a resistor loop
    through gyrators; ``cancel`` is exact for rational functions (it treats other
    functions as symbols) and its cost stays polynomial.
    """
    return sympy.factor_terms(sympy.cancel(expression))


class DerivativeLoopError(NoSolutionError):
    """A time derivative (storage in derivative causality) is part of an algebraic loop."""

    def __init__(self, message: str, elements: tuple[str, ...]):
        super().__init__(message)
        self.elements = elements


@dataclass(frozen=True)
class Loop:
    """An algebraic loop that was solved: its variables and the elements they belong to."""

    variables: tuple[sympy.Symbol, ...]
    elements: tuple[str, ...]


@dataclass(frozen=True)
class Resolution:
    """Every assigned variable in terms of the free symbols, and the loops solved."""

    values: Mapping[sympy.Symbol, sympy.Expr]
    loops: tuple[Loop, ...]


def _substitute(expression: sympy.Expr, values: Mapping[sympy.Symbol, sympy.Expr]) -> sympy.Expr:
    mapping = {s: values[s] for s in expression.free_symbols if s in values}
    return expression.xreplace(mapping) if mapping else expression


def resolve(
    assignments: Mapping[sympy.Symbol, sympy.Expr],
    owners: Mapping[sympy.Symbol, str],
    special: Mapping[sympy.Symbol, Callable[[sympy.Expr], sympy.Expr]] | None = None,
) -> Resolution:
    """Resolve assignments into expressions over the symbols that are not assigned.

    Parameters
    ----------
    assignments : mapping of Symbol to Expr
        ``variable := expression`` (expressions may use other variables).
    owners : mapping of Symbol to str
        The element that each assignment comes from, for messages.
    special : mapping of Symbol to callable, optional
        Variables whose value is ``f(resolved expression)`` rather than the
        expression itself (for example a time derivative); such a variable may
        not be part of a loop.

    Returns
    -------
    Resolution

    Raises
    ------
    NoSolutionError
        For a loop that is nonlinear or singular, naming its elements.

    Examples
    --------
    >>> a, b, c, x = sympy.symbols("a b c x")
    >>> r = resolve({a: b + 1, b: 2 * x, c: x - c / 2}, {a: "A", b: "B", c: "C"})
    >>> r.values[a], r.values[c]
    (2*x + 1, 2*x/3)
    """
    special = special or {}
    graph = nx.DiGraph()
    graph.add_nodes_from(assignments)
    for target, expression in assignments.items():
        for symbol in expression.free_symbols:
            if symbol in assignments:
                graph.add_edge(symbol, target)
    condensed = nx.condensation(graph)
    order = nx.lexicographical_topological_sort(
        condensed, key=lambda n: min(str(v) for v in condensed.nodes[n]["members"])
    )
    values: dict[sympy.Symbol, sympy.Expr] = {}
    loops: list[Loop] = []
    for component in order:
        members = condensed.nodes[component]["members"]
        if len(members) == 1:
            (target,) = members
            if not graph.has_edge(target, target):
                value = _substitute(assignments[target], values)
                if target in special:
                    value = special[target](value)
                values[target] = value
                continue
        variables = tuple(sorted(members, key=str))
        elements = tuple(sorted({owners[v] for v in variables}))
        if any(v in special for v in variables):
            raise DerivativeLoopError(
                f"a derivative is part of an algebraic loop through {', '.join(elements)}; "
                "bgc cannot eliminate it",
                elements,
            )
        values.update(_solve_loop(variables, elements, assignments, values))
        loops.append(Loop(variables, elements))
    return Resolution(values, tuple(loops))


def _describe(variable: sympy.Symbol) -> str:
    """``e[3]`` -> ``effort of bond 3``; other names as they are."""
    name = variable.name
    if name[1:2] == "[" and name[:1] in "ef":
        return f"{'effort' if name[0] == 'e' else 'flow'} of bond {name[2:-1]}"
    return name


def _tear(
    variables: tuple[sympy.Symbol, ...], equations: Mapping[sympy.Symbol, sympy.Expr]
) -> list[sympy.Symbol]:
    """Tear variables: once they are known, the rest of the loop is acyclic (greedy choice)."""
    inside = set(variables)
    graph = nx.DiGraph()
    graph.add_nodes_from(variables)
    for v in variables:
        graph.add_edges_from((w, v) for w in equations[v].free_symbols if w in inside)
    torn = []
    while not nx.is_directed_acyclic_graph(graph):
        cyclic = [
            n
            for c in nx.strongly_connected_components(graph)
            if len(c) > 1 or graph.has_edge(next(iter(c)), next(iter(c)))
            for n in c
        ]
        pick = max(cyclic, key=lambda n: (graph.in_degree(n) * graph.out_degree(n), str(n)))
        torn.append(pick)
        graph.remove_edges_from(list(graph.in_edges(pick)))
    return sorted(torn, key=str)


def _solve_loop(
    variables: tuple[sympy.Symbol, ...],
    elements: tuple[str, ...],
    assignments: Mapping[sympy.Symbol, sympy.Expr],
    values: Mapping[sympy.Symbol, sympy.Expr],
) -> dict[sympy.Symbol, sympy.Expr]:
    """Solve a loop by tearing: express it in a few tear variables, solve those, substitute."""
    equations = {v: _substitute(assignments[v], values) for v in variables}
    names = ", ".join(elements)
    described = ", ".join(_describe(v) for v in variables)
    torn = _tear(variables, equations)
    inside = set(variables)
    order = nx.DiGraph()
    order.add_nodes_from(variables)
    for v in variables:
        if v not in torn:
            order.add_edges_from((w, v) for w in equations[v].free_symbols if w in inside)
    partial: dict[sympy.Symbol, sympy.Expr] = {t: t for t in torn}
    for v in nx.lexicographical_topological_sort(order, key=str):
        if v not in torn:
            partial[v] = _substitute(equations[v], partial)
    residuals = [t - _substitute(equations[t], partial) for t in torn]
    try:
        sympy.linear_eq_to_matrix(residuals, torn)  # raises if not linear in the tears
        tear_values = solve_linear(residuals, torn)
    except NonlinearError:
        raise NoSolutionError(
            f"the algebraic loop through {names} is nonlinear in {described}; "
            "bgc solves only linear loops symbolically"
        ) from None
    if tear_values is None:
        raise NoSolutionError(
            f"the algebraic loop through {names} is singular: "
            "its equations do not determine its variables"
        )
    return {
        v: tear_values[v] if v in tear_values else tidy(_substitute(partial[v], tear_values))
        for v in variables
    }
