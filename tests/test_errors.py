"""Bad input: every problem reported at once, with file, line, element and expected/found."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
import sympy

from bgc.bondgraph import loader
from bgc.bondgraph.causality import assign_causality
from bgc.bondgraph.equations import state_equations
from bgc.bondgraph.errors import CausalityError, ModelError, NoSolutionError
from bgc.bondgraph.loader import load_model, load_model_text
from bgc.bondgraph.yamlio import read_yaml

GOOD = """\
bgc: 1
name: rc
parameters: {R: 1.0, C: 2.0}
inputs: [V]
elements:
  src: {type: Se, effort: V}
  j:   {type: "1"}
  r:   {type: R, resistance: R}
  c:   {type: C, capacitance: C}
bonds:
  - src -> j
  - j -> r
  - j -> c
"""


def problems(text: str):
    with pytest.raises(ModelError) as info:
        model = load_model_text(textwrap.dedent(text), "m.yaml")
        assign_causality(model)
    return info.value.problems


def one(text: str):
    found = problems(text)
    assert len(found) == 1, [str(p) for p in found]
    return found[0]


def test_good_model_loads():
    model = load_model_text(GOOD, "m.yaml")
    assert [e.id for e in model.elements] == ["src", "j", "r", "c"]


def test_unknown_element_type_with_suggestion():
    p = one(GOOD.replace("type: R,", "type: Rs,"))
    assert (p.file, p.line, p.where) == ("m.yaml", 8, "elements.r")
    assert "unknown element type 'Rs'" in p.message and "did you mean 'R'" in p.message


def test_bond_to_unknown_element():
    p = one(GOOD.replace("  - j -> c\n", "  - j -> c\n  - j -> cap\n"))
    assert p.line == 14 and p.where == "bond 4"
    assert "unknown element 'cap'" in p.message


WRONG_WAY = (
    GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, L: 3.0}").replace(
        "  c:   {type: C, capacitance: C}\n",
        "  c:   {type: C, capacitance: C}\n  i:   {type: I, inertance: L}\n"
        "  y:   {type: Df, measures: flow}\n",
    )
    + "  - j -> i\n  - j -> y\n"
)


@pytest.mark.parametrize(
    ("bond", "number", "element", "says"),
    [
        ("src -> j", 1, "src", "a source's bond points away from it"),
        ("j -> r", 2, "r", "a resistor's bond points into it"),
        ("j -> c", 3, "c", "a storage element's bond points into it"),
        ("j -> i", 4, "i", "a storage element's bond points into it"),
        ("j -> y", 5, "y", "a detector only receives a bond"),
    ],
)
def test_a_bond_the_wrong_way_round_is_one_line(bond, number, element, says):
    tail, head = bond.split(" -> ")
    text = WRONG_WAY.replace(f"  - {bond}\n", f"  - {head} -> {tail}\n")
    p = one(text)
    assert p.where == f"elements.{element}" and p.line == 12 + number  # the bond's line
    assert p.message == (
        f"bond {number} '{head} -> {tail}' is the wrong way round: {says}"
        + p.message.split(says, 1)[1]
    )
    assert p.message.endswith(f"; write '{tail} -> {head}'")


def test_bond_problems_name_the_bond_from_1_and_its_line():
    """Bonds are numbered from 1 in file order, in messages as in the JSON's causality."""
    text = WRONG_WAY.replace("  - j -> c\n", "  - j -> c\n  - j -> cap\n  - j - r\n")
    found = {p.where: p for p in problems(text)}
    assert found["bond 4"].line == 16 and "unknown element 'cap'" in found["bond 4"].message
    assert found["bond 5"].line == 17 and "expected 'tail -> head'" in found["bond 5"].message
    p = one(WRONG_WAY.replace("  - j -> r\n", "  - j -> r\n  - j -> r\n"))
    assert (
        p.where == "elements.r"
        and "found 2 into it (bond 2 'j -> r', bond 3 'j -> r')" in p.message
    )


def test_two_port_needs_one_bond_in_and_one_out():
    text = GOOD.replace('  j:   {type: "1"}', '  j:   {type: "1"}\n  tf: {type: TF, modulus: 2}')
    text = text.replace("  - j -> c\n", "  - j -> tf\n  - c -> tf\n")
    found = problems(text)
    assert any(p.where == "elements.tf" and "out of it" in p.message for p in found)


def test_detector_on_the_wrong_junction():
    text = GOOD.replace(
        "  c:   {type: C, capacitance: C}",
        "  c:   {type: C, capacitance: C}\n  v: {type: De, measures: effort}",
    )
    p = one(text + "  - j -> v\n")
    assert p.where == "elements.v" and p.line == 15  # the line of the bond
    assert "De must be bonded from a 0-junction, found 1 'j'" in p.message


def test_detector_bonded_the_wrong_way():
    text = GOOD.replace(
        "  c:   {type: C, capacitance: C}",
        "  c:   {type: C, capacitance: C}\n  i: {type: Df, measures: flow}",
    )
    found = problems(text + "  - i -> j\n")
    assert any(
        p.where == "elements.i"
        and "only receives a bond" in p.message
        and "bond 4 'i -> j' is the wrong way round" in p.message
        for p in found
    )


def test_unknown_name_with_did_you_mean():
    p = one(GOOD.replace("resistance: R}", "resistance: R*Vv}"))
    assert p.where == "elements.r" and p.line == 8
    assert "unknown name 'Vv'" in p.message and "did you mean 'V'" in p.message


def test_one_letter_slip_in_a_short_name_is_suggested():
    # difflib's ratio for 'Jn' and 'Jm' is 0.5, below its cutoff: one edit away is close too
    text = GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, Jm: 3.0}")
    p = one(text.replace("resistance: R}", "resistance: R*Jn}"))
    assert "unknown name 'Jn' (did you mean 'Jm'?)" in p.message
    text = GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, Jm: 3.0, Jl: 4.0}")
    p = one(text.replace("resistance: R}", "resistance: R*Jn}"))
    assert "unknown name 'Jn' (did you mean 'Jl' or 'Jm'?)" in p.message  # equally close


def test_duplicate_id():
    p = one(
        GOOD.replace(
            "  c:   {type: C, capacitance: C}",
            "  c:   {type: C, capacitance: C}\n  r:   {type: R, resistance: 2}",
        )
    )
    assert p.line == 10 and p.where == "elements.r"
    assert "duplicate key 'r' (first on line 8)" in p.message


def test_non_numeric_parameter():
    found = problems(GOOD.replace("{R: 1.0, C: 2.0}", "{R: fast, C: true}"))
    messages = {p.where: p.message for p in found}
    assert messages["parameters.R"] == "expected a finite number, found 'fast'"
    assert messages["parameters.C"] == "expected a finite number, found bool True"
    assert len(found) == 2  # no spurious 'unknown name' for R and C


def test_causal_conflict_names_both_elements():
    text = """\
    bgc: 1
    name: clash
    inputs: [V1, V2]
    elements:
      s1: {type: Se, effort: V1}
      s2: {type: Se, effort: V2}
      n:  {type: "0"}
      r:  {type: R, resistance: 1}
    bonds: [s1 -> n, s2 -> n, n -> r]
    """
    with pytest.raises(CausalityError) as info:
        assign_causality(load_model_text(textwrap.dedent(text), "m.yaml"))
    (p,) = info.value.problems
    assert "'s1'" in p.message and "'s2'" in p.message and "0-junction 'n'" in p.message
    assert "both determine its effort" in p.message


def test_expression_cannot_execute_code(tmp_path: Path):
    marker = tmp_path / "pwned"
    p = one(GOOD.replace("effort: V}", f"effort: \"__import__('os').system('touch {marker}')\"}}"))
    assert p.where == "elements.src" and "expected a call of a known function" in p.message
    p = one(GOOD.replace("effort: V}", "effort: \"__import__('os')\"}"))
    assert "unknown function '__import__'" in p.message
    for hostile in (
        "().__class__.__bases__",
        "[x for x in V]",
        "lambda: 0",
        "V if V else 1",
        "'text'",
        "V.real",
        "V[0]",
    ):
        p = one(GOOD.replace("effort: V}", f'effort: "{hostile}"}}'))
        assert p.where == "elements.src", hostile
    assert not marker.exists()


def test_yaml_cannot_construct_objects():
    p = one(GOOD.replace("effort: V}", "effort: !!python/object/apply:os.system [ls]}"))
    assert p.line == 6 and "tag 'tag:yaml.org,2002:python/object/apply:os.system'" in p.message


def test_yaml_1_2_scalars():
    text = GOOD.replace("{R: 1.0, C: 2.0}", "{R: 4e-3, C: 2.0}").replace("[V]", "[on]")
    text = text.replace("effort: V}", "effort: on}")
    model = load_model_text(text, "m.yaml")
    assert model.parameters[0].value == 4e-3
    assert model.inputs == ("on",)


def test_yaml_syntax_error_has_a_line():
    p = one(GOOD.replace("inputs: [V]", "inputs: [V"))
    assert p.line is not None and p.where == "yaml" and "invalid YAML" in p.message


def test_every_problem_at_once():
    text = GOOD.replace("bgc: 1", "bgc: 2").replace("type: R,", "type: Q,")
    text = text.replace("effort: V}", "effort: W}").replace("{R: 1.0,", "{R: x,")
    text += "colour: blue\n"
    found = problems(text)
    wheres = [p.where for p in found]
    for expected in ("bgc", "parameters.R", "elements.src", "elements.r", "colour"):
        assert expected in wheres
    assert all(p.file == "m.yaml" and p.line for p in found)


def test_names_must_be_identifiers_and_not_keywords_or_reserved():
    found = problems(GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, lambda: 1, sin: 2}"))
    assert {p.where for p in found} == {"parameters.lambda", "parameters.sin"}


def test_generated_state_name_clash():
    p = one(GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, q_c: 3.0}"))
    assert p.where == "elements.c" and "'q_c' clashes" in p.message


def test_missing_sections_and_wrong_format_version():
    found = problems("bgc: 7\nname: x\n")
    wheres = {p.where for p in found}
    assert {"bgc", "elements", "bonds"} <= wheres


def test_field_errors_per_type():
    found = problems(
        GOOD.replace("capacitance: C}", 'capacitance: C, law: "e = q/C"}').replace(
            "type: Se, effort: V}", "type: Se}"
        )
    )
    messages = {p.where: p.message for p in found}
    assert "exactly one of 'capacitance' or 'law'" in messages["elements.c"]
    assert "Se needs 'effort'" in messages["elements.src"]


def test_law_of_the_wrong_form():
    p = one(GOOD.replace("resistance: R}", 'law: "q = f"}'))
    assert 'expected a law of the form "e = g(f)" or "f = g(e)"' in p.message


def test_file_that_cannot_be_read(tmp_path: Path):
    with pytest.raises(ModelError) as info:
        load_model(tmp_path / "missing.yaml")
    assert "cannot read" in str(info.value)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ModelError) as info:
        load_model(binary)
    assert "not UTF-8" in str(info.value)


NONLINEAR_LOOP = """\
bgc: 1
name: nonlinear_loop
parameters: {R2: 2.0, R3: 3.0, C: 1.0, c3: 0.1}
inputs: [V]
elements:
  source: {type: Se, effort: V}
  s1: {type: "1"}
  r1: {type: R, law: "e = f + c3*f**3"}
  a:  {type: "0"}
  r2: {type: R, resistance: R2}
  s3: {type: "1"}
  r3: {type: R, resistance: R3}
  c:  {type: "0"}
  cap: {type: C, capacitance: C}
bonds: [source -> s1, s1 -> r1, s1 -> a, a -> r2, a -> s3, s3 -> r3, s3 -> c, c -> cap]
"""


def test_nonlinear_algebraic_loop_is_a_clear_error():
    model = load_model_text(NONLINEAR_LOOP, "m.yaml")
    with pytest.raises(NoSolutionError) as info:
        state_equations(model, assign_causality(model))
    message = str(info.value)
    assert "nonlinear" in message and "r1" in message and "r2" in message


def test_law_that_cannot_be_inverted():
    text = """\
    bgc: 1
    name: square
    inputs: [V]
    elements:
      src: {type: Se, effort: V}
      j: {type: "1"}
      r: {type: R, law: "e = f**2"}
    bonds: [src -> j, j -> r]
    """
    model = load_model_text(textwrap.dedent(text), "m.yaml")
    with pytest.raises(ModelError) as info:
        state_equations(model, assign_causality(model))
    (p,) = info.value.problems
    assert p.where == "elements.r" and "no unique real inverse" in p.message


def test_caret_is_refused_with_a_hint():
    p = one(GOOD.replace("resistance: R}", 'resistance: "R^2 + 1"}'))
    assert "write x**2" in p.message


def test_law_variable_clashing_with_a_model_name():
    p = one(
        GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, q: 1.0}").replace(
            "capacitance: C}", 'law: "e = q/C"}'
        )
    )
    assert p.where == "elements.c" and "clash with model names ['q']" in p.message


def test_zero_modulus_and_non_finite_constants():
    text = GOOD.replace(
        '  j:   {type: "1"}', '  j:   {type: "1"}\n  tf: {type: TF, modulus: 0}\n  k: {type: "1"}'
    )
    text = text.replace("  - j -> c\n", "  - j -> tf\n  - tf -> k\n  - k -> c\n")
    p = one(text)
    assert p.where == "elements.tf" and "modulus must not be zero" in p.message
    p = one(GOOD.replace("resistance: R}", "resistance: 1e999}"))
    assert "finite" in p.message


def test_non_ascii_names_are_refused():
    p = one(GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, Rä: 1.0}"))
    assert p.where == "parameters.Rä"


def test_names_bgc_generates_for_diagnosis_must_not_clash():
    text = GOOD.replace(
        "  c:   {type: C, capacitance: C}",
        "  c:   {type: C, capacitance: C}\n  i: {type: Df, measures: flow}",
    )
    p = one(text.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, e_i: 1.0}") + "  - j -> i\n")
    assert p.where == "elements.i" and "output error 'e_i' clashes" in p.message
    p = one(
        GOOD.replace("effort: V}", "effort: V, known: false}").replace(
            "{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, src: 3.0}"
        )
    )
    assert p.where == "elements.src" and "unknown source" in p.message
    found = problems(GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, T_window: 1.0}"))
    assert [p.where for p in found] == ["parameters.T_window"]


def test_detector_ids_may_not_be_reserved_names():
    text = GOOD.replace(
        "  c:   {type: C, capacitance: C}",
        "  c:   {type: C, capacitance: C}\n  Integral: {type: Df, measures: flow}",
    )
    found = problems(text + "  - j -> Integral\n")
    assert any(p.where == "elements.Integral" and "reserved name" in p.message for p in found)


def test_units_of_states_detectors_and_inputs():
    model = load_model_text(
        GOOD.replace("inputs: [V]", "inputs: [{name: V, unit: V}]").replace(
            "capacitance: C}", "capacitance: C, unit: C}"
        ),
        "m.yaml",
    )
    assert model.inputs == ("V",) and model.input_units == {"V": "V"}
    assert model.by_id["c"].unit == "C" and model.by_id["r"].unit is None
    found = problems(
        GOOD.replace("inputs: [V]", "inputs: [{nam: V, unit: [1]}]")
        .replace("capacitance: C}", "capacitance: C, unit: 5}")
        .replace("resistance: R}", "resistance: R, unit: ohm}")
    )
    messages = {(p.line, p.where, p.message) for p in found}
    assert (
        4,
        "inputs[0]",
        "unknown key 'nam' (did you mean 'name'?); expected name, unit, description",
    ) in messages
    assert (4, "inputs[0]", "expected unit as text, found a list") in messages
    assert any(w == "inputs[0]" and "expected an input name" in m for _, w, m in messages)
    assert (9, "elements.c", "unit: expected text, found int 5") in messages
    assert any(w == "elements.r" and "unknown field 'unit' for R" in m for _, w, m in messages)


def test_numbers_a_double_cannot_hold_are_errors():
    big = "1" + "0" * 400
    found = problems(
        GOOD.replace("R: 1.0", f"R: {big}")
        .replace("resistance: R}", f'resistance: "{big} * R"}}')
        .replace("capacitance: C}", 'capacitance: "10**300 * 10**300 * C"}')
    )
    messages = {(p.where, p.message) for p in found}
    assert ("parameters.R", "expected a finite number, found an int of 401 digits") in messages
    assert (
        "elements.r",
        "resistance: expected numbers that a double holds, found a number of 401 digits",
    ) in messages
    assert (
        "elements.c",
        "capacitance: expected numbers that a double holds, found a number of 601 digits",
    ) in messages
    load_model_text(GOOD.replace("capacitance: C}", 'capacitance: "2**1000 * C"}'), "m.yaml")


@pytest.mark.parametrize(
    "text, message",
    [
        ("log(0)*V", "infinite or undefined value"),
        ("V/(0**2)", "division by zero"),
        ("sqrt(-1)*V", "found I, which is complex"),
        ("(-8)**(1/3)*V", "complex"),
        ("asin(2)*V", "found asin(2), which is complex"),
        ("exp(1000)*V", "expected numbers that a double holds, found exp(1000)"),
    ],
)
def test_constant_parts_must_be_real_finite_doubles(text, message):
    p = one(GOOD.replace("effort: V}", f'effort: "{text}"}}'))
    assert p.where == "elements.src" and message in p.message


def test_constant_parts_that_are_fine():
    model = load_model_text(
        GOOD.replace("effort: V}", 'effort: "V*pi/2 + sqrt(2) + exp(-700)"}'), "m.yaml"
    )
    assert model.by_id["src"].attrs["effort"].has(sympy.pi)


def test_each_part_is_a_pure_function_of_the_document():
    """Checking a document twice finds the same problems and leaves the document as it was;
    the bonds' problems come from the bonds part alone."""
    text = GOOD.replace("- j -> c", "- j -> cc\n  - j -> j").replace("R: 1.0", "R: one")
    document = read_yaml(text, "m.yaml")
    before = repr(document)
    first = {p.message for p in problems(text)}
    parameters, _ = loader.read_parameters(document)
    inputs, _ = loader.read_inputs(document)
    elements, _ = loader.read_elements(document, parameters, inputs)
    bonds, found = loader.read_bonds(document, elements)
    assert [b.index for b in bonds.bonds] == [1, 2]
    assert {message for _, _, message in found} == {
        "bond 'j -> cc' refers to unknown element 'cc' (did you mean 'c'?)",
        "bond 'j -> j' connects 'j' to itself",
    }
    assert {m for _, _, m in found} < first == {p.message for p in problems(text)}
    assert repr(document) == before
