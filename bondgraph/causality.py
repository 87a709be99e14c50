"""Causality assignment: the Sequential Causality Assignment Procedure (SCAP).

Sources first, then storage in its preferred causality (integral for state
equations, derivative for ARRs), then resistors in the causality their law is
written in, then any bond still free (loops of the junction structure); after
each choice the junction, TF and GY constraints are propagated. A storage choice
or resistor choice that leads to a conflict is undone and the other causality
tried; a source that leads to a conflict is a :class:`CausalityError` naming
the elements involved.

Causality is recorded per power bond as ``effort_to``: the element that
receives the effort on that bond (the causal stroke is at its end).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from .elements import ExactlyOne, Family, Fixed, Free, Storage
from .errors import CausalityError, Problem
from .model import Bond, Element, Model

INTEGRAL, DERIVATIVE = "integral", "derivative"
RESISTANCE, CONDUCTANCE = "resistance", "conductance"


@dataclass(frozen=True)
class CausalAssignment:
    """The causal strokes of a bond graph.

    Attributes
    ----------
    effort_to : mapping of int to str
        Power bond index -> id of the element that receives effort on it.
    origin : mapping of int to str
        Power bond index -> the element whose choice (or fixed causality) set it.
    storage : mapping of str to str
        Storage id -> ``"integral"`` or ``"derivative"``.
    resistors : mapping of str to str
        Resistor id -> ``"resistance"`` (receives flow) or ``"conductance"``.
    arbitrary : tuple of int
        Bonds of the junction structure whose causality had to be chosen freely.
    skipped : tuple of str
        Optional sources that could not be imposed (see :func:`assign_causality`).
    warnings : tuple of str
    """

    effort_to: Mapping[int, str]
    origin: Mapping[int, str]
    storage: Mapping[str, str]
    resistors: Mapping[str, str]
    arbitrary: tuple[int, ...] = ()
    warnings: tuple[str, ...] = ()
    skipped: tuple[str, ...] = ()

    def effort_in(self, bond: int, element: str) -> bool:
        """Whether ``element`` receives effort on ``bond``."""
        return self.effort_to[bond] == element


class _Conflict(Exception):
    def __init__(self, message: str, elements: tuple[str, ...], line: int | None):
        super().__init__(message)
        self.message = message
        self.elements = elements
        self.line = line


@dataclass
class _Scap:
    """Mutable working state of one SCAP run (never escapes :func:`assign_causality`)."""

    model: Model
    effort_to: dict[int, str] = field(default_factory=dict)
    origin: dict[int, str] = field(default_factory=dict)
    trail: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.bonds: dict[int, Bond] = {b.index: b for b in self.model.bonds if b.power}
        self.ports: dict[str, tuple[Bond, ...]] = {
            e.id: self.model.power_bonds_of(e.id) for e in self.model.elements
        }

    # --- assignment with undo --------------------------------------------------------

    def set(self, bond: Bond, effort_to: str, origin: str, worklist: list[str]) -> None:
        current = self.effort_to.get(bond.index)
        if current == effort_to:
            return
        if current is not None:
            first = self.origin[bond.index]
            raise _Conflict(self.describe_bond(bond, first, current, origin, effort_to),
                            (first, origin), bond.line)
        self.effort_to[bond.index] = effort_to
        self.origin[bond.index] = origin
        self.trail.append(bond.index)
        worklist.extend((bond.tail, bond.head))

    def undo(self, mark: int) -> None:
        while len(self.trail) > mark:
            index = self.trail.pop()
            del self.effort_to[index]
            del self.origin[index]

    def choose(self, element: Element, bond: Bond, effort_in: bool) -> None:
        """Set one bond of ``element`` and propagate; on conflict, undo and re-raise."""
        mark = len(self.trail)
        worklist: list[str] = []
        try:
            self.set(bond, element.id if effort_in else bond.other(element.id), element.id,
                     worklist)
            self.propagate(worklist, element.id)
        except _Conflict:
            self.undo(mark)
            raise

    # --- propagation -------------------------------------------------------------------

    def propagate(self, worklist: list[str], origin: str) -> None:
        by_id = self.model.by_id
        while worklist:
            element = by_id[worklist.pop()]
            rule = element.type.causality
            if isinstance(rule, ExactlyOne):
                self.exactly_one(element, rule, origin, worklist)

    def exactly_one(self, element: Element, rule: ExactlyOne, origin: str,
                    worklist: list[str]) -> None:
        ports = self.ports[element.id]
        true, unknown = [], []
        for position, bond in enumerate(ports):
            to = self.effort_to.get(bond.index)
            if to is None:
                unknown.append((position, bond))
            elif (to == element.id) == rule.literal(position):
                true.append(bond)
        if len(true) > 1 or (not true and not unknown):
            raise _Conflict(self.describe(element, true), self.culprits(element, true),
                            element.line)
        if len(true) == 1:
            for position, bond in unknown:
                effort_in = not rule.literal(position)
                self.set(bond, element.id if effort_in else bond.other(element.id), origin,
                         worklist)
        elif len(unknown) == 1:
            position, bond = unknown[0]
            effort_in = rule.literal(position)
            self.set(bond, element.id if effort_in else bond.other(element.id), origin, worklist)

    def describe_bond(self, bond: Bond, first: str, current: str, second: str,
                      wanted: str) -> str:
        by_id = self.model.by_id
        junctions = [by_id[e] for e in (bond.head, bond.tail)
                     if by_id[e].family is Family.JUNCTION]
        if junctions:
            junction = junctions[0]
            what = "effort" if junction.type.name == "0" else "flow"
            return (f"causal conflict between '{first}' and '{second}' at "
                    f"{junction.type.name}-junction '{junction.id}' (bond {bond.index} "
                    f"'{bond}'): both determine its {what}")
        return (f"causal conflict between '{first}' and '{second}' on bond {bond.index} "
                f"'{bond}': '{first}' needs '{current}' to receive the effort, '{second}' "
                f"needs '{wanted}' to")

    def culprits(self, element: Element, true: list[Bond]) -> tuple[str, ...]:
        bonds = true if true else list(self.ports[element.id])
        return tuple(dict.fromkeys(self.origin[b.index] for b in bonds))

    def describe(self, element: Element, true: list[Bond]) -> str:
        names = " and ".join(f"'{o}'" for o in self.culprits(element, true))
        kind = element.type.name
        if kind in ("0", "1"):
            what = "effort" if kind == "0" else "flow"
            if true:
                return (f"causal conflict at {kind}-junction '{element.id}': its {what} is "
                        f"imposed both by {names}")
            return (f"causal conflict at {kind}-junction '{element.id}': nothing can impose "
                    f"its {what}; every bond's causality is set by {names}")
        return (f"causal conflict at {kind} '{element.id}': the causality of its two ports "
                f"set by {names} is not allowed for a {kind}")


def _law_prefers_effort_in(element: Element) -> bool:
    """Whether a resistor's law is written as f = g(e) (it then prefers to receive effort)."""
    law = element.attrs["law"]
    return getattr(law, "output", "e") == "f"


def assign_causality(model: Model, storage: str = INTEGRAL,
                     optional: frozenset[str] = frozenset(),
                     prefer: Mapping[str, str] | None = None) -> CausalAssignment:
    """Assign causality to every power bond of ``model`` with SCAP.

    Parameters
    ----------
    model : Model
    storage : {"integral", "derivative"}
        The preferred causality of storage elements.
    optional : frozenset of str
        Sources imposed after all the others and skipped, not reported, when they
        conflict (the dualised detectors of causality inversion). Skipped sources are
        listed in ``skipped``; their bonds are then left to the later phases, so a
        caller that skips some should remove them and assign again.
    prefer : mapping of str to str, optional
        Storage id -> preferred causality, overriding ``storage`` for that element.

    Returns
    -------
    CausalAssignment

    Raises
    ------
    CausalityError
        If sources impose conflicting causality; every conflict is listed.

    Examples
    --------
    >>> from bgc.bondgraph.loader import load_model_text
    >>> m = load_model_text('''
    ... bgc: 1
    ... name: rl
    ... parameters: {R: 1.0, L: 2.0}
    ... inputs: [V]
    ... elements:
    ...   src: {type: Se, effort: V}
    ...   j: {type: "1"}
    ...   r: {type: R, resistance: R}
    ...   l: {type: I, inertance: L}
    ... bonds: [src -> j, j -> r, j -> l]
    ... ''')
    >>> c = assign_causality(m)
    >>> dict(c.storage), dict(c.resistors)
    ({'l': 'integral'}, {'r': 'resistance'})
    """
    scap = _Scap(model)
    problems: list[Problem] = []

    def impose(element: Element, bond: Bond, effort_in: bool) -> None:
        try:
            scap.choose(element, bond, effort_in)
        except _Conflict as exc:
            problems.append(Problem(model.file, exc.line or element.line,
                                    f"elements.{element.id}", exc.message))

    skipped = []
    for element in model.elements:
        rule = element.type.causality
        if isinstance(rule, Fixed) and element.id not in optional:
            (bond,) = scap.ports[element.id]
            impose(element, bond, rule.effort_in)
    if problems:
        raise CausalityError(problems)
    for element in model.elements:
        rule = element.type.causality
        if isinstance(rule, Fixed) and element.id in optional:
            (bond,) = scap.ports[element.id]
            try:
                scap.choose(element, bond, rule.effort_in)
            except _Conflict:
                skipped.append(element.id)

    overrides = prefer

    def choose(element: Element, first: bool) -> None:
        (bond,) = scap.ports[element.id]
        if bond.index in scap.effort_to:
            return
        try:
            scap.choose(element, bond, first)
        except _Conflict as exc_first:
            try:
                scap.choose(element, bond, not first)
            except _Conflict:
                problems.append(Problem(model.file, exc_first.line, f"elements.{element.id}",
                                        exc_first.message))

    for element in model.elements:
        rule = element.type.causality
        if isinstance(rule, Storage):
            integral = rule.integral_effort_in
            wanted = (overrides or {}).get(element.id, storage)
            choose(element, integral if wanted == INTEGRAL else not integral)
    for element in model.elements:
        if isinstance(element.type.causality, Free):
            choose(element, _law_prefers_effort_in(element))
    arbitrary = []
    for bond in model.bonds:
        if bond.power and bond.index not in scap.effort_to:
            arbitrary.append(bond.index)
            prefer_head = model.by_id[bond.head]
            try:
                scap.choose(prefer_head, bond, True)
            except _Conflict:
                try:
                    scap.choose(prefer_head, bond, False)
                except _Conflict as exc:
                    problems.append(Problem(model.file, exc.line, f"bond {bond.index}",
                                            exc.message))
    if problems:
        raise CausalityError(problems)

    storage_causality: dict[str, str] = {}
    resistor_causality: dict[str, str] = {}
    warnings = []
    for element in model.elements:
        rule = element.type.causality
        if isinstance(rule, Storage | Free):
            (bond,) = scap.ports[element.id]
            effort_in = scap.effort_to[bond.index] == element.id
            if isinstance(rule, Storage):
                mode = INTEGRAL if effort_in == rule.integral_effort_in else DERIVATIVE
                storage_causality[element.id] = mode
                if mode != (overrides or {}).get(element.id, storage):
                    origin = scap.origin[bond.index]
                    cause = (f"by '{origin}'" if origin != element.id
                             else f"({storage} causality leads to a causal conflict)")
                    warnings.append(
                        f"{element.type.name} '{element.id}' is forced into {mode} causality "
                        f"{cause}"
                        + (": it is dependent storage and is eliminated (not a state)"
                           if mode == DERIVATIVE else ""))
            else:
                resistor_causality[element.id] = CONDUCTANCE if effort_in else RESISTANCE
    if arbitrary:
        warnings.append("the junction structure has causal loops; causality was chosen "
                        f"freely on bond(s) {', '.join(map(str, arbitrary))}")
    # Every element of the graph must now satisfy its rule.
    for element in model.elements:
        if element.family is Family.DETECTOR:
            continue
        assert all(b.index in scap.effort_to for b in scap.ports[element.id])
    return CausalAssignment(
        effort_to=dict(sorted(scap.effort_to.items())),
        origin=dict(sorted(scap.origin.items())),
        storage=storage_causality,
        resistors=resistor_causality,
        arbitrary=tuple(arbitrary),
        warnings=tuple(warnings),
        skipped=tuple(skipped),
    )
