"""Property tests on random bond graphs: causal strokes and power balance.

Random trees of 0- and 1-junctions, joined directly or through TF/GY, each
junction carrying at least one C, I or R and maybe a source (Se on 1-junctions,
Sf on 0-junctions, so that no two sources fight). Checked laws:

- every power bond gets exactly one causal stroke, and every element's causal
  rule holds (sources fixed; 0-junction: one bond sets the effort; 1-junction:
  one bond sets the flow; TF passes effort through; GY swaps it);
- along the derived equations the stored energy (including eliminated dependent
  storage) changes exactly by the power of the sources minus the dissipation.
"""

from __future__ import annotations

import random

import sympy
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bgc.bondgraph.causality import assign_causality
from bgc.bondgraph.elements import ExactlyOne, Family, Fixed
from bgc.bondgraph.equations import state_equations, state_symbol
from bgc.bondgraph.errors import NoSolutionError
from bgc.bondgraph.loader import load_model_text

from .profiles import examples


@st.composite
def bond_graphs(draw) -> str:
    junctions = draw(st.integers(1, 5))
    kinds = [draw(st.sampled_from("01")) for _ in range(junctions)]
    elements = [f'  j{k}: {{type: "{kind}"}}' for k, kind in enumerate(kinds)]
    bonds: list[str] = []
    parameters: list[str] = []
    inputs: list[str] = []
    counter = iter(range(10_000))

    def parameter() -> str:
        # the laws checked here hold for every value of the (symbolic) parameters: their
        # values are not drawn, so that every example is a different graph
        k = next(counter)
        parameters.append(f"p{k}: {(0.5, 1.0, 2.0, 3.0)[k % 4]}")
        return f"p{k}"

    for k in range(1, junctions):
        parent = draw(st.integers(0, k - 1))
        a, b = (f"j{parent}", f"j{k}") if draw(st.booleans()) else (f"j{k}", f"j{parent}")
        link = draw(st.sampled_from(["direct", "direct", "TF", "GY"]))
        if link == "direct":
            bonds.append(f"{a} -> {b}")
        else:
            name = f"x{k}"
            elements.append(f"  {name}: {{type: {link}, modulus: {parameter()}}}")
            bonds += [f"{a} -> {name}", f"{name} -> {b}"]
    for k, kind in enumerate(kinds):
        ports = draw(st.lists(st.sampled_from("CIR"), min_size=1, max_size=3))
        for i, port in enumerate(ports):
            name = f"{port.lower()}{k}_{i}"
            field = {"C": "capacitance", "I": "inertance", "R": "resistance"}[port]
            elements.append(f"  {name}: {{type: {port}, {field}: {parameter()}}}")
            bonds.append(f"j{k} -> {name}")
        if draw(st.booleans()):
            source = "Se" if kind == "1" else "Sf"
            inputs.append(f"u{k}")
            field = "effort" if source == "Se" else "flow"
            elements.append(f"  s{k}: {{type: {source}, {field}: u{k}}}")
            bonds.append(f"s{k} -> j{k}")
    return (
        "\n".join(
            [
                "bgc: 1",
                "name: random",
                f"parameters: {{{', '.join(parameters)}}}",
                f"inputs: [{', '.join(inputs)}]",
                "elements:",
                *elements,
                "bonds:",
                *(f"  - {b}" for b in bonds),
            ]
        )
        + "\n"
    )


@settings(max_examples=examples(150, 1000))
@given(bond_graphs())
def test_every_power_bond_gets_one_stroke_and_every_rule_holds(text: str):
    model = load_model_text(text)
    causality = assign_causality(model)
    power = [b for b in model.bonds if b.power]
    assert sorted(causality.effort_to) == sorted(b.index for b in power)
    for bond in power:
        assert causality.effort_to[bond.index] in (bond.tail, bond.head)
    for element in model.elements:
        rule = element.type.causality
        ports = model.power_bonds_of(element.id)
        effort_in = [causality.effort_in(b.index, element.id) for b in ports]
        if isinstance(rule, Fixed):
            assert effort_in == [rule.effort_in]
        elif isinstance(rule, ExactlyOne):
            hits = [e == rule.literal(i) for i, e in enumerate(effort_in)]
            assert hits.count(True) == 1, (element.id, effort_in)


def _energy(element, state_expression):
    """Stored energy of a linear C or I with state q or p."""
    law = element.attrs["law"]
    return state_expression**2 * law.linear_coefficient / 2  # q^2/(2C), p^2/(2I)


@settings(max_examples=examples(60, 600))
@given(bond_graphs())
def test_energy_changes_by_source_power_minus_dissipation(text: str):
    model = load_model_text(text)
    causality = assign_causality(model)
    try:
        eqs = state_equations(model, causality)
    except NoSolutionError as exc:
        assume("second-order" not in str(exc))
        raise
    states = {s: eqs.rates[s] for s in eqs.state_symbols}
    input_rates = {model.symbols[u]: sympy.Symbol(f"d{u}_dt", real=True) for u in model.inputs}

    def d_dt(expression):
        total = sympy.Integer(0)
        for symbol in expression.free_symbols:
            if symbol in states:
                total += sympy.diff(expression, symbol) * states[symbol]
            elif symbol in input_rates:
                total += sympy.diff(expression, symbol) * input_rates[symbol]
        return total

    stored = sympy.Integer(0)
    for element in model.elements:
        if element.family is not Family.STORAGE:
            continue
        if causality.storage[element.id] == "integral":
            stored += _energy(element, state_symbol(element))
        else:
            stored += _energy(element, eqs.dependent[element.id])
    supplied = sympy.Integer(0)
    dissipated = sympy.Integer(0)
    for element in model.elements:
        if element.family in (Family.SOURCE, Family.RESISTOR):
            (bond,) = model.power_bonds_of(element.id)
            power = eqs.efforts[bond.index] * eqs.flows[bond.index]
            if element.family is Family.SOURCE:
                supplied += power
            else:
                dissipated += power
    balance = d_dt(stored) - (supplied - dissipated)
    assert _vanishes(balance), text


def _vanishes(expression: sympy.Expr) -> bool:
    """Whether a rational function is identically zero: exact values at random rational points.

    The derived equations of these linear graphs are rational functions of the states,
    inputs and parameters; a nonzero one vanishes at three independent random rational
    points with probability zero (Schwartz-Zippel), and the arithmetic is exact.
    """
    generator = random.Random(20261214)
    symbols = sorted(expression.free_symbols, key=str)
    for _ in range(3):
        point = {
            s: sympy.Rational(generator.randint(1, 997), generator.randint(1, 89)) for s in symbols
        }
        if expression.xreplace(point) != 0:
            return False
    return True
