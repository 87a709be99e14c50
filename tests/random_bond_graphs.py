"""Random small bond graphs for the causality tests, and their brute-force reference.

:func:`random_model` builds a :class:`Model` directly (no YAML, no sympy parsing: the
tests run thousands): 0- and 1-junctions joined by bonds, TFs and GYs (also inside
loops), with Se, Sf, C, I and R on the junctions, sometimes through a two-port,
sometimes a source straight on a one-port. :func:`model_yaml` writes one as a model
file: for the messages of the causality tests, and, with a parameter for every coefficient
and more detectors, for the fault-signature and file-order tests.

:func:`reference` solves the causality problem by enumerating all 2^bonds strokes
with numpy, from the textbook rules written here again (not from
``bondgraph.elements``): a source's stroke is fixed, a 0-junction receives the
effort on exactly one bond, a 1-junction gives it on exactly one, a TF receives it on
exactly one port, a GY on both or neither; C and I prefer integral causality (the C
gives effort, the I receives it), or derivative; a resistor prefers the causality its
law is written in. Arbitrary resistors are counted by trying subsets by increasing
size with its own unit propagation.
"""

from __future__ import annotations

import functools
import random
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import sympy

from bgc.bondgraph.elements import ELEMENT_TYPES, Family, Law
from bgc.bondgraph.model import Bond, Element, Model

_X = sympy.Symbol("x", real=True)
_U = sympy.Symbol("u", real=True)


def _element(name: str, kind: str, law_output: str = "e") -> Element:
    attrs: dict[str, object] = {}
    if kind in ("Se", "Sf"):
        attrs = {"effort" if kind == "Se" else "flow": _U}
    elif kind in ("C", "I", "R"):
        output = {"C": "e", "I": "f"}.get(kind, law_output)
        attrs = {
            "law": Law(
                output,
                {"e": "f", "f": "e"}[output] if kind == "R" else {"C": "q", "I": "p"}[kind],
                _X,
                _X,
            )
        }
    elif kind in ("TF", "GY"):
        attrs = {"modulus": sympy.Integer(2)}
    elif kind in ("De", "Df"):
        attrs = {"measures": "effort" if kind == "De" else "flow"}
    return Element(name, ELEMENT_TYPES[kind], kind, attrs)


def random_model(rng: random.Random, max_bonds: int = 14) -> Model:
    """A random valid bond graph with at most ``max_bonds`` power bonds."""
    while True:
        model = _attempt(rng)
        if model is not None and sum(b.power for b in model.bonds) <= max_bonds:
            return model


def _attempt(rng: random.Random) -> Model | None:
    elements: list[Element] = []
    pairs: list[tuple[str, str]] = []
    count = {"n": 0}

    def new(kind: str, law_output: str = "e") -> str:
        count["n"] += 1
        name = f"{kind.lower() if kind not in '01' else 'j' + kind}_{count['n']}"
        elements.append(_element(name, kind, law_output))
        return name

    junctions = [new(rng.choice("01")) for _ in range(rng.randint(1, 4))]

    def link(a: str, b: str) -> None:
        if rng.random() < 0.5:
            a, b = b, a
        chain = rng.choice([[], [], ["TF"], ["GY"], ["GY"], ["TF", "GY"]])
        previous = a
        for kind in chain:
            two_port = new(kind)
            pairs.append((previous, two_port))
            previous = two_port
        pairs.append((previous, b))

    for k in range(1, len(junctions)):
        link(junctions[rng.randrange(k)], junctions[k])
    for _ in range(rng.choice([0, 0, 1, 1, 2])):  # loops
        if len(junctions) >= 2:
            a, b = rng.sample(junctions, 2)
            link(a, b)
        elif rng.random() < 0.5:  # a loop through a two-port back to the same junction
            (a,) = junctions
            two_port = new(rng.choice(["TF", "GY"]))
            pairs += [(a, two_port), (two_port, a)]
    for junction in junctions:
        for _ in range(rng.choice([0, 1, 1, 2, 2, 3])):
            kind = rng.choice(["C", "I", "R", "R", "Se", "Sf"])
            law_output = rng.choice("ef")
            source = kind in ("Se", "Sf")
            target = junction
            if rng.random() < 0.12:  # through a two-port
                two_port = new(rng.choice(["TF", "GY"]))
                pairs.append((two_port, junction) if source else (junction, two_port))
                target = two_port
            one_port = new(kind, law_output)
            pairs.append((one_port, target) if source else (target, one_port))
    if rng.random() < 0.08:  # a source straight on a one-port
        feed, load = (
            new(rng.choice(["Se", "Sf"])),
            new(rng.choice(["C", "I", "R"]), rng.choice("ef")),
        )
        pairs.append((feed, load))
    if rng.random() < 0.2:  # a detector: a signal bond, no causality
        junction = rng.choice(junctions)
        pairs.append((junction, new("De" if junction.startswith("j0") else "Df")))
    touched = {x for pair in pairs for x in pair}
    if any(j not in touched for j in junctions):
        return None
    by_id = {e.id: e for e in elements}
    bonds = []
    for index, (tail, head) in enumerate(pairs, start=1):
        bonds.append(Bond(index, tail, head, by_id[head].family is not Family.DETECTOR, None))
    return Model("random.yaml", "random", "", (), (), tuple(elements), tuple(bonds), {})


def model_yaml(model: Model, rng: random.Random | None = None) -> str:
    """The model as a model file (laws as coefficients or written laws), every coefficient 2;
    with ``rng``, every coefficient a parameter of its own, drawn from [0.5, 3], and two or
    three more detectors on distinct junctions (for the fault-signature tests)."""
    parameters: list[str] = []

    def value() -> str:
        if rng is None:
            return "2"
        parameters.append(f"p{len(parameters)}: {round(rng.uniform(0.5, 3.0), 3)}")
        return f"p{len(parameters) - 1}"

    lines, bonds = [], [f"{b.tail} -> {b.head}" for b in model.bonds]
    for e in model.elements:
        kind = e.type.name
        if kind in ("Se", "Sf"):
            field = "effort" if kind == "Se" else "flow"
            lines.append(f"  {e.id}: {{type: {kind}, {field}: u}}")
        elif kind in ("C", "I"):
            field = "capacitance" if kind == "C" else "inertance"
            lines.append(f"  {e.id}: {{type: {kind}, {field}: {value()}}}")
        elif kind == "R":
            coefficient = value()
            law = f"e = {coefficient}*f" if e.attrs["law"].output == "e" else f"f = e/{coefficient}"
            lines.append(f'  {e.id}: {{type: R, law: "{law}"}}')
        elif kind in ("TF", "GY"):
            lines.append(f"  {e.id}: {{type: {kind}, modulus: {value()}}}")
        elif kind in ("De", "Df"):
            measures = "effort" if kind == "De" else "flow"
            lines.append(f"  {e.id}: {{type: {kind}, measures: {measures}}}")
        else:
            lines.append(f'  {e.id}: {{type: "{kind}"}}')
    junctions = [e.id for e in model.elements if e.type.name in ("0", "1")]
    for j in rng.sample(junctions, k=min(len(junctions), rng.randint(2, 3))) if rng else ():
        kind, measures = ("De", "effort") if j.startswith("j0") else ("Df", "flow")
        lines.append(f"  y_{j}: {{type: {kind}, measures: {measures}}}")
        bonds.append(f"{j} -> y_{j}")
    head = ["bgc: 1", "name: random", f"parameters: {{{', '.join(parameters)}}}", "inputs: [u]"]
    return "\n".join([*head, "elements:", *lines, "bonds:", *(f"  - {b}" for b in bonds)]) + "\n"


# --- the reference: every assignment -------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """What the exhaustive search finds for one model and one storage preference.

    ``found`` is whether any assignment imposes the mandatory sources; the others are
    None when not found: the most optional sources imposed, then the most storage in
    preferred causality, then the fewest arbitrary resistors, over all assignments.
    """

    found: bool
    optional: int | None
    storage: int | None
    arbitrary: int | None


class Brute:
    """The rules of one model as numpy masks over all 2^bonds assignments."""

    def __init__(self, model: Model, optional: frozenset[str] = frozenset()):
        self.model = model
        self.bonds = [b for b in model.bonds if b.power]
        self.optional = optional
        n = len(self.bonds)
        codes = np.arange(2**n, dtype=np.int64)
        #: head[m, k]: in assignment m, bond k carries its effort to its head.
        self.head = ((codes[:, None] >> np.arange(n)) & 1).astype(bool)
        self.ports: dict[str, list[tuple[int, Bond]]] = {e.id: [] for e in model.elements}
        for k, bond in enumerate(self.bonds):
            self.ports[bond.tail].append((k, bond))
            self.ports[bond.head].append((k, bond))

    def receives(self, element: str, k: int) -> np.ndarray:
        """Per assignment: whether ``element`` receives the effort on bond k."""
        bond = self.bonds[k]
        return self.head[:, k] if bond.head == element else ~self.head[:, k]

    def literals(self, element: Element) -> list[tuple[int, bool]] | None:
        """A junction or two-port: (bond, 'receives effort' value that counts), exactly one."""
        kind = element.type.name
        ports = self.ports[element.id]
        if kind == "0":
            return [(k, True) for k, _ in ports]
        if kind == "1":
            return [(k, False) for k, _ in ports]
        if kind in ("TF", "GY"):
            ((k_in, _),) = [(k, b) for k, b in ports if b.head == element.id]
            ((k_out, _),) = [(k, b) for k, b in ports if b.tail == element.id]
            return [(k_in, True), (k_out, kind == "TF")]
        return None

    def source_mask(self, element: Element) -> np.ndarray:
        ((k, _),) = self.ports[element.id]
        return self.receives(element.id, k) == (element.type.name == "Sf")

    @functools.cache  # noqa: B019 (a Brute lives for one test case: memory is not kept)
    def valid(self) -> np.ndarray:
        """Assignments that satisfy every junction, two-port and mandatory source."""
        ok = np.ones(len(self.head), dtype=bool)
        for element in self.model.elements:
            literals = self.literals(element)
            if literals is not None:
                hits = np.zeros(len(self.head), dtype=np.int8)
                for k, want in literals:
                    hits += self.receives(element.id, k) == want
                ok &= hits == 1
            elif element.type.name in ("Se", "Sf") and element.id not in self.optional:
                ok &= self.source_mask(element)
        return ok

    @functools.cache  # noqa: B019
    def preferred_storage(self, storage: str) -> np.ndarray:
        count = np.zeros(len(self.head), dtype=int)
        for element in self.model.elements:
            if element.type.name in ("C", "I"):
                ((k, _),) = self.ports[element.id]
                integral = self.receives(element.id, k) == (element.type.name == "I")
                count += integral if storage == "integral" else ~integral
        return count

    @functools.cache  # noqa: B019
    def imposed_optional(self) -> np.ndarray:
        count = np.zeros(len(self.head), dtype=int)
        for element in self.model.elements:
            if element.id in self.optional:
                count += self.source_mask(element)
        return count

    def arbitrary(self, row: int, limit: int | None = None) -> int | None:
        """arb(A) of assignment ``row``: the smallest forcing set of resistors (or None
        when it exceeds ``limit``)."""
        value = {k: bool(self.head[row, k]) for k in range(len(self.bonds))}
        facts: dict[int, bool] = {}
        resistors = []
        for element in self.model.elements:
            kind = element.type.name
            if kind in ("C", "I") or (
                kind in ("Se", "Sf")
                and (element.id not in self.optional or self.source_mask(element)[row])
            ):
                ((k, _),) = self.ports[element.id]
                facts[k] = value[k]
            elif kind == "R":
                resistors.append(self.ports[element.id][0][0])
        constraints = [
            (e.id, lits) for e in self.model.elements if (lits := self.literals(e)) is not None
        ]
        for size in range(len(resistors) + 1 if limit is None else limit + 1):
            for chosen in combinations(resistors, size):
                known = dict(facts)
                known.update({k: value[k] for k in chosen})
                self._propagate(known, constraints)
                if all(k in known for k in resistors):
                    return size
        return None

    def _propagate(self, known: dict[int, bool], constraints) -> None:
        """Unit propagation: one true literal makes the rest false; all false but one, true."""
        changed = True
        while changed:
            changed = False
            for element, literals in constraints:
                states: list[bool | None] = []
                for k, want in literals:
                    if k not in known:
                        states.append(None)
                    else:
                        bond = self.bonds[k]
                        receives = known[k] if bond.head == element else not known[k]
                        states.append(receives == want)
                unknown = [i for i, s in enumerate(states) if s is None]
                if not unknown:
                    continue
                if any(states):
                    targets = [(i, False) for i in unknown]
                elif len(unknown) == 1:
                    targets = [(unknown[0], True)]
                else:
                    continue
                for i, truth in targets:
                    k, want = literals[i]
                    bond = self.bonds[k]
                    receives = want if truth else not want
                    known[k] = receives if bond.head == element else not receives
                    changed = True


def reference(
    model: Model, storage: str, optional: frozenset[str] = frozenset(), brute: Brute | None = None
) -> Reference:
    """The exhaustive answer for ``model`` with the given storage preference."""
    brute = brute or Brute(model, optional)
    ok = brute.valid()
    if not ok.any():
        return Reference(False, None, None, None)
    imposed = np.where(ok, brute.imposed_optional(), -1)
    rows = imposed == imposed.max()
    stored = np.where(rows, brute.preferred_storage(storage), -1)
    rows &= stored == stored.max()
    candidates = np.flatnonzero(rows)
    best = None
    for row in candidates:
        found = brute.arbitrary(int(row), best)
        if found is not None and (best is None or found < best):
            best = found
    return Reference(True, int(imposed.max()), int(stored.max()), best)
