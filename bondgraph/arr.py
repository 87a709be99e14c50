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
import functools
from collections.abc import Mapping
from dataclasses import dataclass

import networkx as nx
import sympy

from .causality import DERIVATIVE, INTEGRAL, CausalAssignment, assign_causality
from .elements import ELEMENT_TYPES, Assign, AssignRate, Family, Law, Rate
from .equations import (
    common_variable,
    effort_symbol,
    element_relations,
    flow_symbol,
    state_symbol,
)
from .errors import ModelError, Problem
from .model import TIME, Bond, Element, Model
from .resolve import DerivativeLoopError, resolve


@functools.lru_cache(maxsize=65536)
def signal(name: str) -> sympy.Expr:
    """The function of time ``name(t)`` standing for a measured or known signal.

    Memoised only because building a sympy function class is slow; the value is
    immutable and depends on ``name`` alone.
    """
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


def _supports(graph: nx.DiGraph, owners: Mapping[sympy.Symbol, str]
              ) -> dict[sympy.Symbol, frozenset[str]]:
    """For every variable, the elements whose relations it is computed from."""
    supports: dict[sympy.Symbol, frozenset[str]] = {}
    condensed = nx.condensation(graph)
    for component in nx.topological_sort(condensed):
        members = condensed.nodes[component]["members"]
        found = {owners[m] for m in members if m in owners}
        for predecessor in condensed.predecessors(component):
            found |= supports[next(iter(condensed.nodes[predecessor]["members"]))]
        for m in members:
            supports[m] = frozenset(found)
    return supports


def _normalise(expression: sympy.Expr, own: sympy.Expr, values: Mapping[sympy.Symbol, float]
               ) -> sympy.Expr:
    """Make the highest derivative of the own output have a positive coefficient."""
    candidates = [d for d in expression.atoms(sympy.Derivative) if d.expr == own]
    order = max((d.derivative_count for d in candidates), default=0)
    atom = next((d for d in candidates if d.derivative_count == order), own)
    if not expression.has(atom):
        return expression
    coefficient = sympy.diff(expression, atom)
    numbers = {s: sympy.Float(values[s]) for s in coefficient.free_symbols if s in values}
    try:
        sample = coefficient.xreplace(numbers).subs(
            {f: 0.1 for f in coefficient.atoms(sympy.Function)}).evalf()
        negative = bool(sample.is_number and sample < 0)
    except TypeError:
        negative = False
    return -expression if negative else expression


@dataclass(frozen=True)
class _Inversion:
    """The dual model, its causality and every bond variable resolved."""

    dual: Model
    causality: CausalAssignment
    kept: frozenset[str]
    relations: tuple
    values: Mapping[sympy.Symbol, sympy.Expr]
    graph: nx.DiGraph
    owners: Mapping[sympy.Symbol, str]
    loops: tuple
    switched: tuple[str, ...]


def _invert(model: Model) -> _Inversion:
    """Dualise, assign derivative causality and resolve, with two fall-backs.

    A detector that cannot be dualised (its junction's variable is already imposed)
    stays a detector and gives a static relation. Storage whose derivative causality
    puts a derivative inside an algebraic loop is given integral causality instead.
    """
    detectors = [d.id for d in model.detectors]
    kept: frozenset[str] = frozenset()
    integral: dict[str, str] = {}
    for _ in range(len(model.elements) + len(detectors) + 1):
        dual = dualise(model, kept)
        causality = assign_causality(dual, storage=DERIVATIVE, prefer=integral,
                                     optional=frozenset(d for d in detectors if d not in kept))
        if causality.skipped:
            kept |= frozenset(causality.skipped)
            continue
        relations = tuple(element_relations(dual, causality))
        states = {r.state: signal(r.state.name) for r in relations if isinstance(r, Rate)}
        assignments: dict[sympy.Symbol, sympy.Expr] = {}
        owners: dict[sympy.Symbol, str] = {}
        special = {}
        for relation in relations:
            if isinstance(relation, Assign | AssignRate):
                assignments[relation.target] = relation.expression.xreplace(states)
                owners[relation.target] = relation.element
            if isinstance(relation, AssignRate):
                special[relation.target] = lambda value: sympy.diff(value, TIME)
        try:
            resolution = resolve(assignments, owners, special)
        except DerivativeLoopError as exc:
            culprits = [e for e in exc.elements
                        if causality.storage.get(e) == DERIVATIVE and e not in integral]
            if not culprits:
                raise
            integral.update({e: INTEGRAL for e in culprits})
            continue
        graph = nx.DiGraph()
        for target, expression in assignments.items():
            graph.add_node(target)
            graph.add_edges_from((s, target) for s in expression.free_symbols
                                 if s in assignments)
        return _Inversion(dual, causality, kept, relations, resolution.values, graph, owners,
                          resolution.loops, tuple(integral))
    raise AssertionError("causality inversion did not settle")  # each pass adds a fall-back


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
    inversion = _invert(model)
    dual, causality, kept = inversion.dual, inversion.causality, inversion.kept
    values = inversion.values
    notes = [f"detector '{d}' cannot be dualised (its junction's variable is already imposed): "
             "it gives a static ARR, measured value minus prediction" for d in detectors
             if d in kept]
    notes += [f"{model.by_id[e].type.name} '{e}' takes integral causality: in derivative "
              "causality its derivative would be part of an algebraic loop"
              for e in inversion.switched]
    supports = _supports(inversion.graph, inversion.owners)

    def support_of(variable: sympy.Symbol) -> set[str]:
        return set(supports.get(variable, frozenset()))

    warnings: list[str] = [*causality.warnings, *notes]
    for loop in inversion.loops:
        warnings.append(f"algebraic loop through {', '.join(loop.elements)} solved symbolically")

    # One relation per detector, with its structural support.
    relations: dict[str, sympy.Expr] = {}
    support: dict[str, set[str]] = {}
    for sensor in model.detectors:
        (bond,) = dual.bonds_of[sensor.id]
        if sensor.id not in kept:
            variable = effort_symbol(bond.index) if sensor.type.name == "Df" \
                else flow_symbol(bond.index)
            relations[sensor.id] = values.get(variable, variable)
        else:
            variable = common_variable(dual, causality, bond.other(sensor.id))
            measured = signal(sensor.id)
            if sensor.measures in ("displacement", "momentum"):
                measured = sympy.Derivative(measured, TIME)
            relations[sensor.id] = measured - values.get(variable, variable)
        support[sensor.id] = support_of(variable) | {sensor.id}

    # Storage left in integral causality: a state whose rate is known is its integral
    # (exact when the rate is a derivative of measured signals); the others stay unknown.
    rates = {signal(r.state.name): (r.element, r.variable) for r in inversion.relations
             if isinstance(r, Rate)}
    state_names = {state.func.__name__ for state in rates}
    parameters = {p.name: p for p in model.parameters}
    offsets: list[StorageOffset] = []
    known_states: dict[sympy.Expr, sympy.Expr] = {}
    state_rates = {state: values.get(variable, variable) for state, (_, variable) in
                   rates.items()}
    state_support = {state: support_of(variable) | {element}
                     for state, (element, variable) in rates.items()}
    changed = True
    while changed:
        changed = False
        for state in [s for s in state_rates if s not in known_states]:
            rate = _replace(state_rates[state], known_states)
            if _unknowns(rate, state_names - {s.func.__name__ for s in known_states}):
                continue
            antiderivative, exact = _integrate(rate)
            name = state.func.__name__
            declared = parameters.get(f"{name}_offset")
            offsets.append(StorageOffset(rates[state][0], name, antiderivative,
                                         f"{name}_offset", declared.value if declared else 0.0,
                                         exact))
            known_states[state] = antiderivative + (model.symbols[declared.name] if declared
                                                    else 0)
            changed = True
    for name, expression in relations.items():
        for state in _unknowns(expression, state_names):
            support[name] |= state_support[state]
        relations[name] = _replace(expression, known_states)

    # Unknowns (sources declared unknown, states that are not integrals of measured
    # signals) are eliminated by solving a relation for them and substituting.
    unknown_sources = {e.id for e in model.elements
                       if e.family is Family.SOURCE and not e.attrs.get("known", True)}
    pool: dict[str, sympy.Expr] = dict(relations)
    owner_of: dict[str, str] = {d: d for d in detectors}
    for state in state_rates:
        if state not in known_states:
            key = f"state {state.func.__name__}"
            pool[key] = sympy.Derivative(state, TIME) - _replace(state_rates[state],
                                                                 known_states)
            owner_of[key] = ""
            support[key] = set(state_support[state])
    order = {d: i for i, d in enumerate(detectors)}
    combined: dict[str, list[str]] = {d: [] for d in detectors}
    no_arr: dict[str, str] = {}
    unknown_names = (state_names - {s.func.__name__ for s in known_states}) | unknown_sources
    for atom in sorted({a for e in pool.values() for a in _unknowns(e, unknown_names)},
                       key=sympy.default_sort_key):
        holders = [k for k, e in pool.items() if e.has(atom)]
        if not holders:
            continue
        solver = next((k for k in holders if _solvable(pool[k], atom, unknown_names)), None)
        if solver is None:
            for k in holders:
                if owner_of[k]:
                    no_arr[owner_of[k]] = (f"its relation depends on the unknown "
                                           f"{atom.func.__name__}, which bgc cannot eliminate")
                del pool[k]
            continue
        solution = sympy.solve(pool[solver], atom)[0]
        consumer = owner_of[solver]
        del pool[solver]
        takers = []
        for k in holders:
            if k == solver:
                continue
            pool[k] = _replace(pool[k], {atom: solution})
            support[k] |= support[solver]
            if not owner_of[k] and consumer:
                owner_of[k], consumer = consumer, ""  # the state's equation becomes its ARR
            takers.append(owner_of[k] or k)
            if owner_of[k] and owner_of[solver] and owner_of[solver] != owner_of[k]:
                combined[owner_of[k]].append(owner_of[solver])
        if consumer:
            no_arr[consumer] = (
                f"its relation was used to eliminate the unknown {atom.func.__name__} from "
                f"{', '.join(t for t in takers if t)}" if any(takers) else
                f"its relation depends on the unknown {atom.func.__name__}, which no other "
                "relation contains")
    active = {owner_of[k]: e for k, e in pool.items() if owner_of[k]
              and not _unknowns(e, unknown_names)}
    for k in pool:
        if owner_of[k] and owner_of[k] not in active and owner_of[k] not in no_arr:
            no_arr[owner_of[k]] = "its relation keeps an unknown"
    for d, expression in list(active.items()):
        active[d] = _tidy(expression)
        if active[d] == 0:
            no_arr[d] = "its relation is identically zero (no redundancy)"
            del active[d]

    arrs = []
    arr_support = {owner_of[k]: support[k] for k in pool if owner_of[k]}
    element_order = {e.id: i for i, e in enumerate(model.elements)}
    for name in detectors:
        if name not in active:
            continue
        expression = _normalise(active[name], signal(name),
                                model.parameter_values)
        arrs.append(ARR(
            detector=name,
            expression=expression,
            kind="static" if name in kept else "dynamic",
            elements=tuple(sorted((e for e in arr_support[name]
                                   if model.by_id[e].family is not Family.JUNCTION),
                                  key=element_order.__getitem__)),
            integrals=expression.has(sympy.Integral),
            combined=tuple(dict.fromkeys(combined[name])),
        ))
    for name, reason in sorted(no_arr.items(), key=lambda kv: order[kv[0]]):
        warnings.append(f"detector '{name}' gives no ARR: {reason}")
    for offset in offsets:
        if not offset.exact:
            warnings.append(f"the state {offset.state} of '{offset.element}' is an integral of "
                            "measured or known signals: the ARRs that use it depend on its "
                            "unknown initial condition")
    return ARRSet(
        model=model, dual=dual, causality=causality,
        outputs=tuple(signal(d) for d in detectors),
        inputs=tuple(signal(u) for u in model.inputs),
        arrs=tuple(arrs), no_arr=dict(sorted(no_arr.items(), key=lambda kv: order[kv[0]])),
        offsets=tuple(offsets), warnings=tuple(warnings),
    )


def _replace(expression: sympy.Expr, values: Mapping[sympy.Expr, sympy.Expr]) -> sympy.Expr:
    """Substitute functions of time (and so their derivatives) and evaluate derivatives."""
    present = {f: values[f] for f in expression.atoms(sympy.Function) if f in values}
    if not present:
        return expression
    replaced = expression.xreplace(present)
    stale = {d: d.doit(integrals=False) for d in replaced.atoms(sympy.Derivative)
             if not isinstance(d.expr, sympy.core.function.AppliedUndef)}
    return replaced.xreplace(stale) if stale else replaced


def _tidy(expression: sympy.Expr) -> sympy.Expr:
    """Expand, keeping each integral whole (its integrand expanded on its own)."""
    integrals = sorted(expression.atoms(sympy.Integral), key=sympy.default_sort_key)
    if not integrals:
        return sympy.expand(expression)
    placeholders = {i: sympy.Dummy(f"integral{k}") for k, i in enumerate(integrals)}
    expanded = sympy.expand(expression.xreplace(placeholders))
    return expanded.xreplace({d: sympy.Integral(sympy.expand(i.function), *i.limits)
                              for i, d in placeholders.items()})


def _solvable(expression: sympy.Expr, atom: sympy.Expr, unknowns: set[str]) -> bool:
    """Whether ``expression`` is linear in ``atom`` (no derivative of it) with a known slope."""
    if any(d.expr == atom for d in expression.atoms(sympy.Derivative)):
        return False
    slope = sympy.diff(expression, atom)
    return slope != 0 and not slope.has(atom) and not _unknowns(slope, unknowns)


__all__ = ["ARR", "ARRSet", "StorageOffset", "derive_arrs", "dualise", "signal", "state_symbol"]
