"""Analytical redundancy relations by causality inversion (CIM).

:func:`derive_arrs` dualises the detectors (a flow detector becomes a source of
its measured flow, an effort detector a source of its measured effort, and a
displacement or momentum detector a source of the derivative of its
measurement), assigns causality preferring derivative causality for storage,
resolves every bond variable along the causal paths into measured outputs,
known inputs, their derivatives and parameters, and reads one ARR per
dualised detector from the balance of its junction: the effort (flow) the
detector would have to supply, which is zero in a healthy system.

Signals are functions of time: detector ``y1`` measures ``y1(t)``, input ``u`` is
``u(t)``; a named signal of the model (``theta_l``) is the output of its detector.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import networkx as nx
import sympy

from .causality import DERIVATIVE, CausalAssignment, assign_causality
from .elements import ELEMENT_TYPES, Assign, AssignRate, Family, Law, Rate
from .equations import effort_symbol, element_relations, flow_symbol, state_symbol
from .errors import ModelError, Problem
from .model import TIME, Bond, Element, Model
from .resolve import resolve


def signal(name: str) -> sympy.Expr:
    """The function of time ``name(t)`` standing for a measured or known signal."""
    return sympy.Function(name, real=True)(TIME)


@dataclass(frozen=True)
class ARR:
    """One analytical redundancy relation ``expression = 0`` (in a healthy system).

    Attributes
    ----------
    detector : str
        The detector whose junction gives the relation.
    expression : sympy.Expr
        In outputs ``y(t)``, inputs ``u(t)``, their derivatives, parameters and ``t``.
    kind : str
        ``"dynamic"`` (the balance of a dualised detector's junction) or ``"static"``
        (a detector that could not be dualised: measured value minus its prediction).
    elements : tuple of str
        Elements whose relations the ARR is built from (its structural support).
    integrals : bool
        Whether the ARR keeps an integral of measured signals (an unknown initial
        condition).
    combined : tuple of str
        Detectors whose relations were combined into this one to eliminate unknowns.
    """

    detector: str
    expression: sympy.Expr
    kind: str
    elements: tuple[str, ...]
    integrals: bool = False
    combined: tuple[str, ...] = ()


@dataclass(frozen=True)
class StorageOffset:
    """Integral-causality storage whose state is an integral of measured signals."""

    element: str
    state: str
    combination: sympy.Expr
    parameter: str
    value: float
    exact: bool  # False when the integral stays (unknown initial condition)


@dataclass(frozen=True, eq=False)
class ARRSet:
    """The ARRs of a model and what could not be made into one."""

    model: Model
    dual: Model
    causality: CausalAssignment
    outputs: tuple[sympy.Expr, ...]
    inputs: tuple[sympy.Expr, ...]
    arrs: tuple[ARR, ...]
    no_arr: Mapping[str, str]
    offsets: tuple[StorageOffset, ...]
    warnings: tuple[str, ...]


def _substitution(model: Model) -> dict[sympy.Symbol, sympy.Expr]:
    """Model symbols -> functions of time: inputs, signals (their detectors' outputs)."""
    mapping: dict[sympy.Symbol, sympy.Expr] = {model.symbols[u]: signal(u) for u in model.inputs}
    for detector in model.detectors:
        if detector.signal is not None:
            mapping[model.symbols[detector.signal]] = signal(detector.id)
    return mapping


def _map_attrs(attrs: Mapping[str, object], mapping: Mapping[sympy.Symbol, sympy.Expr]
               ) -> dict[str, object]:
    mapped: dict[str, object] = {}
    for key, value in attrs.items():
        if isinstance(value, Law):
            value = dataclasses.replace(value, expression=value.expression.xreplace(mapping))
        elif isinstance(value, sympy.Basic):
            value = value.xreplace(mapping)
        mapped[key] = value
    return mapped


def dualise(model: Model, keep: frozenset[str] = frozenset()) -> Model:
    """The model with its detectors (except ``keep``) turned into sources of their measurements.

    Df (flow) -> Sf of ``y(t)``; Df (displacement) -> Sf of ``y'(t)``; De (effort) -> Se
    of ``y(t)``; De (momentum) -> Se of ``y'(t)``. The detector's bond becomes a power bond
    from the new source to its junction. Unknown sources (``known: false``) take an
    unknown signal named after them; inputs and signals become functions of time.
    """
    mapping = _substitution(model)
    elements = []
    for element in model.elements:
        if element.family is Family.DETECTOR and element.id not in keep:
            measured = signal(element.id)
            if element.measures in ("displacement", "momentum"):
                measured = sympy.Derivative(measured, TIME)
            kind, field = ("Sf", "flow") if element.type.name == "Df" else ("Se", "effort")
            elements.append(Element(element.id, ELEMENT_TYPES[kind], f"dual {element.type.name}",
                                    {field: measured, "known": True}, element.line))
            continue
        attrs = _map_attrs(element.attrs, mapping)
        if element.family is Family.SOURCE and not attrs.get("known", True):
            field = "effort" if element.type.name == "Se" else "flow"
            attrs[field] = signal(element.id)
        elements.append(dataclasses.replace(element, attrs=attrs))
    bonds = []
    for bond in model.bonds:
        detector = next((e for e in (bond.head, bond.tail)
                         if model.by_id[e].family is Family.DETECTOR), None)
        if detector is not None and detector not in keep:
            bond = Bond(bond.index, detector, bond.other(detector), True, bond.line)
        bonds.append(bond)
    return dataclasses.replace(model, elements=tuple(elements), bonds=tuple(bonds),
                               warnings=())


def _integrate(expression: sympy.Expr) -> tuple[sympy.Expr, bool]:
    """An antiderivative in t: exact for derivatives of signals, an Integral otherwise."""
    exact, rest = [], []
    for term in sympy.Add.make_args(sympy.expand(expression)):
        factors = sympy.Mul.make_args(term)
        derivatives = [f for f in factors if isinstance(f, sympy.Derivative)]
        others = [f for f in factors if not isinstance(f, sympy.Derivative)]
        if len(derivatives) == 1 and not any(o.has(TIME) for o in others):
            (d,) = derivatives
            ((variable, count),) = d.variable_count
            lower = d.expr if count == 1 else sympy.Derivative(d.expr, (variable, count - 1))
            exact.append(sympy.Mul(*others) * lower)
        elif not term.has(TIME):
            exact.append(term * TIME)
        else:
            rest.append(term)
    antiderivative = sympy.Add(*exact)
    if rest:
        antiderivative += sympy.Integral(sympy.Add(*rest), TIME)
    return antiderivative, not rest


def _unknowns(expression: sympy.Expr, names: set[str]) -> set[sympy.Expr]:
    return {f for f in expression.atoms(sympy.Function) if f.func.__name__ in names}


def _support(graph: nx.DiGraph, owners: Mapping[sympy.Symbol, str],
             variables: Iterable[sympy.Symbol]) -> set[str]:
    found: set[str] = set()
    for variable in variables:
        if variable in graph:
            nodes = nx.ancestors(graph, variable) | {variable}
            found |= {owners[n] for n in nodes if n in owners}
    return found


def _normalise(expression: sympy.Expr, own: sympy.Expr, values: Mapping[sympy.Symbol, float]
               ) -> sympy.Expr:
    """Make the highest derivative of the own output have a positive coefficient."""
    candidates = [d for d in expression.atoms(sympy.Derivative) if d.expr == own]
    order = max((d.derivative_count for d in candidates), default=0)
    atom = next((d for d in candidates if d.derivative_count == order), own)
    if not expression.has(atom):
        return expression
    coefficient = sympy.diff(expression, atom)
    numbers = {s: sympy.Float(v) for s, v in values.items()}
    try:
        sample = coefficient.xreplace(numbers).subs(
            {f: 0.1 for f in coefficient.atoms(sympy.Function)}).evalf()
        negative = bool(sample.is_number and sample < 0)
    except TypeError:
        negative = False
    return -expression if negative else expression


def derive_arrs(model: Model) -> ARRSet:
    """Derive the ARRs of a model by causality inversion.

    Parameters
    ----------
    model : Model

    Returns
    -------
    ARRSet

    Raises
    ------
    ModelError
        If the model has no detectors, or a law cannot be inverted as causality needs.
    NoSolutionError
        If an algebraic loop cannot be eliminated symbolically (its elements are named).
    """
    detectors = [d.id for d in model.detectors]
    if not detectors:
        raise ModelError([Problem(model.file, None, "elements",
                                  "the model has no detectors (De or Df): there is nothing to "
                                  "derive ARRs from")])
    kept: frozenset[str] = frozenset()
    while True:
        dual = dualise(model, kept)
        causality = assign_causality(dual, storage=DERIVATIVE,
                                     optional=frozenset(d for d in detectors if d not in kept))
        if not causality.skipped:
            break
        kept |= frozenset(causality.skipped)
    relations = element_relations(dual, causality)
    states = {r.state: signal(r.state.name) for r in relations if isinstance(r, Rate)}
    rate_of = {r.state: r.variable for r in relations if isinstance(r, Rate)}
    storage_of = {r.state: r.element for r in relations if isinstance(r, Rate)}
    assignments: dict[sympy.Symbol, sympy.Expr] = {}
    owners: dict[sympy.Symbol, str] = {}
    special = {}
    for relation in relations:
        if isinstance(relation, Assign | AssignRate):
            assignments[relation.target] = relation.expression.xreplace(states)
            owners[relation.target] = relation.element
        if isinstance(relation, AssignRate):
            special[relation.target] = lambda value: sympy.diff(value, TIME)
    resolution = resolve(assignments, owners, special)
    values = resolution.values
    graph = nx.DiGraph()
    for target, expression in assignments.items():
        graph.add_node(target)
        graph.add_edges_from((s, target) for s in expression.free_symbols if s in assignments)

    def value_of(variable: sympy.Symbol) -> sympy.Expr:
        return values.get(variable, variable)

    warnings: list[str] = list(causality.warnings)
    for loop in resolution.loops:
        warnings.append(f"algebraic loop through {', '.join(loop.elements)} solved symbolically")

    # Raw relations, one per detector, with their structural support.
    raw: dict[str, sympy.Expr] = {}
    support: dict[str, set[str]] = {}
    for sensor in model.detectors:
        (bond,) = dual.bonds_of[sensor.id]
        if sensor.id not in kept:
            variable = effort_symbol(bond.index) if sensor.type.name == "Df" \
                else flow_symbol(bond.index)
            raw[sensor.id] = value_of(variable)
            support[sensor.id] = _support(graph, owners, [variable]) | {sensor.id}
            continue
        junction = bond.other(sensor.id)
        variable = _junction_variable(dual, causality, junction)
        predicted = value_of(variable)
        measured = signal(sensor.id)
        if sensor.measures in ("displacement", "momentum"):
            measured = sympy.Derivative(measured, TIME)
        raw[sensor.id] = measured - predicted
        support[sensor.id] = _support(graph, owners, [variable]) | {sensor.id}

    # Storage left in integral causality: its state is the integral of its rate.
    offsets: list[StorageOffset] = []
    state_names = {s.name for s in states}
    rates = {states[s]: value_of(rate_of[s]) for s in states}
    rate_support = {states[s]: _support(graph, owners, [rate_of[s]]) | {storage_of[s]}
                    for s in states}
    parameters = {p.name: p for p in model.parameters}
    pending = dict(rates)
    resolved_states: dict[sympy.Expr, sympy.Expr] = {}
    progress = True
    while progress:
        progress = False
        for state, rate in list(pending.items()):
            rate = rate.xreplace(resolved_states).doit() if resolved_states else rate
            if _unknowns(rate, state_names):
                pending[state] = rate
                continue
            del pending[state]
            antiderivative, exact = _integrate(rate)
            name = state.func.__name__
            declared = parameters.get(f"{name}_offset")
            offset = model.symbols[declared.name] if declared else sympy.Integer(0)
            offsets.append(StorageOffset(storage_of[sympy.Symbol(name, real=True)], name,
                                         antiderivative, f"{name}_offset",
                                         declared.value if declared else 0.0, exact))
            resolved_states[state] = antiderivative + offset
            progress = True
    for name, expression in raw.items():
        used = _unknowns(expression, state_names)
        if resolved_states:
            expression = expression.xreplace(resolved_states).doit()
        for state in used:
            support[name] |= rate_support[state]
        raw[name] = expression

    # Unknowns left (sources declared unknown, states that are not integrals of measured
    # signals) are eliminated by combining relations where they enter linearly.
    unknown_names = state_names | {e.id for e in model.elements
                                   if e.family is Family.SOURCE
                                   and not e.attrs.get("known", True)}
    order = {d: i for i, d in enumerate(detectors)}
    active = dict(raw)
    combined: dict[str, list[str]] = {d: [] for d in detectors}
    no_arr: dict[str, str] = {}
    for atom in sorted({a for e in active.values() for a in _unknowns(e, unknown_names)},
                       key=sympy.default_sort_key):
        holders = sorted((d for d, e in active.items() if e.has(atom)), key=order.__getitem__)
        if not holders:
            continue
        linear = [d for d in holders if not sympy.diff(active[d], atom).has(atom)
                  and not _unknowns(sympy.diff(active[d], atom), unknown_names)]
        if len(linear) < len(holders) or len(holders) == 1:
            for d in holders:
                no_arr[d] = f"its relation depends on the unknown {atom.func.__name__}"
                del active[d]
            continue
        pivot, *others = holders
        pivot_coefficient = sympy.diff(active[pivot], atom)
        for d in others:
            coefficient = sympy.diff(active[d], atom)
            active[d] = sympy.expand(pivot_coefficient * active[d] - coefficient * active[pivot])
            support[d] |= support[pivot]
            combined[d] += [pivot, *combined[pivot]]
        no_arr[pivot] = (f"its relation was used to eliminate the unknown "
                         f"{atom.func.__name__} from the ARR of {', '.join(others)}")
        del active[pivot]
    for d, expression in list(active.items()):
        if sympy.expand(expression) == 0:
            no_arr[d] = "its relation is identically zero (no redundancy)"
            del active[d]

    values_num = model.parameter_values
    arrs = []
    for name in detectors:
        if name not in active:
            continue
        expression = _normalise(sympy.expand(active[name]), signal(name), values_num)
        arrs.append(ARR(
            detector=name,
            expression=expression,
            kind="static" if name in kept else "dynamic",
            elements=tuple(e.id for e in model.elements if e.id in support[name]
                           and e.family is not Family.JUNCTION),
            integrals=expression.has(sympy.Integral),
            combined=tuple(combined[name]),
        ))
    for name, reason in no_arr.items():
        warnings.append(f"detector '{name}' gives no ARR: {reason}")
    for offset in offsets:
        if not offset.exact:
            warnings.append(f"the state {offset.state} of '{offset.element}' is an integral of "
                            "measured signals: the ARRs that use it depend on its unknown "
                            "initial condition")
    return ARRSet(
        model=model, dual=dual, causality=causality,
        outputs=tuple(signal(d) for d in detectors),
        inputs=tuple(signal(u) for u in model.inputs),
        arrs=tuple(arrs), no_arr=dict(sorted(no_arr.items(), key=lambda kv: order[kv[0]])),
        offsets=tuple(offsets), warnings=tuple(warnings),
    )


def _junction_variable(model: Model, causality: CausalAssignment, junction: str
                       ) -> sympy.Symbol:
    element = model.by_id[junction]
    bonds = model.power_bonds_of(junction)
    if element.type.name == "1":
        strong = next(b for b in bonds if not causality.effort_in(b.index, junction))
        return flow_symbol(strong.index)
    strong = next(b for b in bonds if causality.effort_in(b.index, junction))
    return effort_symbol(strong.index)


__all__ = ["ARR", "ARRSet", "StorageOffset", "derive_arrs", "dualise", "signal", "state_symbol"]
