"""Causality assignment against an exhaustive search, and its laws.

The reference (``tests/random_bond_graphs.py``) enumerates every one of the 2^bonds
causal strokes of small random bond graphs with its own statement of the rules; the
assignment must agree on whether one exists, on the most optional sources imposed,
on the most storage in preferred causality and on the fewest resistors in arbitrary
causality, for both storage preferences. Then: conflicts name minimal conflicting
sets, the result does not depend on the order of the file, and the two models the
earlier greedy SCAP refused compile, with equations derived by hand.
"""

from __future__ import annotations

import dataclasses
import random
import re
import textwrap
from pathlib import Path

import networkx as nx
import pytest

from bgc.bondgraph import causality as causality_module
from bgc.bondgraph.arr import derive_arrs, dualise
from bgc.bondgraph.causality import DERIVATIVE, INTEGRAL, CausalAssignment, assign_causality
from bgc.bondgraph.errors import CausalityError
from bgc.bondgraph.generators import chain_model_text
from bgc.bondgraph.loader import load_model, load_model_text
from bgc.bondgraph.model import Bond, Model

from .conftest import MODELS, ZOO, bgc, compile_cli, compile_text, same, symbols_of
from .profiles import examples
from .random_bond_graphs import Brute, model_yaml, random_model, reference


def _row(brute: Brute, c: CausalAssignment) -> int:
    """The assignment as the reference numbers it."""
    return sum(1 << k for k, b in enumerate(brute.bonds) if c.effort_to[b.index] == b.head)


def _solve(model: Model, storage: str, optional: frozenset[str] = frozenset()):
    try:
        return assign_causality(model, storage=storage, optional=optional)
    except CausalityError:
        return None


def _gy_in_loop(model: Model) -> bool:
    graph = nx.MultiGraph()
    graph.add_edges_from((b.tail, b.head) for b in model.bonds if b.power)
    for e in model.elements:
        if e.type.name == "GY":
            a, b = (x for _, x in graph.edges(e.id))
            rest = graph.copy()
            rest.remove_node(e.id)
            if a == b or nx.has_path(rest, a, b):
                return True
    return False


def _check_against_reference(
    model: Model, storage: str, optional: frozenset[str] = frozenset()
) -> tuple[bool, int]:
    """Compare one case; returns (found, arbitrary resistors)."""
    brute = Brute(model, optional)
    expected = reference(model, storage, optional, brute)
    got = _solve(model, storage, optional)
    text = model_yaml(model)
    assert (got is not None) == expected.found, (storage, text)
    if got is None:
        return False, 0
    row = _row(brute, got)
    assert brute.valid()[row], (storage, text)
    assert brute.imposed_optional()[row] == expected.optional, (storage, text)
    assert brute.preferred_storage(storage)[row] == expected.storage, (storage, text)
    assert len(got.arbitrary_resistors) == expected.arbitrary, (storage, text)
    # arb of this assignment is at least the least over all of them: equal if within it.
    assert brute.arbitrary(row, limit=expected.arbitrary) == expected.arbitrary, (storage, text)
    assert set(got.skipped) == {s for s in optional if not brute.source_mask(model.by_id[s])[row]}
    return True, expected.arbitrary


def test_agrees_with_exhaustive_search_on_random_graphs():
    rng = random.Random(20261217)
    graphs = [random_model(rng) for _ in range(examples(1000, 10_000))]
    found = arbitrary = 0
    for model in graphs:
        for storage in (INTEGRAL, DERIVATIVE):
            ok, arb = _check_against_reference(model, storage)
            found += ok
            arbitrary += arb > 0
    cases = 2 * len(graphs)
    # The generator covers what matters: refusals, GYs in loops, algebraic loops.
    assert 0.1 * cases < cases - found < 0.5 * cases
    assert sum(map(_gy_in_loop, graphs)) > 0.2 * len(graphs)
    assert arbitrary > 0.1 * found


def test_agrees_with_exhaustive_search_with_optional_sources():
    rng = random.Random(7)
    checked = skipped = 0
    while checked < 300:
        model = random_model(rng)
        sources = sorted(e.id for e in model.elements if e.type.name in ("Se", "Sf"))
        if len(sources) < 2:
            continue
        optional = frozenset(rng.sample(sources, rng.randint(1, len(sources))))
        for storage in (INTEGRAL, DERIVATIVE):
            ok, _ = _check_against_reference(model, storage, optional)
            if ok:
                skipped += bool(assign_causality(model, storage, optional).skipped)
        checked += 1
    assert skipped > 20


def test_large_regime_is_complete_and_keeps_the_most_storage(monkeypatch):
    # Past EXACT_LEAVES a component takes the storage of one matching and a greedy for the
    # resistors: still an assignment whenever one exists, with the most storage preferred.
    monkeypatch.setattr(causality_module, "EXACT_LEAVES", 0)
    rng = random.Random(11)
    for _ in range(300):
        model = random_model(rng)
        for storage in (INTEGRAL, DERIVATIVE):
            expected = reference(model, storage)
            got = _solve(model, storage)
            assert (got is not None) == expected.found, model_yaml(model)
            if got is not None:
                brute = Brute(model)
                row = _row(brute, got)
                assert brute.valid()[row]
                assert brute.preferred_storage(storage)[row] == expected.storage
                least = brute.arbitrary(row)
                assert expected.arbitrary is not None and least is not None
                assert len(got.arbitrary_resistors) >= expected.arbitrary
                assert least <= len(got.arbitrary_resistors)


def test_exhausted_search_budget_falls_back_without_losing_the_assignment(monkeypatch):
    monkeypatch.setattr(causality_module, "EXACT_STEPS", 3)
    rng = random.Random(12)
    for _ in range(200):
        model = random_model(rng)
        expected = reference(model, INTEGRAL)
        got = _solve(model, INTEGRAL)
        assert (got is not None) == expected.found
        if got is not None:
            brute = Brute(model)
            assert brute.preferred_storage(INTEGRAL)[_row(brute, got)] == expected.storage


def test_fast_path_gives_the_exact_result_whenever_it_is_taken():
    # The certified SCAP must agree with the search it short-cuts, bond for bond.
    rng = random.Random(5)
    taken = 0
    for _ in range(400):
        model = random_model(rng)
        for storage in (INTEGRAL, DERIVATIVE):
            problem = causality_module._problem(model, storage, frozenset(), {})
            hard, conflict, _ = causality_module._hard(problem, problem.sources)
            if conflict is not None:
                continue
            fast = causality_module._fast_path(problem, hard)
            if fast is None:
                continue
            taken += 1
            slow = causality_module._slow_path(problem, hard)
            assert slow is not None and slow.values == fast.values, model_yaml(model)
            assert not slow.arbitrary_resistors
    assert taken > 100


# --- conflicts ----------------------------------------------------------------------------


def _quoted(message: str) -> set[str]:
    return set(re.findall(r"'(\w+)'", message))


def test_conflicts_name_minimal_sets_and_every_conflict():
    rng = random.Random(3)
    seen = structural = 0
    while seen < 150:
        model = random_model(rng)
        sources = {e.id for e in model.elements if e.type.name in ("Se", "Sf")}
        if reference(model, INTEGRAL).found:
            continue
        seen += 1
        with pytest.raises(CausalityError) as info:
            assign_causality(model)
        problems = info.value.problems
        assert all(p.where.startswith("elements.") for p in problems)
        if not Brute(model, frozenset(sources)).valid().any():
            # The junction structure conflicts on its own: named, without sources.
            structural += 1
            assert not _quoted(problems[0].message) & sources
            continue
        set_aside = set()
        for problem in problems:
            named = _quoted(problem.message) & sources
            # The named sources cannot be imposed together, and any smaller set can.
            assert not Brute(model, frozenset(sources - named)).valid().any(), problem
            for source in named:
                others = frozenset(sources - named | {source})
                assert Brute(model, others).valid().any(), (problem, source)
            set_aside.add(problem.where.removeprefix("elements."))
        # Without the source reported in each problem the model has an assignment.
        assert Brute(model, frozenset(set_aside)).valid().any(), model_yaml(model)
    assert structural > 5


def test_short_circuits_and_a_source_on_one_junction_are_all_reported():
    # k1 and k2 are 1-junctions with a single bond each (short circuits): each sets the
    # effort of the 0-junction n, and so does the source s.
    text = """\
    bgc: 1
    name: shorts
    inputs: [u]
    elements:
      n: {type: "0"}
      k1: {type: "1"}
      k2: {type: "1"}
      s: {type: Se, effort: u}
      r: {type: R, resistance: 2}
    bonds: [n -> k1, n -> k2, s -> n, n -> r]
    """
    with pytest.raises(CausalityError) as info:
        assign_causality(load_model_text(textwrap.dedent(text), "m.yaml"))
    first, second = info.value.problems
    assert {"n", "k1", "k2"} <= _quoted(first.message) and "'s'" not in first.message
    assert first.where in ("elements.n", "elements.k1", "elements.k2")
    # With k2 set aside, the source still leaves k1 nothing that could set its flow.
    assert second.where == "elements.s" and {"s", "k1"} <= _quoted(second.message)


def test_three_effort_sources_on_one_junction_give_two_problems():
    text = """\
    bgc: 1
    name: clash3
    inputs: [V1, V2, V3]
    elements:
      s1: {type: Se, effort: V1}
      s2: {type: Se, effort: V2}
      s3: {type: Se, effort: V3}
      n:  {type: "0"}
      r:  {type: R, resistance: 1}
    bonds: [s1 -> n, s2 -> n, s3 -> n, n -> r]
    """
    with pytest.raises(CausalityError) as info:
        assign_causality(load_model_text(textwrap.dedent(text), "m.yaml"))
    first, second = info.value.problems
    assert (first.where, first.line) == ("elements.s2", 10)  # the line of the bonds
    assert "'s1' and 's2'" in first.message and "0-junction 'n'" in first.message
    assert (second.where, second.line) == ("elements.s3", 10)
    assert "'s1' and 's3'" in second.message


def test_structural_conflict_without_sources_names_the_junctions():
    # Two 1-junctions joined by one bond, nothing else: each needs that bond to set its
    # flow, and it can only set one of them.
    text = """\
    bgc: 1
    name: lonely
    elements:
      a: {type: "1"}
      b: {type: "1"}
      x: {type: "1"}
      c: {type: C, capacitance: 1}
    bonds: [a -> b, x -> c]
    """
    with pytest.raises(CausalityError) as info:
        assign_causality(load_model_text(textwrap.dedent(text), "m.yaml"))
    (problem,) = info.value.problems
    assert problem.where in ("elements.a", "elements.b")
    assert "1-junction 'a'" in problem.message or "1-junction 'b'" in problem.message


ODD_LOOP = """\
bgc: 1
name: odd
inputs: [u]
elements:
  a: {type: "0"}
  b: {type: "1"}
  c: {type: "0"}
  gy: {type: GY, modulus: 2}
%s
bonds: [a -> b, b -> c, c -> gy, gy -> a%s]
"""


def test_conflicts_that_propagation_does_not_show_name_the_structure():
    # The loop a -> b -> c -> gy -> a: a 0-1 bond sets the effort of its 0-junction exactly
    # when it sets the flow of its 1-junction, and so does the GY between the 0-junctions c
    # and a; each of the four needs exactly one such bond from an odd cycle of them: no
    # assignment, although every junction keeps two open bonds (propagation stalls).
    with pytest.raises(CausalityError) as info:
        assign_causality(load_model_text(ODD_LOOP % ("", ""), "m.yaml"))
    (problem,) = info.value.problems
    assert problem.message.startswith("causal conflict in ")
    for part in ("0-junction 'a'", "1-junction 'b'", "0-junction 'c'", "GY 'gy'"):
        assert part in problem.message
    # A flow source on a 1-junction w bonded to a: w could have set a's effort; with the
    # source it cannot, and the loop is left alone. The source is named, and the loop.
    extra = ('  w: {type: "1"}\n  sf: {type: Sf, flow: u}', ", a -> w, sf -> w")
    with pytest.raises(CausalityError) as info:
        assign_causality(load_model_text(ODD_LOOP % extra, "m.yaml"))
    (problem,) = info.value.problems
    assert problem.where == "elements.sf" and problem.line == 10
    assert problem.message.startswith("causal conflict: 'sf' cannot be imposed: no causality of ")
    for part in ("1-junction 'w'", "0-junction 'a'", "GY 'gy'"):
        assert part in problem.message
    # Without the source, w sets a's effort and the rest of the loop is an even path.
    c = assign_causality(load_model_text(ODD_LOOP % ('  w: {type: "1"}', ", a -> w")))
    assert c.effort_to[5] == "a"


def test_storage_that_only_a_global_conflict_forces_says_so():
    # An inertia on a 1-junction w bonded to the odd loop's 0-junction a: in integral
    # causality it would set w's flow, w could not set a's effort, and the odd loop would be
    # left alone. No source forces it and propagation does not show it.
    model = load_model_text(
        ODD_LOOP % ('  w: {type: "1"}\n  iw: {type: I, inertance: 1}', ", a -> w, w -> iw")
    )
    c = assign_causality(model)
    assert c.storage == {"iw": DERIVATIVE}
    assert c.warnings == (
        "I 'iw' is forced into derivative causality (integral causality "
        "leads to a causal conflict): it is dependent storage and is "
        "eliminated (not a state)",
    )


# --- order of the file --------------------------------------------------------------------


def _shuffled(model: Model, rng: random.Random) -> Model:
    elements = list(model.elements)
    rng.shuffle(elements)
    bonds = list(model.bonds)
    rng.shuffle(bonds)
    bonds = [Bond(k + 1, b.tail, b.head, b.power, b.line) for k, b in enumerate(bonds)]
    return dataclasses.replace(model, elements=tuple(elements), bonds=tuple(bonds))


def _strokes(model: Model, c: CausalAssignment) -> dict[tuple[str, str], list[str]]:
    table: dict[tuple[str, str], list[str]] = {}
    for bond in model.bonds:
        if bond.power:
            table.setdefault((bond.tail, bond.head), []).append(c.effort_to[bond.index])
    return {k: sorted(v) for k, v in table.items()}


def _same_result(model: Model, other: Model, **options) -> None:
    first = _solve_or_problems(model, **options)
    second = _solve_or_problems(other, **options)
    if isinstance(first, str) or isinstance(second, str):
        assert isinstance(first, str) and isinstance(second, str)
        return
    assert _strokes(model, first) == _strokes(other, second)
    assert dict(first.storage) == dict(second.storage)
    assert dict(first.resistors) == dict(second.resistors)
    assert set(first.arbitrary_resistors) == set(second.arbitrary_resistors)
    assert set(first.skipped) == set(second.skipped)
    assert set(first.warnings) - {w for w in first.warnings if "causal loops" in w} == set(
        second.warnings
    ) - {w for w in second.warnings if "causal loops" in w}


def _solve_or_problems(model: Model, **options) -> CausalAssignment | str:
    try:
        return assign_causality(model, **options)
    except CausalityError as exc:
        return str(exc)


@pytest.mark.parametrize("name", ZOO)
def test_zoo_result_does_not_depend_on_file_order(name):
    model = load_model(MODELS / f"{name}.yaml")
    dual = dualise(model)
    detectors = frozenset(d.id for d in model.detectors)
    rng = random.Random(name)
    for _ in range(6):
        _same_result(model, _shuffled(model, rng))
        _same_result(dual, _shuffled(dual, rng), storage=DERIVATIVE, optional=detectors)


def test_random_graph_result_does_not_depend_on_file_order():
    rng = random.Random(99)
    for _ in range(300):
        model = random_model(rng)
        sources = sorted(e.id for e in model.elements if e.type.name in ("Se", "Sf"))
        optional = frozenset(s for s in sources if rng.random() < 0.3)
        for storage in (INTEGRAL, DERIVATIVE):
            _same_result(model, _shuffled(model, rng), storage=storage, optional=optional)


def test_chains_take_the_fast_path_and_keep_every_storage_preferred():
    for sensors in (False, True):
        model = load_model_text(chain_model_text(30, velocity_sensors=sensors))
        c = assign_causality(model)
        assert set(c.storage.values()) == {INTEGRAL} and not c.arbitrary_resistors
        if sensors:
            dual = dualise(model)
            detectors = frozenset(d.id for d in model.detectors)
            c = assign_causality(dual, storage=DERIVATIVE, optional=detectors)
            assert not c.skipped
            # Each dual flow source fixes its mass's speed: I derivative, C integral.
            assert all(c.storage[f"I_{k}"] == DERIVATIVE for k in range(1, 31))
            assert all(c.storage[f"C_{k}"] == INTEGRAL for k in range(1, 31))


# --- the models the greedy SCAP refused -------------------------------------------------

GYLOOP = """\
bgc: 1
name: gyloop
parameters: {R1: 2.0, r: 3.0}
inputs: [u]
elements:
  src: {type: Se, effort: u}
  a: {type: "1"}
  b: {type: "1"}
  gy: {type: GY, modulus: r}
  res: {type: R, resistance: R1}
  i: {type: Df, measures: flow}
bonds: [src -> a, a -> b, a -> gy, gy -> b, b -> res, a -> i]
"""

# Two capacitors on a source's 1-junction j, with two 1-junctions k1, k2 that each hold a
# single power bond (k1 also carries the current sensor amp): each such junction is a short
# circuit (its one effort balances to zero) that cannot set j's flow.
TWO_CAPACITORS = """\
bgc: 1
name: twocaps
parameters: {C1: 1.0, C2: 2.0}
inputs: [u]
elements:
  src: {type: Se, effort: u}
  j: {type: "1"}
  c1: {type: C, capacitance: C1}
  c2: {type: C, capacitance: C2}
  k1: {type: "1"}
  k2: {type: "1"}
  amp: {type: Df, measures: flow}
bonds: [src -> j, j -> c1, j -> c2, j -> k1, j -> k2, k1 -> amp]
"""


@pytest.mark.parametrize("law", ["resistance: R1", 'law: "f = e/R1"'])
def test_gyrator_loop_compiles_with_the_resistor_in_conductance(law):
    # By hand, with i the common flow of a and b (bonds a->b, a->gy, gy->b, b->res all carry
    # it): GY e(a->gy) = r i and e(gy->b) = r i. Junction a: u = e(a->b) + r i. Junction b:
    # e(a->b) + r i = e(res). So e(res) = u whatever r, and the resistor, e = R1 f, gives
    # i = u/R1. No state. Causality: b's flow can only come from the resistor (a's comes
    # from b through a->b; the GY then imposes both its efforts), so the resistor receives
    # the effort u and returns i = u/R1 (conductance), and it is the one arbitrary resistor:
    # nothing but its own causality fixes the loop a -> b -> gy.
    plant = compile_text(GYLOOP.replace("resistance: R1", law))
    eqs = plant.equations
    names = symbols_of(eqs)
    assert eqs.states == ()
    assert same(eqs.outputs["i"], names["u"] / names["R1"])
    assert eqs.causality.resistors == {"res": "conductance"}
    assert eqs.causality.arbitrary_resistors == ("res",)


def test_two_capacitors_with_two_single_bond_junctions_compile():
    # By hand: k1 and k2 balance a single effort, so e(j->k1) = e(j->k2) = 0. Junction j:
    # u = q1/C1 + e2 with c1 the state (the earlier id of two equally placed capacitors) and
    # c2 dependent: its flow f = C2 de2/dt = C2 (u' - f/C1), since q1' = f. So
    # f = C1 C2 u'/(C1 + C2) = q1' and the sensor on k1 reads the same current.
    plant = compile_text(TWO_CAPACITORS)
    eqs = plant.equations
    names = symbols_of(eqs)
    current = names["C1"] * names["C2"] * names["du_dt"] / (names["C1"] + names["C2"])
    assert [s.name for s in eqs.states] == ["q_c1"]
    assert same(eqs.rates[names["q_c1"]], current)
    assert same(eqs.outputs["amp"], current)
    assert eqs.causality.storage == {"c1": INTEGRAL, "c2": DERIVATIVE}
    assert "C 'c2' is forced into derivative causality by 'c1'" in eqs.causality.warnings[0]


def test_one_single_bond_junction_gives_the_same_equations():
    plant = compile_text(TWO_CAPACITORS.replace(", j -> k2", "").replace('  k2: {type: "1"}\n', ""))
    names = symbols_of(plant.equations)
    current = names["C1"] * names["C2"] * names["du_dt"] / (names["C1"] + names["C2"])
    assert same(plant.equations.outputs["amp"], current)


@pytest.mark.parametrize("text", [GYLOOP, TWO_CAPACITORS])
def test_cli_compiles_the_models_the_greedy_refused(text, tmp_path: Path):
    compile_cli(tmp_path, text)
    assert bgc("check", tmp_path / "model.yaml") == 0


def test_optional_sources_that_need_a_derivative_are_skipped_first():
    # dc_motor_gearbox: the speed and angle detectors sit on one 1-junction; only one can be
    # dualised. The dual of the angle is a source of its derivative: it is the one skipped.
    model = load_model(MODELS / "dc_motor_gearbox.yaml")
    detectors = frozenset(d.id for d in model.detectors)
    c = assign_causality(dualise(model), storage=DERIVATIVE, optional=detectors)
    assert c.skipped == ("angle",)
    # The ARR stage keeps it as a detector and assigns again: a static ARR for it.
    arrs = derive_arrs(model)
    assert {a.detector: a.kind for a in arrs.arrs} == {
        "current": "dynamic",
        "speed": "dynamic",
        "angle": "static",
    }


def test_storage_forced_by_a_source_names_it():
    text = textwrap.dedent("""\
    bgc: 1
    name: across
    parameters: {C: 1.0, R: 2.0}
    inputs: [V]
    elements:
      supply: {type: Se, effort: V}
      n: {type: "0"}
      cap: {type: C, capacitance: C}
      r: {type: R, resistance: R}
    bonds: [supply -> n, n -> cap, n -> r]
    """)
    c = assign_causality(load_model_text(text))
    assert c.warnings == (
        "C 'cap' is forced into derivative causality by 'supply': it is "
        "dependent storage and is eliminated (not a state)",
    )
    assert c.origin == {1: "supply", 2: "supply", 3: "supply"}
