"""Causality assignment: complete, ranked like a modeller, independent of file order.

Causality is recorded per power bond as ``effort_to``: the element that receives
the effort on that bond (the causal stroke is at its end). Internally a bond's
value is ``True`` when its effort goes to its head.

The problem
-----------
Sources fix their bond; every junction, TF and GY (an ``ExactlyOne`` rule) needs
exactly one true literal among its ports (a 0-junction: one bond sets the effort;
a 1-junction: one bond sets the flow; a TF passes effort through; a GY swaps it).
Storage and resistors accept either causality. A bond joins two elements, so each
value takes part in at most two such constraints: finding an assignment is a
perfect matching problem. Each constraint is a vertex that must be matched once;
a bond whose two constraints see it the same way is an edge between them, one
they see opposite ways is a path through a vertex of its own (matched to one end
or the other), a bond to a one-port is an edge to a vertex that may stay free.
Junction structures with gyrators in their loops give odd cycles, so the matching
is that of a general graph (Edmonds' blossoms).

Ranking
-------
Of all complete assignments, the one returned is the best in this order:

1. every source that is not ``optional`` imposed (otherwise a :class:`CausalityError`);
2. the most ``optional`` sources imposed;
3. the most storage in its preferred causality (``storage``, or ``prefer``);
4. the fewest resistors in arbitrary causality (defined below);
5. the most resistors in the causality their law is written in;
6. ties, in canonical order: the earliest optional sources imposed, then the
   earliest resistors in the causality of their law, then the earliest storage in
   its preferred causality; bonds still free (loops of the junction structure)
   with the effort to their head, the earliest bond first.

The canonical order of elements is by distance in bonds from the nearest source,
then by id (optional sources: those whose value is a time derivative last, then by
id); bonds are ordered by (tail, head). Nothing depends on the order of the file:
a shuffled file gives the same strokes and the same storage and resistor
causality. (A modeller's SCAP also works outwards from the sources: the distance
is what keeps the motor inertia, not the load behind a rigid gear, as the state.)

Resistors in arbitrary causality: for a complete assignment A, ``arb(A)`` is the
least number of resistors whose causality (as in A), together with the imposed
sources and all storage in A's causality, makes unit propagation of the junction,
TF and GY constraints fix the bond of every resistor. Unit propagation: a
constraint with a true literal makes its others false; one whose literals are all
false but one makes that one true. Those resistors are where a modeller breaks
the algebraic loops; ``arbitrary_resistors`` names them.

Algorithm
---------
Sources are imposed and propagated first; a contradiction there is a conflict.
The fast path is a SCAP in canonical order: every optional source, then each free
storage element in its preferred causality, with propagation. It is kept only when
it proves itself optimal: no contradiction at all, every storage element either
fixed by the sources alone or in its preferred causality, and every resistor fixed
by propagation (then the storage and resistor causality is the only optimal one).
The chains of the benchmarks take it, at a cost linear in their size.

Otherwise the bonds the sources leave free are split into components, each solved
on its own. A component with at most :data:`EXACT_LEAVES` optional sources,
storage elements and resistors is searched exactly: every choice of its optional
sources and storage (wanted value first, pruned by the best counts so far), and
for each, the sets of resistors by increasing size whose causality fixes all the
others by propagation (the search is bounded by :data:`EXACT_STEPS` propagation
steps). A larger component (or one past the bound) takes its optional sources and
storage from one maximum-weight matching (integer weights in binary places encode
ranks 2 and 3 and the canonical order exactly), then its resistors, per component
of what is left, by the same exact search, or when still too large by a greedy:
the resistor and causality that fix the most other resistors, among those that
keep an assignment possible. Only there is the number of arbitrary resistors not
guaranteed to be the least; an assignment is always found when one exists. Bonds
left free in loops of the junction structure are set head first in order,
undoing a value that contradicts at once; if that gets stuck, by one more matching.

The matching: trees hanging off the cyclic core of the graph are folded by
dynamic programming (linear), and the core, if any, is solved by networkx's
``max_weight_matching`` (cubic in the core's size). The cost is thus linear on
tree-like structures and polynomial in general, except the exact search, which
is bounded.

Conflicts
---------
When no assignment exists, a minimal set of sources that cannot be imposed
together is found by deletion (dropping the latest first), and reported with the
junction or two-port where propagation shows the contradiction; when propagation
does not show it, a minimal set of junctions and two-ports is named instead. The
last source of the set is then set aside and the search repeated, so every source
in conflict is named. A junction structure that conflicts without sources is named
by a minimal set of its junctions and two-ports, the last of which is set aside.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations, product

import networkx as nx
import sympy

from .elements import ExactlyOne, Family, Fixed, Free, Storage
from .errors import CausalityError, Problem
from .model import Bond, Element, Model

INTEGRAL, DERIVATIVE = "integral", "derivative"
RESISTANCE, CONDUCTANCE = "resistance", "conductance"

#: A component with more optional sources, storage and resistors is not searched exactly.
EXACT_LEAVES = 14
#: Propagation steps the exact search of one component may take before the greedy is used.
EXACT_STEPS = 200_000


@dataclass(frozen=True)
class CausalAssignment:
    """The causal strokes of a bond graph.

    Attributes
    ----------
    effort_to : mapping of int to str
        Power bond index -> id of the element that receives effort on it.
    origin : mapping of int to str
        Power bond index -> the element whose imposition or choice set it, directly or
        by propagation: sources first, then storage in its preferred causality, then
        storage in the other, then the arbitrary resistors; a free bond of the junction
        structure names its head.
    storage : mapping of str to str
        Storage id -> ``"integral"`` or ``"derivative"``.
    resistors : mapping of str to str
        Resistor id -> ``"resistance"`` (receives flow) or ``"conductance"``.
    arbitrary : tuple of int
        Bonds of the junction structure whose causality had to be chosen freely.
    warnings : tuple of str
    skipped : tuple of str
        Optional sources that are not imposed (see :func:`assign_causality`).
    arbitrary_resistors : tuple of str
        Resistors in arbitrary causality: with the sources and the storage they fix
        every other resistor by propagation (the algebraic loops are opened there).
    """

    effort_to: Mapping[int, str]
    origin: Mapping[int, str]
    storage: Mapping[str, str]
    resistors: Mapping[str, str]
    arbitrary: tuple[int, ...] = ()
    warnings: tuple[str, ...] = ()
    skipped: tuple[str, ...] = ()
    arbitrary_resistors: tuple[str, ...] = ()

    def effort_in(self, bond: int, element: str) -> bool:
        """Whether ``element`` receives effort on ``bond``."""
        return self.effort_to[bond] == element


# --- the problem: bonds, constraints and one-ports, in canonical order -------------------


@dataclass(frozen=True)
class _Constraint:
    """An ``ExactlyOne`` element: its literals as (bond, the bond value that makes it true)."""

    element: Element
    literals: tuple[tuple[int, bool], ...]


@dataclass(frozen=True)
class _OnePort:
    """A source, storage element or resistor and the value of its bond it imposes or prefers."""

    element: Element
    bond: int
    wanted: bool


@dataclass(frozen=True)
class _Problem:
    """The causality problem of a model, everything in canonical order.

    Bonds are numbered by position in ``bonds``; ``ends[b]`` lists the constraints at
    either end of bond ``b`` with the value that makes their literal true.
    """

    model: Model
    bonds: tuple[Bond, ...]
    constraints: tuple[_Constraint, ...]
    ends: tuple[tuple[tuple[int, bool], ...], ...]
    sources: tuple[_OnePort, ...]
    optional: tuple[_OnePort, ...]
    storage: tuple[_OnePort, ...]
    resistors: tuple[_OnePort, ...]
    preferred: Mapping[str, str]


def _value(bond: Bond, element: str, effort_in: bool) -> bool:
    """The bond value (effort to its head?) for which ``element`` receives effort as given."""
    return (element == bond.head) == effort_in


def _distances(model: Model) -> dict[str, int]:
    """Distance in power bonds from the nearest source (breadth first from every source)."""
    neighbours: dict[str, list[str]] = {e.id: [] for e in model.elements}
    for bond in model.bonds:
        if bond.power:
            neighbours[bond.tail].append(bond.head)
            neighbours[bond.head].append(bond.tail)
    distance = {e.id: 0 for e in model.elements if isinstance(e.type.causality, Fixed)}
    queue = deque(distance)
    while queue:
        element = queue.popleft()
        for other in neighbours[element]:
            if other not in distance:
                distance[other] = distance[element] + 1
                queue.append(other)
    return distance


def _law_prefers_effort_in(element: Element) -> bool:
    """Whether a resistor's law is written as f = g(e) (it then prefers to receive effort)."""
    law = element.attrs["law"]
    return getattr(law, "output", "e") == "f"


def _is_derivative_source(element: Element) -> bool:
    """Whether a source's value is (or contains) a time derivative."""
    return any(
        isinstance(v, sympy.Basic) and v.has(sympy.Derivative)
        for k, v in element.attrs.items()
        if k in ("effort", "flow")
    )


def _problem(
    model: Model, storage: str, optional: frozenset[str], prefer: Mapping[str, str]
) -> _Problem:
    """The constraints of ``model`` in canonical order (see the module docstring)."""
    far = len(model.elements) + 1
    distance = _distances(model)

    def rank(element: Element) -> tuple[int, str]:
        return (distance.get(element.id, far), element.id)

    power = [b for b in model.bonds if b.power]
    bonds = tuple(sorted(power, key=lambda b: (b.tail, b.head, b.index)))
    position = {b.index: k for k, b in enumerate(bonds)}
    elements = sorted(model.elements, key=rank)
    constraints: list[_Constraint] = []
    sources: list[_OnePort] = []
    optionals: list[_OnePort] = []
    stores: list[_OnePort] = []
    resistors: list[_OnePort] = []
    preferred: dict[str, str] = {}
    ends: list[list[tuple[int, bool]]] = [[] for _ in bonds]
    for element in elements:
        rule = element.type.causality
        ports = model.power_bonds_of(element.id)
        if isinstance(rule, ExactlyOne):
            literals = tuple(
                (position[b.index], _value(b, element.id, rule.literal(k)))
                for k, b in enumerate(ports)
            )
            for at, true in literals:
                ends[at].append((len(constraints), true))
            constraints.append(_Constraint(element, literals))
            continue
        if rule is None:
            continue
        (bond,) = ports
        if isinstance(rule, Fixed):
            port = _OnePort(element, position[bond.index], _value(bond, element.id, rule.effort_in))
            (optionals if element.id in optional else sources).append(port)
        elif isinstance(rule, Storage):
            mode = prefer.get(element.id, storage)
            preferred[element.id] = mode
            effort_in = rule.integral_effort_in == (mode == INTEGRAL)
            stores.append(
                _OnePort(element, position[bond.index], _value(bond, element.id, effort_in))
            )
        elif isinstance(rule, Free):
            resistors.append(
                _OnePort(
                    element,
                    position[bond.index],
                    _value(bond, element.id, _law_prefers_effort_in(element)),
                )
            )
    optionals.sort(key=lambda p: (_is_derivative_source(p.element), p.element.id))
    sources.sort(key=lambda p: p.element.id)
    return _Problem(
        model,
        bonds,
        tuple(constraints),
        tuple(tuple(e) for e in ends),
        tuple(sources),
        tuple(optionals),
        tuple(stores),
        tuple(resistors),
        preferred,
    )


# --- propagation --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Conflict:
    """Where propagation found a contradiction: a constraint, or a bond already set."""

    constraint: int | None
    bond: int | None
    origin: str | None


class _State:
    """Mutable working state of one search (never escapes :func:`assign_causality`).

    Bond values with a trail for undo, and for each constraint the number of its
    true and of its unknown literals. ``active`` switches constraints off (for the
    minimal conflicting sets); ``origin`` is recorded when ``track`` is set.
    """

    def __init__(
        self, problem: _Problem, active: Sequence[bool] | None = None, track: bool = False
    ):
        self.problem = problem
        constraints = problem.constraints
        self.active = list(active) if active is not None else [True] * len(constraints)
        self.ends = (
            problem.ends
            if active is None
            else tuple(tuple(end for end in ends if self.active[end[0]]) for ends in problem.ends)
        )
        self.value: list[bool | None] = [None] * len(problem.bonds)
        self.true = [0] * len(constraints)
        self.unknown = [len(c.literals) for c in constraints]
        self.origin: list[str | None] = [None] * len(problem.bonds)
        self.track = track
        self.trail: list[int] = []
        self.queue: list[int] = []
        self.steps = 0

    def copy(self) -> _State:
        """An independent copy (the trail is not copied: it cannot undo past this point)."""
        other = _State.__new__(_State)
        other.__dict__.update(self.__dict__)
        for name in ("active", "value", "true", "unknown", "origin"):
            setattr(other, name, list(getattr(self, name)))
        other.trail, other.queue = [], []
        return other

    def mark(self) -> int:
        return len(self.trail)

    def undo(self, mark: int) -> None:
        """Unset every bond set since ``mark``."""
        while len(self.trail) > mark:
            bond = self.trail.pop()
            value = self.value[bond]
            for constraint, true in self.ends[bond]:
                self.unknown[constraint] += 1
                if value == true:
                    self.true[constraint] -= 1
            self.value[bond] = None
            self.origin[bond] = None
        self.queue.clear()

    def _assign(self, bond: int, value: bool, origin: str | None) -> None:
        self.value[bond] = value
        if self.track:
            self.origin[bond] = origin
        self.trail.append(bond)
        self.steps += 1
        for constraint, true in self.ends[bond]:
            self.unknown[constraint] -= 1
            if value == true:
                self.true[constraint] += 1
            self.queue.append(constraint)

    def impose(self, bond: int, value: bool, origin: str | None = None) -> _Conflict | None:
        """Set ``bond`` and propagate; on a contradiction the state must be undone."""
        current = self.value[bond]
        if current is not None:
            return None if current == value else _Conflict(None, bond, origin)
        self._assign(bond, value, origin)
        return self.propagate(origin)

    def settle(self, constraint: int, origin: str | None = None) -> _Conflict | None:
        """Propagate from one constraint (for those that force a value on their own)."""
        if not self.active[constraint]:
            return None
        self.queue.append(constraint)
        return self.propagate(origin)

    def propagate(self, origin: str | None) -> _Conflict | None:
        """Unit propagation of the queued constraints."""
        literals_of = self.problem.constraints
        while self.queue:
            c = self.queue.pop()
            true, unknown = self.true[c], self.unknown[c]
            if true > 1 or (true == 0 and unknown == 0):
                self.queue.clear()
                return _Conflict(c, None, origin)
            if unknown == 0 or (true == 0 and unknown > 1):
                continue
            for bond, value in literals_of[c].literals:
                if self.value[bond] is None:
                    self._assign(bond, value if true == 0 else not value, origin)
        return None

    def free_bonds(self, bonds: Iterable[int]) -> list[int]:
        return [b for b in bonds if self.value[b] is None]


def _hard(
    problem: _Problem,
    sources: Sequence[_OnePort],
    active: Sequence[bool] | None = None,
    track: bool = False,
) -> tuple[_State, _Conflict | None, _OnePort | None]:
    """The state with ``sources`` imposed and every constraint propagated.

    Returns the state, the first contradiction and the source being imposed then.
    """
    state = _State(problem, active, track)
    for source in sources:
        conflict = state.impose(source.bond, source.wanted, source.element.id)
        if conflict:
            return state, conflict, source
    for k, constraint in enumerate(problem.constraints):
        conflict = state.settle(k, constraint.element.id)
        if conflict:
            return state, conflict, None
    return state, None, None


# --- maximum-weight matching -----------------------------------------------------------


def _best_matching(
    vertices: Sequence[Hashable],
    mandatory: set[Hashable],
    edges: Sequence[tuple[Hashable, Hashable, int]],
) -> list[int] | None:
    """A maximum-weight matching that covers every mandatory vertex, or None.

    The graph must be simple. Trees hanging off the 2-core are folded by dynamic
    programming into one pendant edge at their root; the core is solved by networkx
    with a bonus per covered mandatory vertex larger than any weight difference.
    Returns the indices of the matched edges.
    """
    adjacency: dict[Hashable, list[tuple[Hashable, int]]] = {v: [] for v in vertices}
    for k, (u, v, _) in enumerate(edges):
        adjacency[u].append((v, k))
        adjacency[v].append((u, k))
    degree = {v: len(adjacency[v]) for v in vertices}
    peeled: list[Hashable] = []
    removed: set[Hashable] = set()
    up: dict[Hashable, tuple[Hashable, int]] = {}
    queue = deque(v for v in vertices if degree[v] <= 1)
    while queue:
        v = queue.popleft()
        if v in removed:
            continue
        removed.add(v)
        peeled.append(v)
        link = next(((u, k) for u, k in adjacency[v] if u not in removed), None)
        if link is not None:
            up[v] = link
            degree[link[0]] -= 1
            if degree[link[0]] == 1:
                queue.append(link[0])
    children: dict[Hashable, list[tuple[Hashable, int]]] = {v: [] for v in vertices}
    for v in peeled:
        if v in up:
            children[up[v][0]].append((v, up[v][1]))
    # f0: v not matched to a child; f1: matched to pick[v]; None when impossible.
    f0: dict[Hashable, int | None] = {}
    f1: dict[Hashable, int | None] = {}
    pick: dict[Hashable, tuple[Hashable, int]] = {}

    def matched_below(c: Hashable) -> bool:
        if c in mandatory:
            return True
        return f1[c] is not None and (f0[c] is None or f1[c] > f0[c])  # type: ignore[operator]

    def fold(v: Hashable) -> None:
        kids = children[v]
        best = [f1[c] if matched_below(c) else f0[c] for c, _ in kids]
        missing = [i for i, g in enumerate(best) if g is None]
        total = sum(g for g in best if g is not None)
        f0[v] = total if not missing else None
        f1[v] = None
        for i, (c, k) in enumerate(kids):
            below = f0[c]
            if below is None or (missing and missing != [i]):
                continue
            value = total - (best[i] or 0) + edges[k][2] + below
            if f1[v] is None or value > f1[v]:  # type: ignore[operator]
                f1[v], pick[v] = value, (c, k)

    for v in peeled:
        fold(v)
    core = [v for v in vertices if v not in removed]
    for v in core:
        fold(v)
    mode: dict[Hashable, bool] = {}
    for v in peeled:
        if v not in up:  # the root of a tree component
            if v in mandatory and f1[v] is None:
                return None
            if v not in mandatory and f0[v] is None and f1[v] is None:
                return None
            mode[v] = matched_below(v)
    if core:
        matched = _core_matching(core, mandatory, edges, adjacency, removed, f0, f1)
        if matched is None:
            return None
        core_edges, mode_core = matched
        mode.update(mode_core)
    else:
        core_edges = []
    chosen = list(core_edges)
    for v in reversed(peeled + core):
        if mode.get(v) and v in pick:
            chosen.append(pick[v][1])
        for c, _ in children[v]:
            mode[c] = False if (mode.get(v) and pick[v][0] == c) else matched_below(c)
    return sorted(chosen)


def _core_matching(
    core: list[Hashable],
    mandatory: set[Hashable],
    edges: Sequence[tuple[Hashable, Hashable, int]],
    adjacency: Mapping[Hashable, list[tuple[Hashable, int]]],
    removed: set[Hashable],
    f0: Mapping[Hashable, int | None],
    f1: Mapping[Hashable, int | None],
) -> tuple[list[int], dict[Hashable, bool]] | None:
    """The 2-core's matching by networkx; each folded tree is a pendant edge to a new vertex.

    Returns the matched core edges and, for each core vertex, whether it is matched
    into its folded trees.
    """
    graph = nx.Graph()
    graph.add_nodes_from(core)
    weights: list[tuple[Hashable, Hashable, int, int | None]] = []
    needed = [v for v in core if v in mandatory]
    seen = set()
    for v in core:
        for u, k in adjacency[v]:
            if u not in removed and k not in seen:
                seen.add(k)
                weights.append((edges[k][0], edges[k][1], edges[k][2], k))
        low, high = f0[v], f1[v]
        if low is None and high is None:
            return None
        if high is not None:
            leaf = ("folded", v)
            graph.add_node(leaf)
            if low is None:
                needed.append(leaf)
            weights.append((v, leaf, high - (low or 0), None))
    bonus = 1 + 2 * sum(abs(w) for _, _, w, _ in weights)
    marks = set(needed) | mandatory
    index: dict[frozenset, int | None] = {}
    for a, b, w, key in weights:
        graph.add_edge(a, b, weight=w + bonus * ((a in marks) + (b in marks)))
        index[frozenset((a, b))] = key
    mates = nx.max_weight_matching(graph)
    covered = {x for pair in mates for x in pair}
    if any(v not in covered for v in needed):
        return None
    chosen: list[int] = []
    mode = {v: False for v in core}
    for a, b in mates:
        key = index[frozenset((a, b))]
        if key is None:
            mode[a if a in mode else b] = True
        else:
            chosen.append(key)
    return chosen, mode


Weight = Callable[[int], tuple[int, int]]


def _oracle(state: _State, bonds: Iterable[int], weight: Weight) -> dict[int, bool] | None:
    """Values for the free ``bonds`` (a union of components) of greatest total weight.

    ``weight(b)`` gives (weight of value False, weight of value True). Returns None
    when no value of these bonds satisfies their constraints.
    """
    vertices: list[Hashable] = []
    mandatory: set[Hashable] = set()
    edges: list[tuple[Hashable, Hashable, int]] = []
    meaning: list[tuple[int, bool]] = []
    default: dict[int, bool] = {}
    constraints: dict[int, None] = {}
    pairs: set[frozenset] = set()
    free = state.free_bonds(bonds)
    for b in free:
        for c, _ in state.ends[b]:
            constraints.setdefault(c)
    for c in sorted(constraints):
        vertices.append(("c", c))
        mandatory.add(("c", c))

    def edge(u: Hashable, v: Hashable, w: int, bond: int, value: bool) -> None:
        edges.append((u, v, w))
        meaning.append((bond, value))

    for b in free:
        weights = weight(b)
        ends = state.ends[b]
        if not ends:
            default[b] = weights[1] >= weights[0]
        elif len(ends) == 1:
            ((c, true),) = ends
            vertices.append(("leaf", b))
            edge(("c", c), ("leaf", b), weights[true] - weights[not true], b, true)
            default[b] = not true
        else:
            (c1, t1), (c2, t2) = ends
            key = frozenset((c1, c2))
            if t1 != t2:
                middle = ("m", b)
                vertices.append(middle)
                mandatory.add(middle)
                edge(("c", c1), middle, weights[t1], b, t1)
                edge(middle, ("c", c2), weights[t2], b, t2)
            elif key not in pairs:
                pairs.add(key)
                edge(("c", c1), ("c", c2), weights[t1] - weights[not t1], b, t1)
                default[b] = not t1
            else:  # a parallel bond: a path of three edges keeps the graph simple
                first, second = ("a", b), ("z", b)
                vertices += [first, second]
                mandatory |= {first, second}
                edge(("c", c1), first, weights[t1], b, t1)
                edge(first, second, weights[not t1], b, not t1)
                edge(second, ("c", c2), 0, b, t1)
    chosen = _best_matching(vertices, mandatory, edges)
    if chosen is None:
        return None
    values = dict(default)
    for k in chosen:
        bond, value = meaning[k]
        values[bond] = value
    return values


def _ranked(tiers: Sequence[Sequence[tuple[int, bool]]], counted: bool = True) -> Weight:
    """Weights for items (bond, wanted value) in tiers, maximised in this order.

    With ``counted``: the count of wanted values of each tier in turn, then the items
    in order (the first tier's first); without, the items in order only. The weights
    are integers in binary places, so the order is exact.
    """
    items = [item for tier in tiers for item in tier]
    place = len(items)  # the lexicographic part takes the low `place` bits
    units = []
    for tier in reversed(tiers):
        units.append(1 << place if counted else 0)
        place += (len(tier) + 1).bit_length()
    units.reverse()
    table: dict[int, list[int]] = {}
    i = 0
    for unit, tier in zip(units, tiers, strict=True):
        for bond, wanted in tier:
            pair = table.setdefault(bond, [0, 0])
            pair[wanted] += unit + (1 << (len(items) - 1 - i))
            i += 1
    return lambda b: tuple(table.get(b, (0, 0)))  # type: ignore[return-value]


def _impose_all(state: _State, values: Mapping[int, bool], order: Iterable[int]) -> None:
    """Impose values known to be consistent (from the matching or a search)."""
    for b in order:
        if state.value[b] is None:
            conflict = state.impose(b, values[b])
            assert conflict is None, "a consistent assignment met a contradiction"


def _greedily_completed(state: _State, bonds: Iterable[int]) -> bool:
    """Set each free bond in turn, effort to its head unless that contradicts at once.

    True when this completes ``bonds``: then the result is the first completion in
    the order of the bonds (every head-first choice is witnessed by the result, every
    other was forced). False proves nothing; the state must then be undone.
    """
    for bond in bonds:
        if state.value[bond] is None:
            mark = state.mark()
            if state.impose(bond, True) is not None:
                state.undo(mark)
                if state.impose(bond, False) is not None:
                    return False
    return True


def _complete(state: _State, bonds: Sequence[int]) -> bool:
    """Set the free ``bonds`` (junction-structure loops): effort to the head, earliest first."""
    free = state.free_bonds(bonds)
    if not free:
        return True
    mark = state.mark()
    if _greedily_completed(state, free):
        return True
    state.undo(mark)
    values = _oracle(state, free, _ranked([[(b, True) for b in free]], counted=False))
    if values is None:
        return False
    _impose_all(state, values, free)
    return True


def _components(state: _State, bonds: Iterable[int]) -> list[list[int]]:
    """The free bonds among ``bonds`` grouped by the constraints that join them."""
    parent: dict[int, int] = {}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    free = state.free_bonds(bonds)
    for b in free:
        parent[b] = b
    first_bond: dict[int, int] = {}
    for b in free:
        for c, _ in state.ends[b]:
            if c in first_bond:
                parent[find(b)] = find(first_bond[c])
            else:
                first_bond[c] = b
    groups: dict[int, list[int]] = {}
    for b in free:
        groups.setdefault(find(b), []).append(b)
    return sorted(groups.values())


# --- the search ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Solution:
    """A complete assignment and the resistors whose causality was chosen freely."""

    values: tuple[bool, ...]
    arbitrary_resistors: tuple[_OnePort, ...]


class _TooLarge(Exception):
    """The exact search of a component is past its bounds."""


def _fast_path(problem: _Problem, hard: _State) -> _Solution | None:
    """SCAP in canonical order, kept only when it is provably optimal (see the module)."""
    state = hard.copy()
    for source in problem.optional:
        if state.impose(source.bond, source.wanted):
            return None
    forced = {s.bond for s in problem.storage if state.value[s.bond] is not None}
    for element in problem.storage:
        if state.value[element.bond] is None and state.impose(element.bond, element.wanted):
            return None
    if any(state.value[s.bond] != s.wanted and s.bond not in forced for s in problem.storage):
        return None
    if any(state.value[r.bond] is None for r in problem.resistors):
        return None
    if not _complete(state, range(len(problem.bonds))):
        return None
    return _Solution(tuple(state.value), ())  # type: ignore[arg-type]


def _slow_path(problem: _Problem, hard: _State) -> _Solution | None:
    """Each component of the bonds the sources leave free, searched on its own."""
    state = hard.copy()
    arbitrary: list[_OnePort] = []
    for component in _components(state, range(len(problem.bonds))):
        try:
            found = _exact(problem, state, component)
        except _TooLarge:
            found = _large(problem, state, component)
        if found is None:
            return None
        arbitrary += found
    return _Solution(tuple(state.value), tuple(arbitrary))  # type: ignore[arg-type]


def _exact(problem: _Problem, state: _State, component: list[int]) -> list[_OnePort] | None:
    """The best assignment of one component by exhaustive search; imposes it.

    Optional sources and storage are enumerated (wanted value first, pruned by the
    best counts so far); for each, sets of resistors by increasing size whose
    causality fixes every other resistor by propagation. Returns the arbitrary
    resistors, or None when the component has no assignment. Raises
    :class:`_TooLarge` past the bounds.
    """
    inside = set(component)
    optional = [s for s in problem.optional if s.bond in inside]
    stores = [s for s in problem.storage if s.bond in inside]
    resistors = [r for r in problem.resistors if r.bond in inside]
    if len(optional) + len(stores) + len(resistors) > EXACT_LEAVES:
        raise _TooLarge
    choices = [(0, s) for s in optional] + [(1, s) for s in stores]
    start, top = state.steps, state.mark()
    best: list = []  # [key, values of the component, arbitrary resistors]

    def spend() -> None:
        if state.steps - start > EXACT_STEPS:
            state.undo(top)
            raise _TooLarge

    def misses(ports: Sequence[_OnePort]) -> tuple[bool, ...]:
        return tuple(state.value[p.bond] != p.wanted for p in ports)

    def candidates(missed: tuple[int, int]) -> None:
        free = [r for r in resistors if state.value[r.bond] is None]
        limit = best[0][2] if best and best[0][:2] == missed else len(free)
        for size in range(limit + 1):
            found = False
            for chosen in combinations(free, size):
                for values in product(*[(r.wanted, not r.wanted) for r in chosen]):
                    mark = state.mark()
                    pairs = zip(chosen, values, strict=True)
                    if all(state.impose(r.bond, v) is None for r, v in pairs) and all(
                        state.value[r.bond] is not None for r in resistors
                    ):
                        against_law = misses(resistors)
                        key = (
                            *missed,
                            size,
                            sum(against_law),
                            misses(optional),
                            against_law,
                            misses(stores),
                        )
                        # A key that does not improve is at the last size tried: no need to
                        # know whether the junction structure left can be completed.
                        if (not best or key < best[0]) and _complete(state, component):
                            best[:] = [key, {b: state.value[b] for b in component}, chosen]
                            found = True
                    state.undo(mark)
                    spend()
            if found:
                return

    def search(i: int, missed: tuple[int, int]) -> None:
        if best and missed > best[0][:2]:
            return
        if i == len(choices):
            candidates(missed)
            return
        tier, port = choices[i]
        current = state.value[port.bond]
        for value in (port.wanted, not port.wanted) if current is None else (current,):
            mark = state.mark()
            if state.impose(port.bond, value) is None:
                worse = value != port.wanted
                search(
                    i + 1,
                    (missed[0] + worse, missed[1]) if tier == 0 else (missed[0], missed[1] + worse),
                )
            state.undo(mark)
            spend()

    search(0, (0, 0))
    if not best:
        return None
    _impose_all(state, best[1], component)
    return list(best[2])


def _large(problem: _Problem, state: _State, component: list[int]) -> list[_OnePort] | None:
    """A component too large for the exact search: optimal sources and storage, then resistors.

    One matching chooses the optional sources and the storage (the most optional
    sources, then the most storage, then the earliest of each in canonical order).
    """
    inside = set(component)
    tiers = [
        [(p.bond, p.wanted) for p in ports if p.bond in inside]
        for ports in (problem.optional, problem.storage)
    ]
    values = _oracle(state, component, _ranked(tiers))
    if values is None:
        return None
    _impose_all(state, values, [b for tier in tiers for b, _ in tier])
    arbitrary: list[_OnePort] = []
    for part in _components(state, component):
        try:
            found = _exact(problem, state, part)
        except _TooLarge:
            found = _greedy_resistors(problem, state, part)
        if found is None:
            return None
        arbitrary += found
    return arbitrary


def _greedy_resistors(problem: _Problem, state: _State, part: list[int]) -> list[_OnePort] | None:
    """Resistors one at a time: the choice that fixes the most others and keeps a solution."""
    inside = set(part)
    resistors = [r for r in problem.resistors if r.bond in inside]
    chosen: list[_OnePort] = []
    while True:
        free = [r for r in resistors if state.value[r.bond] is None]
        if not free:
            break
        trials = []
        for order, (resistor, value) in enumerate(
            (r, v) for r in free for v in (r.wanted, not r.wanted)
        ):
            mark = state.mark()
            if state.impose(resistor.bond, value) is None:
                fixed = sum(state.value[r.bond] is not None for r in free)
                trials.append((-fixed, order, resistor, value))
            state.undo(mark)
        for _, _, resistor, value in sorted(trials, key=lambda t: t[:2]):
            mark = state.mark()
            state.impose(resistor.bond, value)
            if _oracle(state, part, lambda b: (0, 0)) is not None:
                chosen.append(resistor)
                break
            state.undo(mark)
        else:
            return None
    return chosen if _complete(state, part) else None


# --- the result: origins and warnings by replaying the solution --------------------------


def _replay(problem: _Problem, solution: _Solution) -> CausalAssignment:
    """Replay the solution as a SCAP would have found it, to name each bond's origin."""
    model, values = problem.model, solution.values
    state, conflict, _ = _hard(problem, problem.sources, track=True)
    assert conflict is None
    imposed = [s for s in problem.optional if values[s.bond] == s.wanted]
    preferred = [s for s in problem.storage if values[s.bond] == s.wanted]
    other = [s for s in problem.storage if values[s.bond] != s.wanted]
    decided: list[str] = []
    for port in (*imposed, *preferred, *other, *solution.arbitrary_resistors, *problem.resistors):
        if state.value[port.bond] is None:
            if port.element.family is Family.RESISTOR:
                decided.append(port.element.id)
            conflict = state.impose(port.bond, values[port.bond], port.element.id)
            assert conflict is None, "the replay of a solution met a contradiction"
    arbitrary = []
    for b, bond in enumerate(problem.bonds):
        if state.value[b] is None:
            arbitrary.append(bond.index)
            conflict = state.impose(b, values[b], bond.head)
            assert conflict is None, "the replay of a solution met a contradiction"
    assert state.value == list(values)
    effort_to = {
        bond.index: bond.head if values[b] else bond.tail for b, bond in enumerate(problem.bonds)
    }
    origin = {bond.index: state.origin[b] for b, bond in enumerate(problem.bonds)}
    storage, resistors, warnings = {}, {}, []
    by_element = {p.element.id: p for p in (*problem.storage, *problem.resistors)}
    for element in model.elements:
        if element.id not in by_element:
            continue
        port = by_element[element.id]
        effort_in = effort_to[problem.bonds[port.bond].index] == element.id
        rule = element.type.causality
        if isinstance(rule, Storage):
            mode = INTEGRAL if effort_in == rule.integral_effort_in else DERIVATIVE
            storage[element.id] = mode
            wanted = problem.preferred[element.id]
            if mode != wanted:
                cause = origin[problem.bonds[port.bond].index]
                cause_text = (
                    f"by '{cause}'"
                    if cause != element.id
                    else f"({wanted} causality leads to a causal conflict)"
                )
                warnings.append(
                    f"{element.type.name} '{element.id}' is forced into {mode} causality "
                    f"{cause_text}"
                    + (
                        ": it is dependent storage and is eliminated (not a state)"
                        if mode == DERIVATIVE
                        else ""
                    )
                )
        else:
            resistors[element.id] = CONDUCTANCE if effort_in else RESISTANCE
    arbitrary.sort()
    if arbitrary:
        warnings.append(
            "the junction structure has causal loops; causality was chosen "
            f"freely on bond(s) {', '.join(map(str, arbitrary))}"
        )
    skipped = {s.element.id for s in problem.optional if values[s.bond] != s.wanted}
    return CausalAssignment(
        effort_to=dict(sorted(effort_to.items())),
        origin=dict(sorted(origin.items())),  # type: ignore[arg-type]
        storage=storage,
        resistors=resistors,
        arbitrary=tuple(arbitrary),
        warnings=tuple(warnings),
        skipped=tuple(e.id for e in model.elements if e.id in skipped),
        arbitrary_resistors=tuple(decided),
    )


# --- conflicts ----------------------------------------------------------------------------


def _infeasible(problem: _Problem, sources: Sequence[_OnePort], active: Sequence[bool]) -> bool:
    """Whether no assignment imposes ``sources`` with the ``active`` constraints."""
    state, conflict, _ = _hard(problem, sources, active)
    if conflict:
        return True
    mark = state.mark()
    if _greedily_completed(state, range(len(state.value))):
        return False
    state.undo(mark)
    return _oracle(state, range(len(problem.bonds)), lambda b: (0, 0)) is None


def _listed(items: Sequence[str]) -> str:
    """a, b and c."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _named(elements: Iterable[Element]) -> str:
    """'a', 'b' and 'c'."""
    return _listed([f"'{e.id}'" for e in elements])


def _kind(element: Element) -> str:
    name = element.type.name
    return f"{name}-junction '{element.id}'" if name in ("0", "1") else f"{name} '{element.id}'"


def _describe(problem: _Problem, state: _State, conflict: _Conflict) -> tuple[str, int | None]:
    """The message and line of a contradiction found by propagation."""
    by_id = problem.model.by_id
    if conflict.bond is not None:
        bond = problem.bonds[conflict.bond]
        first, second = state.origin[conflict.bond], conflict.origin
        junctions = [by_id[e] for e in (bond.head, bond.tail) if by_id[e].family is Family.JUNCTION]
        if junctions:
            junction = junctions[0]
            what = "effort" if junction.type.name == "0" else "flow"
            return (
                f"causal conflict between '{first}' and '{second}' at "
                f"{junction.type.name}-junction '{junction.id}' (bond {bond.index} "
                f"'{bond}'): both determine its {what}"
            ), bond.line
        current = bond.head if state.value[conflict.bond] else bond.tail
        return (
            f"causal conflict between '{first}' and '{second}' on bond {bond.index} "
            f"'{bond}': '{first}' needs '{current}' to receive the effort, '{second}' "
            f"needs '{bond.other(current)}' to"
        ), bond.line
    constraint = problem.constraints[conflict.constraint]  # type: ignore[index]
    element = constraint.element
    true = [b for b, t in constraint.literals if state.value[b] == t]
    bonds = true if true else [b for b, _ in constraint.literals]
    culprits = list(dict.fromkeys(o for o in (state.origin[b] for b in bonds) if o))
    names = " and ".join(f"'{o}'" for o in culprits)
    kind = element.type.name
    if kind in ("0", "1"):
        what = "effort" if kind == "0" else "flow"
        if true:
            return (
                f"causal conflict at {kind}-junction '{element.id}': its {what} is "
                f"imposed both by {names}"
            ), element.line
        return (
            f"causal conflict at {kind}-junction '{element.id}': nothing can impose its "
            f"{what}; every bond's causality is set by {names}"
        ), element.line
    return (
        f"causal conflict at {kind} '{element.id}': the causality of its two ports set by "
        f"{names} is not allowed for a {kind}"
    ), element.line


def _minimal_sources(
    problem: _Problem, pool: list[_OnePort], active: Sequence[bool]
) -> list[_OnePort]:
    """A minimal subset of ``pool`` that cannot be imposed (deletion, latest first)."""
    kept = list(pool)
    for source in reversed(pool):
        trial = [s for s in kept if s is not source]
        if _infeasible(problem, trial, active):
            kept = trial
    return kept


def _minimal_constraints(
    problem: _Problem, sources: list[_OnePort], active: list[bool]
) -> list[int]:
    """A minimal set of active constraints that, with ``sources``, has no assignment."""
    trial = list(active)
    for k in reversed(range(len(trial))):
        if trial[k]:
            trial[k] = False
            if not _infeasible(problem, sources, trial):
                trial[k] = True
    return [k for k, on in enumerate(trial) if on]


def _explain(
    problem: _Problem, sources: list[_OnePort], active: list[bool]
) -> tuple[Problem, int | None]:
    """One problem for a minimal conflicting set of sources (or, if empty, of constraints).

    Returns the problem and, when the set has no sources, the constraint to set aside
    before looking for the next conflict.
    """
    model = problem.model
    if not sources:
        involved = _minimal_constraints(problem, [], active)
        active = [k in involved for k in range(len(active))]
    state, conflict, source = _hard(problem, sources, active, track=True)
    if conflict is not None:
        message, line = _describe(problem, state, conflict)
        if sources:
            unnamed = [s.element for s in sources if f"'{s.element.id}'" not in message]
            if unnamed:
                message += f" (given {_named(unnamed)})"
        else:
            unnamed_parts = [
                _kind(problem.constraints[k].element)
                for k in involved
                if f"'{problem.constraints[k].element.id}'" not in message
            ]
            if unnamed_parts:
                message += f" (through {_listed(unnamed_parts)})"
        where = source.element if source else problem.constraints[conflict.constraint].element  # type: ignore[index]
        return (
            Problem(model.file, line or where.line, f"elements.{where.id}", message),
            None if sources else involved[-1],
        )
    if not sources:
        structure = _listed([_kind(problem.constraints[k].element) for k in involved])
        where = problem.constraints[involved[0]].element
        message = (
            f"causal conflict in {structure}: no causality gives each junction exactly "
            "one bond that sets its common effort or flow and each two-port a causality "
            "it allows"
        )
        return Problem(model.file, where.line, f"elements.{where.id}", message), involved[-1]
    involved = _minimal_constraints(problem, sources, active)
    structure = _listed([_kind(problem.constraints[k].element) for k in involved])
    if len(sources) == 1:
        where = sources[0].element
        message = (
            f"causal conflict: '{where.id}' cannot be imposed: no causality of "
            f"{structure} is compatible with it"
        )
    else:
        where = sources[-1].element
        message = (
            f"causal conflict between {_named(s.element for s in sources)}: they cannot "
            f"be imposed together; no causality of {structure} is compatible with them"
        )
    return Problem(model.file, where.line, f"elements.{where.id}", message), None


def _diagnose(problem: _Problem) -> list[Problem]:
    """Every conflict: minimal conflicting sets, setting aside one member of each in turn.

    The member set aside is the last source of the set, or when the junction structure
    conflicts on its own, the last junction or two-port of a minimal set of them.
    """
    pool = list(problem.sources)
    active = [True] * len(problem.constraints)
    problems: list[Problem] = []
    while _infeasible(problem, pool, active):
        sources = _minimal_sources(problem, pool, active)
        found, aside = _explain(problem, sources, active)
        problems.append(found)
        if sources:
            pool.remove(sources[-1])
        else:
            assert aside is not None, "a conflict without sources needs constraints"
            active[aside] = False
    assert problems, "the search found no assignment but the diagnosis found no conflict"
    return problems


def assign_causality(
    model: Model,
    storage: str = INTEGRAL,
    optional: frozenset[str] = frozenset(),
    prefer: Mapping[str, str] | None = None,
) -> CausalAssignment:
    """Assign causality to every power bond of ``model``: complete and optimal.

    The ranking, the definition of arbitrary resistors, the algorithm and its cost
    are in the module docstring.

    Parameters
    ----------
    model : Model
    storage : {"integral", "derivative"}
        The preferred causality of storage elements.
    optional : frozenset of str
        Sources imposed only as far as they can be together (the dualised detectors
        of causality inversion): a maximum set of them is imposed, the others are
        listed in ``skipped`` and their bonds take whatever causality the rest gives.
    prefer : mapping of str to str, optional
        Storage id -> preferred causality, overriding ``storage`` for that element.

    Returns
    -------
    CausalAssignment

    Raises
    ------
    CausalityError
        If no assignment imposes all the sources that are not optional; every
        minimal conflicting set is listed.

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
    problem = _problem(model, storage, optional, prefer or {})
    hard, conflict, _ = _hard(problem, problem.sources)
    solution = None
    if conflict is None:
        solution = _fast_path(problem, hard) or _slow_path(problem, hard)
    if solution is None:
        raise CausalityError(_diagnose(problem))
    return _replay(problem, solution)
