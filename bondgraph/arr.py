"""Analytical redundancy relations by causality inversion (CIM).

:func:`derive_arrs` dualises the detectors (a flow detector becomes a source of
its measured flow, an effort detector a source of its measured effort, and a
displacement or momentum detector a source of the derivative of its
measurement), assigns causality preferring derivative causality for storage,
resolves every bond variable along the causal paths into measured outputs,
known inputs, their derivatives and parameters, and reads one ARR per
dualised detector from the balance of its junction: the effort (flow) the
detector would have to supply, which is zero in a healthy system.

Which detectors are dualised, when they compete for a junction's variable, and which
relation eliminates each unknown, are chosen by comparing the candidates' ARRs (the most
ARRs, of form (8), without unknown integration constants, of the lowest order); the choice
depends on the model's names, not on the order of its lines. Every element's additive fault
signal is carried through the derivation, so each ARR is also known as a function of the
faults, and the fault signature matrix is its real sensitivity
(:mod:`bgc.bondgraph.sensitivity`).

Signals are functions of time: detector ``y1`` measures ``y1(t)``, input ``u`` is
``u(t)``; a named signal of the model (``theta_l``) is the output of its detector.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import re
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
from .sensitivity import UNDECIDED, fault_signal, faults_in, sensitivities, without_faults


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
        The elements the ARR is sensitive to (in file order): those whose fault signal
        :func:`~bgc.bondgraph.sensitivity.fault_signal` it depends on, or may depend on
        (``undecided``). Junctions have no fault and never appear.
    integrals : bool
        Whether the ARR keeps an integral of measured signals (an unknown initial
        condition).
    combined : tuple of str
        Detectors whose relations were combined into this one to eliminate unknowns.
    with_faults : sympy.Expr or None
        The same relation with every element's additive fault signal in it
        (``expression`` is this with the faults at zero).
    undecided : tuple of str
        Elements of ``elements`` for which sensitivity could be neither proven nor
        disproven (see :func:`~bgc.bondgraph.sensitivity.sensitivity`).
    """

    detector: str
    expression: sympy.Expr
    kind: str
    elements: tuple[str, ...]
    integrals: bool = False
    combined: tuple[str, ...] = ()
    with_faults: sympy.Expr | None = None
    undecided: tuple[str, ...] = ()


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


#: An ARRSet to fill with :func:`dataclasses.replace`.
_EMPTY = ARRSet(None, None, None, (), (), (), {}, (), ())  # type: ignore[arg-type]


def _substitution(model: Model) -> dict[sympy.Symbol, sympy.Expr]:
    """Model symbols -> functions of time: inputs, signals (their detectors' outputs)."""
    mapping: dict[sympy.Symbol, sympy.Expr] = {model.symbols[u]: signal(u) for u in model.inputs}
    for detector in model.detectors:
        if detector.signal is not None:
            mapping[model.symbols[detector.signal]] = signal(detector.id)
    return mapping


def _map_attrs(
    attrs: Mapping[str, object], mapping: Mapping[sympy.Symbol, sympy.Expr]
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
            elements.append(
                Element(
                    element.id,
                    ELEMENT_TYPES[kind],
                    f"dual {element.type.name}",
                    {field: measured, "known": True},
                    element.line,
                )
            )
            continue
        attrs = _map_attrs(element.attrs, mapping)
        if element.family is Family.SOURCE and not attrs.get("known", True):
            field = "effort" if element.type.name == "Se" else "flow"
            attrs[field] = signal(element.id)
        elements.append(dataclasses.replace(element, attrs=attrs))
    bonds = []
    for bond in model.bonds:
        detector = next(
            (e for e in (bond.head, bond.tail) if model.by_id[e].family is Family.DETECTOR), None
        )
        if detector is not None and detector not in keep:
            bond = Bond(bond.index, detector, bond.other(detector), True, bond.line)
        bonds.append(bond)
    return dataclasses.replace(model, elements=tuple(elements), bonds=tuple(bonds), warnings=())


def _with_faults(dual: Model) -> Model:
    """The dual model with the fault signals of sources, dualised detectors and two-ports.

    A source's value (a dualised detector's reading) gains ``fault[e](t)``; a TF's or GY's
    modulus becomes ``modulus + fault[e](t)``. Resistors and storage get theirs on their
    causal output, in :func:`_invert` (where causality is known).
    """
    elements = []
    for element in dual.elements:
        attrs = dict(element.attrs)
        fault = fault_signal(element.id)
        if element.family is Family.SOURCE:
            field = "effort" if element.type.name == "Se" else "flow"
            value = attrs[field]
            if element.written_type.startswith("dual ") and isinstance(value, sympy.Derivative):
                attrs[field] = value + sympy.Derivative(fault, TIME)  # y' read as (y + f)'
            else:
                attrs[field] = value + fault
        elif element.family is Family.TWO_PORT:
            attrs["modulus"] = attrs["modulus"] + fault
        else:
            elements.append(element)
            continue
        elements.append(dataclasses.replace(element, attrs=attrs))
    return dataclasses.replace(dual, elements=tuple(elements))


def _integrate_with_faults(expression: sympy.Expr) -> tuple[sympy.Expr, sympy.Expr, bool]:
    """(antiderivative of the healthy part, of the fault part, whether the healthy one is
    exact): faults never make an integration constant unknown."""
    healthy = without_faults(expression)
    antiderivative, exact = _integrate(healthy)
    faulty = sympy.expand(expression - healthy)
    if faulty == 0:
        return antiderivative, sympy.Integer(0), exact
    # A term that is a constant times a fault (or its derivative) is integrated on its own,
    # so that each fault's integral is a plain factor of the ARR (see
    # bgc.bondgraph.sensitivity); the rest stays under one integral, which vanishes
    # exactly when the faults are set to zero.
    parts, rest = [], []
    for term in sympy.Add.make_args(faulty):
        constant, varying = term.as_independent(TIME, as_Add=False)
        is_fault = varying.expr if isinstance(varying, sympy.Derivative) else varying
        if faults_in(is_fault) and isinstance(is_fault, sympy.core.function.AppliedUndef):
            parts.append(constant * _integrate(varying)[0])
        else:
            rest.append(term)
    if rest:
        parts.append(sympy.Integral(sympy.Add(*rest), TIME))
    return antiderivative, sympy.Add(*parts), exact


def _proportional(rate: sympy.Expr, prediction: sympy.Expr) -> sympy.Expr | None:
    """A constant c such that ``rate - c * prediction`` has an exact antiderivative in t
    (both taken without faults), or None."""
    inexact_rate = _inexact(without_faults(rate))
    inexact_prediction = _inexact(without_faults(prediction))
    if inexact_prediction == 0 or inexact_rate == 0:
        return None
    factor = sympy.cancel(inexact_rate / inexact_prediction)
    if (
        factor == 0
        or factor.has(TIME)
        or sympy.expand(inexact_rate - factor * inexact_prediction) != 0
    ):
        return None
    return factor


def _inexact(expression: sympy.Expr) -> sympy.Expr:
    """The terms of ``expression`` that :func:`_integrate` cannot integrate exactly."""
    antiderivative, exact = _integrate(expression)
    if exact:
        return sympy.Integer(0)
    return sympy.Add(
        *(i.function for i in sympy.Add.make_args(antiderivative) if isinstance(i, sympy.Integral))
    )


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


def _supports(
    graph: nx.DiGraph, owners: Mapping[sympy.Symbol, str]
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


def _normalise(
    expression: sympy.Expr, own: sympy.Expr, values: Mapping[sympy.Symbol, float]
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
        sample = (
            coefficient.xreplace(numbers)
            .subs({f: 0.1 for f in coefficient.atoms(sympy.Function)})
            .evalf()
        )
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


def _invert(model: Model, faults: bool = True, keep: frozenset[str] = frozenset()) -> _Inversion:
    """Dualise, assign derivative causality and resolve, with two fall-backs.

    With ``faults``, every element's fault signal is in the relations (see
    :func:`derive_arrs`). A detector that cannot be dualised (its junction's variable is
    already imposed) stays a detector and gives a static relation. Storage whose
    derivative causality puts a derivative inside an algebraic loop is given integral
    causality instead. The detectors in ``keep`` are not dualised.
    """
    detectors = [d.id for d in model.detectors]
    kept: frozenset[str] = keep
    integral: dict[str, str] = {}
    for _ in range(len(model.elements) + len(detectors) + 1):
        dual = dualise(model, kept)
        causality = assign_causality(
            dual,
            storage=DERIVATIVE,
            prefer=integral,
            optional=frozenset(d for d in detectors if d not in kept),
        )
        if causality.skipped:
            kept |= frozenset(causality.skipped)
            continue
        relations = tuple(element_relations(_with_faults(dual) if faults else dual, causality))
        states = {r.state: signal(r.state.name) for r in relations if isinstance(r, Rate)}
        assignments: dict[sympy.Symbol, sympy.Expr] = {}
        owners: dict[sympy.Symbol, str] = {}
        special = {}
        one_ports = {
            e.id for e in dual.elements if faults and e.family in (Family.STORAGE, Family.RESISTOR)
        }
        for relation in relations:
            if isinstance(relation, Assign):
                expression = relation.expression.xreplace(states)
                if relation.element in one_ports:  # the fault on the causal output
                    expression = expression + fault_signal(relation.element)
                assignments[relation.target] = expression
                owners[relation.target] = relation.element
            if isinstance(relation, AssignRate):
                assignments[relation.target] = relation.expression.xreplace(states)
                owners[relation.target] = relation.element
                fault = fault_signal(relation.element) if faults else sympy.Integer(0)
                special[relation.target] = lambda value, fault=fault: (
                    sympy.diff(value, TIME) + fault
                )
        try:
            resolution = resolve(assignments, owners, special)
        except DerivativeLoopError as exc:
            culprits = [
                e
                for e in exc.elements
                if causality.storage.get(e) == DERIVATIVE and e not in integral
            ]
            if not culprits:
                raise
            integral.update({e: INTEGRAL for e in culprits})
            continue
        graph = nx.DiGraph()
        for target, expression in assignments.items():
            graph.add_node(target)
            graph.add_edges_from((s, target) for s in expression.free_symbols if s in assignments)
        return _Inversion(
            dual,
            causality,
            kept,
            relations,
            resolution.values,
            graph,
            owners,
            resolution.loops,
            tuple(integral),
        )
    raise AssertionError("causality inversion did not settle")  # each pass adds a fall-back


def derive_arrs(model: Model, faults: bool = True) -> ARRSet:
    """Derive the ARRs of a model by causality inversion.

    Every element's additive fault signal (:func:`~bgc.bondgraph.sensitivity.fault_signal`)
    is carried through the derivation: on a resistor's or storage element's causal output,
    a source's value, a detector's reading, a TF's or GY's modulus. Each ARR is the result
    with the faults at zero; ``ARR.with_faults`` keeps them, and ``ARR.elements`` are the
    elements it is sensitive to (the rows of the fault signature matrix).

    Parameters
    ----------
    model : Model
    faults : bool
        Carry the fault signals (default). Without them the ARRs are the same, but the
        sensitivities are not known: every element of an ARR's structural support is listed
        as undecided.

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
    if not model.detectors:
        raise ModelError(
            [
                Problem(
                    model.file,
                    None,
                    "elements",
                    "the model has no detectors (De or Df): there is nothing to derive ARRs from",
                )
            ]
        )
    candidates = _dualisations(model)
    if len(candidates) == 1:
        return _derive(model, faults, candidates[0])
    best: tuple[tuple, ARRSet] | None = None
    for keep in candidates:  # in order of preference: the first of equals wins
        candidate = _derive(model, faults, keep)
        score = _score(candidate)
        if best is None or score < best[0]:
            best = (score, candidate)
    assert best is not None
    return best[1]


#: At most this many choices of which detectors to dualise are derived and compared.
MAX_CANDIDATES = 16


#: Up to this many detectors, every set of detectors that can be dualised together is found.
EXHAUSTIVE_DETECTORS = 8


def _dualisations(model: Model) -> list[frozenset[str]]:
    """The detectors to keep (not dualise) in each candidate derivation, best first.

    Detectors compete when imposing one's measurement fixes the variable another would
    impose: on the same junction, or through the junction structure (a GY between a
    0- and a 1-junction). With at most :data:`EXHAUSTIVE_DETECTORS` detectors every
    inclusion-minimal set to keep is found (by causality, on every subset); with more,
    detectors on the same junction are the groups, one of each dualised. Candidates are
    ranked by the fewest kept, then the fewest dualised displacement or momentum detectors
    (whose dual source is a derivative), then by ids: canonical, independent of the order
    of the file's lines; at most :data:`MAX_CANDIDATES` are returned.
    """
    ids = sorted(d.id for d in model.detectors)

    def integrating(dualised: set[str]) -> int:
        return sum(model.by_id[d].measures in ("displacement", "momentum") for d in dualised)

    if len(ids) <= EXHAUSTIVE_DETECTORS:
        found: list[frozenset[str]] = []
        for size in range(len(ids) + 1):
            for keep in itertools.combinations(ids, size):
                kept = frozenset(keep)
                if any(f <= kept for f in found):
                    continue
                causality = assign_causality(
                    dualise(model, kept), storage=DERIVATIVE, optional=frozenset(ids) - kept
                )
                if not causality.skipped:
                    found.append(kept)
        found.sort(key=lambda k: (len(k), integrating(set(ids) - k), sorted(k)))
        return found[:MAX_CANDIDATES]
    groups: dict[str, list[str]] = {}
    for detector in model.detectors:
        (bond,) = model.bonds_of[detector.id]
        groups.setdefault(bond.other(detector.id), []).append(detector.id)
    ranked = [
        sorted(members, key=lambda d: (integrating({d}), d))
        for _, members in sorted(groups.items())
        if len(members) > 1
    ]
    choices: list[tuple[str, ...]] = [()]
    for members in ranked:
        widened = [(*c, m) for c in choices for m in members]
        choices = widened if len(widened) <= MAX_CANDIDATES else [(*c, members[0]) for c in choices]
    competing = {d for members in ranked for d in members}
    return [frozenset(competing - set(chosen)) for chosen in choices]


def _score(arrs: ARRSet) -> tuple:
    """How good a candidate set of ARRs is (smaller is better): the most detectors with an
    ARR, then the most of form (8), then the fewest unknown integration constants, then the
    lowest derivative orders."""
    from .residuals import residual_form  # residuals builds on this module

    form = residual_form(arrs)
    orders = [_order(a.expression) for a in arrs.arrs]
    return (
        len(arrs.no_arr),
        len(form.not_of_form),
        sum(a.expression.has(sympy.Integral) for a in arrs.arrs),
        max(orders, default=0),
        sum(orders),
    )


def _order(expression: sympy.Expr) -> int:
    """The highest time derivative of any signal in an ARR."""
    return max((int(d.derivative_count) for d in expression.atoms(sympy.Derivative)), default=0)


def _derive(model: Model, faults: bool, keep: frozenset[str]) -> ARRSet:
    """The ARRs of one choice of detectors not to dualise (see :func:`derive_arrs`)."""
    detectors = [d.id for d in model.detectors]
    inversion = _invert(model, faults, keep)
    no_fault = sympy.Integer(0)
    dual, causality, kept = inversion.dual, inversion.causality, inversion.kept
    values = inversion.values
    notes = [
        f"detector '{d}' cannot be dualised (its junction's variable is already imposed): "
        "it gives a static ARR, measured value minus prediction"
        for d in detectors
        if d in kept
    ]
    switched = {
        e: f"{model.by_id[e].type.name} '{e}' takes integral causality: in "
        "derivative causality its derivative would be part of an algebraic loop"
        for e in inversion.switched
    }
    supports = _supports(inversion.graph, inversion.owners)

    def support_of(variable: sympy.Symbol) -> set[str]:
        return set(supports.get(variable, frozenset()))

    warnings: list[str] = [w for w in causality.warnings if not _FORCED.match(w)] + notes
    for loop in inversion.loops:
        warnings.append(f"algebraic loop through {', '.join(loop.elements)} solved symbolically")

    # One relation per detector, with its structural support.
    relations: dict[str, sympy.Expr] = {}
    support: dict[str, set[str]] = {}
    for sensor in model.detectors:
        (bond,) = dual.bonds_of[sensor.id]
        if sensor.id not in kept:
            variable = (
                effort_symbol(bond.index) if sensor.type.name == "Df" else flow_symbol(bond.index)
            )
            relations[sensor.id] = values.get(variable, variable)
        else:
            variable = common_variable(dual, causality, bond.other(sensor.id))
            fault = fault_signal(sensor.id) if faults else no_fault
            measured = signal(sensor.id) + fault  # the reading, faulty
            if sensor.measures in ("displacement", "momentum"):
                measured = sympy.Derivative(signal(sensor.id), TIME) + (
                    sympy.Derivative(fault, TIME) if faults else no_fault
                )
            relations[sensor.id] = measured - values.get(variable, variable)
        support[sensor.id] = support_of(variable) | {sensor.id}

    # Storage left in integral causality: a state whose rate is known is its integral
    # (exact when the rate is a derivative of measured signals, or a constant times the
    # predicted rate of a measured displacement or momentum, whose integral is that
    # measurement); the others stay unknown.
    rates = {
        signal(r.state.name): (r.element, r.variable)
        for r in inversion.relations
        if isinstance(r, Rate)
    }
    state_names = {state.func.__name__ for state in rates}
    parameters = {p.name: p for p in model.parameters}
    offsets: list[StorageOffset] = []
    known_states: dict[sympy.Expr, sympy.Expr] = {}
    state_rates = {state: values.get(variable, variable) for state, (_, variable) in rates.items()}
    state_support = {
        state: support_of(variable) | {element} for state, (element, variable) in rates.items()
    }
    # Kept displacement and momentum detectors: reading y, static relation y' = prediction.
    measured_integrals = {
        sensor.id: values.get(v, v)
        for sensor in model.detectors
        if sensor.id in kept and sensor.measures in ("displacement", "momentum")
        for v in [common_variable(dual, causality, dual.bonds_of[sensor.id][0].other(sensor.id))]
    }
    changed = True
    while changed:
        changed = False
        for state in [s for s in state_rates if s not in known_states]:
            rate = _replace(state_rates[state], known_states)
            if _unknowns(rate, state_names - {s.func.__name__ for s in known_states}):
                continue
            antiderivative, fault_part, exact = _integrate_with_faults(rate)
            if not exact:
                for reader, prediction in sorted(measured_integrals.items()):
                    if _unknowns(prediction, state_names - {s.func.__name__ for s in known_states}):
                        continue
                    factor = _proportional(rate, prediction)
                    if factor is None:
                        continue
                    rest, rest_faults, exact = _integrate_with_faults(rate - factor * prediction)
                    if not exact:
                        continue
                    reading = signal(reader) + (fault_signal(reader) if faults else no_fault)
                    antiderivative = factor * signal(reader) + rest
                    fault_part = factor * (reading - signal(reader)) + rest_faults
                    state_support[state] |= support[reader]
                    break
            name = state.func.__name__
            declared = parameters.get(f"{name}_offset")
            offsets.append(
                StorageOffset(
                    rates[state][0],
                    name,
                    antiderivative,
                    f"{name}_offset",
                    declared.value if declared else 0.0,
                    exact,
                )
            )
            known_states[state] = (
                antiderivative + fault_part + (model.symbols[declared.name] if declared else 0)
            )
            changed = True
    for name, expression in relations.items():
        for state in _unknowns(expression, state_names):
            support[name] |= state_support[state]
        relations[name] = _replace(expression, known_states)

    # Unknowns (sources declared unknown, states that are not integrals of measured
    # signals) are eliminated by solving a relation for them and substituting.
    unknown_sources = {
        e.id for e in model.elements if e.family is Family.SOURCE and not e.attrs.get("known", True)
    }
    pool: dict[str, sympy.Expr] = dict(relations)
    owner_of: dict[str, str] = {d: d for d in detectors}
    for state in state_rates:
        if state not in known_states:
            key = f"state {state.func.__name__}"
            pool[key] = sympy.Derivative(state, TIME) - _replace(state_rates[state], known_states)
            owner_of[key] = ""
            support[key] = set(state_support[state])
    order = {d: i for i, d in enumerate(detectors)}
    unknown_names = (state_names - {s.func.__name__ for s in known_states}) | unknown_sources
    atoms = sorted(
        {a for e in pool.values() for a in _unknowns(e, unknown_names)}, key=sympy.default_sort_key
    )
    start = _Elimination(
        pool,
        owner_of,
        {k: frozenset(v) for k, v in support.items()},
        {d: () for d in detectors},
        {},
    )

    base = dataclasses.replace(
        _EMPTY,
        model=model,
        dual=dual,
        causality=causality,
        outputs=tuple(signal(d) for d in detectors),
        inputs=tuple(signal(u) for u in model.inputs),
    )

    def score(elimination: _Elimination) -> tuple:
        active = elimination.active(unknown_names)
        trial = [ARR(d, _tidy(without_faults(e)), "dynamic", ()) for d, e in active.items()]
        no_arr = {d: "" for d in detectors if d not in active}
        return _score(dataclasses.replace(base, arrs=tuple(trial), no_arr=no_arr))

    eliminated = _best_elimination(start, atoms, unknown_names, score)
    pool, owner_of = dict(eliminated.pool), dict(eliminated.owner_of)
    combined = eliminated.combined
    no_arr = dict(eliminated.no_arr)
    support = {k: set(v) for k, v in eliminated.support.items()}
    active = eliminated.active(unknown_names)
    for k in pool:
        if owner_of[k] and owner_of[k] not in active and owner_of[k] not in no_arr:
            no_arr[owner_of[k]] = "its relation keeps an unknown"
    faulty: dict[str, sympy.Expr] = {}
    for d, expression in list(active.items()):
        faulty[d] = _tidy(expression)
        active[d] = _healthy(faulty[d])
        if active[d] == 0:
            no_arr[d] = "its relation is identically zero (no redundancy)"
            del active[d]

    arrs = []
    arr_support = {owner_of[k]: support[k] for k in pool if owner_of[k]}
    element_order = {e.id: i for i, e in enumerate(model.elements)}
    for name in detectors:
        if name not in active:
            continue
        expression = _normalise(active[name], signal(name), model.parameter_values)
        with_faults = faulty[name] if expression == active[name] else -faulty[name]
        candidates = sorted(
            (e for e in arr_support[name] if model.by_id[e].family is not Family.JUNCTION),
            key=element_order.__getitem__,
        )
        sensitive = (
            sensitivities(with_faults, candidates)
            if faults
            else dict.fromkeys(candidates, UNDECIDED)
        )
        arrs.append(
            ARR(
                detector=name,
                expression=expression,
                kind="static" if name in kept else "dynamic",
                elements=tuple(e for e in candidates if sensitive[e] is not False),
                integrals=expression.has(sympy.Integral),
                combined=tuple(dict.fromkeys(combined[name])),
                with_faults=with_faults if faults else None,
                undecided=tuple(e for e in candidates if sensitive[e] is UNDECIDED),
            )
        )
    # Storage in a causality other than the preferred one matters only to the ARRs that use it.
    used = {e for a in arrs for e in a.elements}
    forced = {m.group(1): w for w in causality.warnings if (m := _FORCED.match(w))}
    warnings[:0] = [w for e, w in (*forced.items(), *switched.items()) if e in used]
    for name, reason in sorted(no_arr.items(), key=lambda kv: order[kv[0]]):
        warnings.append(f"detector '{name}' gives no ARR: {reason}")
    with_integrals = {e for a in arrs if a.integrals for e in a.elements}
    for offset in offsets:
        if not offset.exact and offset.element in with_integrals:
            warnings.append(
                f"the state {offset.state} of '{offset.element}' is an integral of "
                "measured or known signals: the ARRs that use it depend on its "
                "unknown initial condition"
            )
    return dataclasses.replace(
        base,
        arrs=tuple(arrs),
        no_arr=dict(sorted(no_arr.items(), key=lambda kv: order[kv[0]])),
        offsets=tuple(offsets),
        warnings=tuple(warnings),
    )


@dataclass(frozen=True)
class _Elimination:
    """The relations while unknowns are eliminated (one step returns a new value).

    ``pool`` maps a relation's key (a detector, or ``state x`` for the equation of an
    unknown state) to its expression; ``owner_of`` the key to the detector whose ARR it is
    (empty for a state equation not yet taken by one); ``support`` the key to the elements
    its relations come from; ``combined`` each detector to those whose relations were
    substituted into it; ``no_arr`` the detectors that gave their relation away, and why.
    """

    pool: Mapping[str, sympy.Expr]
    owner_of: Mapping[str, str]
    support: Mapping[str, frozenset[str]]
    combined: Mapping[str, tuple[str, ...]]
    no_arr: Mapping[str, str]

    def active(self, unknown_names: set[str]) -> dict[str, sympy.Expr]:
        """Detector -> its relation, for the relations left without unknowns."""
        return {
            self.owner_of[k]: e
            for k, e in self.pool.items()
            if self.owner_of[k] and not _unknowns(e, unknown_names)
        }

    def solvers(self, atom: sympy.Expr, unknown_names: set[str]) -> list[str]:
        """The relations that can be solved for ``atom``, in canonical order."""
        return [
            k
            for k in sorted(self.pool)
            if self.pool[k].has(atom) and _solvable(self.pool[k], atom, unknown_names)
        ]

    def eliminate(self, atom: sympy.Expr, solver: str | None) -> _Elimination:
        """Solve ``solver`` for ``atom`` and substitute into every other relation holding
        it; with no solver, drop the relations that hold it."""
        pool, owner_of, support = dict(self.pool), dict(self.owner_of), dict(self.support)
        combined, no_arr = dict(self.combined), dict(self.no_arr)
        holders = sorted(k for k, e in pool.items() if e.has(atom))
        if solver is None:
            for k in holders:
                if owner_of[k]:
                    no_arr[owner_of[k]] = (
                        f"its relation depends on the unknown "
                        f"{atom.func.__name__}, which bgc cannot eliminate"
                    )
                del pool[k]
            return _Elimination(pool, owner_of, support, combined, no_arr)
        solution = _solve_linear(pool[solver], atom)
        consumer = owner_of[solver]
        del pool[solver]
        takers = []
        for k in holders:
            if k == solver:
                continue
            pool[k] = _replace(pool[k], {atom: solution})
            support[k] = support[k] | support[solver]
            if not owner_of[k] and consumer:
                owner_of[k], consumer = consumer, ""  # the state's equation becomes its ARR
            takers.append(owner_of[k] or k)
            if owner_of[k] and owner_of[solver] and owner_of[solver] != owner_of[k]:
                combined[owner_of[k]] = (*combined[owner_of[k]], owner_of[solver])
        if consumer:
            no_arr[consumer] = (
                f"its relation was used to eliminate the unknown {atom.func.__name__} from "
                f"{', '.join(t for t in takers if t)}"
                if any(takers)
                else f"its relation depends on the unknown {atom.func.__name__}, which no other "
                "relation contains"
            )
        return _Elimination(pool, owner_of, support, combined, no_arr)


#: At most this many orders of elimination are compared.
MAX_ELIMINATIONS = 24


def _best_elimination(
    start: _Elimination, atoms: list[sympy.Expr], unknown_names: set[str], score
) -> _Elimination:
    """Eliminate ``atoms`` in turn, trying each relation that can be solved for each (up to
    :data:`MAX_ELIMINATIONS` complete sequences), and keep the best by ``score``; among
    equals, the first in canonical order."""
    found: list[_Elimination] = []

    def search(state: _Elimination, index: int) -> None:
        if index == len(atoms):
            found.append(state)
            return
        atom = atoms[index]
        if not any(e.has(atom) for e in state.pool.values()):
            search(state, index + 1)
            return
        solvers: list[str | None] = [*state.solvers(atom, unknown_names)] or [None]
        for k, solver in enumerate(solvers):
            if k and len(found) >= MAX_ELIMINATIONS:
                break
            search(state.eliminate(atom, solver), index + 1)

    search(start, 0)
    if len(found) == 1:
        return found[0]
    scores = [score(state) for state in found]
    return found[scores.index(min(scores))]  # the first of equals


#: A causality warning about one storage element: ``C 'spring' is forced into ...``.
_FORCED = re.compile(r"^\w+ '([^']+)' is forced into ")


def _replace(expression: sympy.Expr, values: Mapping[sympy.Expr, sympy.Expr]) -> sympy.Expr:
    """Substitute functions of time (and so their derivatives) and evaluate derivatives."""
    present = {f: values[f] for f in expression.atoms(sympy.Function) if f in values}
    if not present:
        return expression
    replaced = expression.xreplace(present)
    stale = {
        d: d.doit(integrals=False)
        for d in replaced.atoms(sympy.Derivative)
        if not isinstance(d.expr, sympy.core.function.AppliedUndef)
    }
    return replaced.xreplace(stale) if stale else replaced


def _tidy(expression: sympy.Expr) -> sympy.Expr:
    """Expand, keeping each integral whole (its integrand expanded on its own).

    The placeholders need no order: the result is rebuilt from the integrals themselves,
    and sympy orders the terms of a sum canonically.
    """
    integrals = expression.atoms(sympy.Integral)
    if not integrals:
        return sympy.expand(expression)
    placeholders = {i: sympy.Dummy("integral") for i in integrals}
    expanded = sympy.expand(expression.xreplace(placeholders))
    return expanded.xreplace(
        {
            d: i
            if isinstance(i.function, sympy.core.function.AppliedUndef)
            else sympy.Integral(sympy.expand(i.function), *i.limits)
            for i, d in placeholders.items()
        }
    )


def _healthy(expanded: sympy.Expr) -> sympy.Expr:
    """The relation of :func:`_tidy` form with its faults at zero, in the same form.

    Terms free of faults stay as they are and terms with a fault as a plain factor vanish;
    only the others (a fault inside a function or a denominator) are re-expanded.
    """
    kept, general = [], []
    for term in sympy.Add.make_args(expanded):
        if not faults_in(term):
            kept.append(term)
        elif not any(faults_in(f) for f in sympy.Mul.make_args(term) if not _is_fault_factor(f)):
            continue  # a plain fault factor: zero without faults
        else:
            general.append(term)
    healthy = sympy.Add(*kept)
    if general:
        healthy += _tidy(without_faults(sympy.Add(*general)))
    return healthy


def _is_fault_factor(factor: sympy.Expr) -> bool:
    """A fault signal, a derivative of one or an integral in t of one (zero with it)."""
    inner = factor
    while isinstance(inner, sympy.Derivative | sympy.Integral):
        inner = inner.args[0]
    return bool(faults_in(inner)) and isinstance(inner, sympy.core.function.AppliedUndef)


def _solve_linear(expression: sympy.Expr, atom: sympy.Expr) -> sympy.Expr:
    """The root in ``atom`` of an expression that :func:`_solvable` found linear in it.

    Written out rather than left to ``sympy.solve``, which simplifies the result and, with
    the fault signals in the relations, costs seconds per unknown.
    """
    placeholder = sympy.Dummy("unknown")
    linear = expression.xreplace({atom: placeholder})
    slope = sympy.diff(linear, placeholder)
    return sympy.cancel(-linear.xreplace({placeholder: 0}) / slope)


def _solvable(expression: sympy.Expr, atom: sympy.Expr, unknowns: set[str]) -> bool:
    """Whether ``expression`` is linear in ``atom`` (no derivative of it) with a known slope."""
    if any(d.expr == atom for d in expression.atoms(sympy.Derivative)):
        return False
    slope = sympy.diff(expression, atom)
    return slope != 0 and not slope.has(atom) and not _unknowns(slope, unknowns)


__all__ = ["ARR", "ARRSet", "StorageOffset", "derive_arrs", "dualise", "signal", "state_symbol"]
