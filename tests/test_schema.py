"""The JSON Schema of the model format (bondgraph/schema/model.schema.json).

The schema must accept every model in models/, be a valid draft 2020-12 schema, reject
structurally wrong documents, and stay in step with the loader: the fields each element
type allows, the detector choices and the reserved names are compared with the code.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import keyword
import re
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from bgc.bondgraph import expr, loader, scenarios, sections, spec
from bgc.bondgraph.elements import TYPE_NAMES
from bgc.bondgraph.errors import ModelError
from bgc.bondgraph.generators import chain_model_text
from bgc.bondgraph.model import Detection
from bgc.bondgraph.yamlio import read_yaml
from bgc.synthesis import vocabulary
from bgc.synthesis.observer import Settings
from bgc.synthesis.setup import SETTING_FIELDS

ROOT = Path(__file__).resolve().parent.parent
SCHEMA_FILE = ROOT / "bondgraph" / "schema" / "model.schema.json"
MODEL_FILES = sorted((ROOT / "models").glob("*.yaml"))


def _packaged_schema_text() -> str:
    resource = importlib.resources.files("bgc.bondgraph") / "schema" / "model.schema.json"
    return resource.read_text(encoding="utf-8")


SCHEMA: dict[str, Any] = json.loads(_packaged_schema_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)


def _resolve(node: dict[str, Any]) -> dict[str, Any]:
    """Follow a local ``$ref`` ("#/$defs/...") to the subschema it names."""
    while "$ref" in node:
        ref = node["$ref"]
        assert ref.startswith("#/"), ref
        target: Any = SCHEMA
        for part in ref[2:].split("/"):
            target = target[part]
        node = target
    return node


def _type_branches() -> dict[object, dict[str, Any]]:
    """Type name as written (str, or int for junctions) -> the subschema applied to it.

    Read from the ``allOf`` of ``$defs/element``: each branch is
    ``if: {properties: {type: {enum: [...]}}} then: {$ref: ...}``.
    """
    branches: dict[object, dict[str, Any]] = {}
    for branch in SCHEMA["$defs"]["element"]["allOf"]:
        names = branch["if"]["properties"]["type"]["enum"]
        assert "type" in branch["if"]["required"], "the 'if' must require 'type'"
        target = _resolve(branch["then"])
        for name in names:
            assert name not in branches, f"type {name!r} has two branches"
            branches[name] = target
    return branches


def _errors(document: Any) -> list[str]:
    return [e.message for e in VALIDATOR.iter_errors(document)]


def _loads(text: str) -> bool:
    try:
        loader.load_model_text(text)
    except ModelError:
        return False
    return True


RC = """\
bgc: 1
name: rc
parameters: {R: 1.0, C: {value: 2.0, unit: F, description: capacitance}}
inputs: [V]
elements:
  src: {type: Se, effort: V}
  j: {type: "1"}
  r: {type: R, resistance: R}
  c: {type: C, capacitance: C}
  i: {type: Df, measures: flow, signal: current}
bonds: [src -> j, j -> r, j -> c, j -> i]
"""


def _rc() -> dict[str, Any]:
    return json.loads(json.dumps(read_yaml(RC, "rc.yaml")))


# --- the schema file ------------------------------------------------------------------


def test_schema_is_valid_draft_2020_12():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    assert SCHEMA["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert SCHEMA["$id"] == "https://bgc.invalid/schema/model-1.json"
    assert SCHEMA["title"]
    assert "bgc check" in SCHEMA["description"]


def test_schema_is_packaged_as_resource():
    resource = importlib.resources.files("bgc.bondgraph") / "schema" / "model.schema.json"
    assert resource.is_file()
    assert _packaged_schema_text() == SCHEMA_FILE.read_text(encoding="utf-8")


def test_every_property_has_a_description():
    missing = []

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict):
            for name, sub in node.get("properties", {}).items():
                if not (isinstance(sub, dict) and sub.get("description")):
                    missing.append(f"{path}/properties/{name}")
            for key, value in node.items():
                if key != "if":  # a condition selects a branch; it defines no property
                    walk(value, f"{path}/{key}")
        elif isinstance(node, list):
            for i, value in enumerate(node):
                walk(value, f"{path}/{i}")

    walk(SCHEMA, "#")
    assert not missing


def test_schema_is_derived_from_the_spec():
    """The packaged file is what ``python -m bgc.bondgraph.sections`` writes."""
    text = json.dumps(sections.derive_schema(SCHEMA), indent=2) + "\n"
    assert _packaged_schema_text() == text, "run python -m bgc.bondgraph.sections"


def test_top_level_sections_match_the_spec():
    assert list(SCHEMA["properties"]) == list(spec.DOCUMENT.names)
    assert SCHEMA["additionalProperties"] is False
    assert set(SCHEMA["required"]) == {"bgc", "name", "elements", "bonds"}
    assert SCHEMA["properties"]["bgc"]["const"] == spec.FORMAT_VERSION
    assert spec.DESIGN_SECTIONS[-1] == "scenarios"
    parameter = SCHEMA["$defs"]["parameter"]
    assert set(parameter["properties"]) == {"value", "unit", "description", "uncertainty"}


KINDS: dict[str, tuple[spec.Kind, list[object], list[object]]] = {
    "positive": (spec.POSITIVE, [1e-9, 3, 2.5], [0, -1, True, "1", None]),
    "nonnegative": (spec.NONNEGATIVE, [0, 0.0, 7], [-1e-9, False, "x", [1]]),
    "count": (spec.COUNT, [1, 160], [0, 1.5, True, "2"]),
    "samples >= 0": (spec.samples(0), [0, 80], [-1, 2.5, False]),
    "flag": (spec.FLAG, [True, False], [0, 1, "true", None]),
    "vector": (spec.VECTOR, [[], [1, 2.5]], [[1, "a"], 3, [True], None]),
    "choice": (spec.choice("min-mu", "paper"), ["paper"], ["Paper", 3, None]),
}


@pytest.mark.parametrize("name", list(KINDS))
def test_a_kind_checks_what_its_schema_says(name: str):
    """A kind's check and its JSON Schema agree, at and around the bounds."""
    kind, good, bad = KINDS[name]
    validator = jsonschema.Draft202012Validator(dict(kind.schema or {}))
    for value, valid in [*((v, True) for v in good), *((v, False) for v in bad)]:
        problems, add = spec.collecting()
        kind.check(value, 1, "x", "k", add)
        assert (not problems) is valid is validator.is_valid(value), value
    problems, add = spec.collecting()
    kind.check(float("nan"), 7, "observer.beta", "beta", add)
    assert problems == [(7, "observer.beta", f"expected {kind.expected}, found float nan")]


def test_design_section_keys_match_the_code():
    observer = SCHEMA["properties"]["observer"]
    assert list(observer["properties"]) == list(vocabulary.OBSERVER.names)
    point = observer["properties"]["operating_point"]
    assert set(point["properties"]) == {"x", "u"}
    assert point["additionalProperties"] is False
    base = _rc()
    for value, valid in (
        ({"x": [0.0], "u": [1.0]}, True),
        ({"u": [1.0]}, True),
        ({}, False),
        ({"x": ["a"]}, False),
        ({"w": [1.0]}, False),
    ):
        document = {**base, "observer": {"operating_point": value}}
        assert (_errors(document) == []) is valid, value
        text = RC + f"observer: {{operating_point: {json.dumps(value)}}}\n"
        assert _loads(text) is valid, value


def test_reserved_words_match_code():
    assert set(SCHEMA["$defs"]["identifier"]["not"]["enum"]) == set(keyword.kwlist)
    assert set(SCHEMA["$defs"]["symbolName"]["not"]["enum"]) == set(expr.RESERVED_NAMES)
    assert SCHEMA["$defs"]["expression"]["maxLength"] == expr.MAX_LENGTH


# --- (a) every model in the zoo is valid ---------------------------------------------


@pytest.mark.parametrize("path", MODEL_FILES, ids=[p.name for p in MODEL_FILES])
def test_zoo_model_validates(path: Path):
    document = read_yaml(path.read_text(encoding="utf-8"), str(path))
    assert _errors(document) == []


def test_zoo_is_not_empty():
    assert any(p.name == "single_link_manipulator.yaml" for p in MODEL_FILES)


@pytest.mark.parametrize("sensors", [False, True])
def test_generated_chain_validates(sensors: bool):
    document = read_yaml(chain_model_text(3, velocity_sensors=sensors), "chain.yaml")
    assert _errors(document) == []


# --- (c) invalid documents are rejected ------------------------------------------------


DELETE = object()
#: What is wrong -> (the path of the change in the base document, the new value or DELETE).
INVALID: dict[str, tuple[tuple[str | int, ...], Any]] = {
    "unknown top-level key": (("foo",), 1),
    "R with resistance and law": (
        ("elements", "r"),
        {"type": "R", "resistance": "R", "law": "e = R*f"},
    ),
    "Df measures effort": (("elements", "i"), {"type": "Df", "measures": "effort"}),
    "parameter with extra key": (("parameters", "C"), {"value": 2.0, "units": "F"}),
    "bond without arrow": (("bonds", 0), "src j"),
    "missing bonds": (("bonds",), DELETE),
    "wrong version": (("bgc",), 2),
    "boolean version": (("bgc",), True),
    "name not an identifier": (("name",), "rc circuit"),
    "name is a keyword": (("name",), "lambda"),
    "parameter not a number": (("parameters", "R"), "one"),
    "parameter without value": (("parameters", "C"), {"unit": "F"}),
    "parameter with reserved name": (("parameters", "pi"), 3.0),
    "input with reserved name": (("inputs",), ["t"]),
    "duplicate input": (("inputs",), ["V", "V"]),
    "unknown element type": (("elements", "r"), {"type": "Q", "resistance": "R"}),
    "field of another type": (("elements", "src"), {"type": "Se", "flow": "V"}),
    "junction with a field": (("elements", "j"), {"type": "1", "modulus": 2}),
    "R without resistance or law": (("elements", "r"), {"type": "R"}),
    "TF without modulus": (("elements", "tf"), {"type": "TF"}),
    "element without type": (("elements", "r"), {"resistance": "R"}),
    "boolean expression": (("elements", "src"), {"type": "Se", "effort": True}),
    "blank expression": (("elements", "src"), {"type": "Se", "effort": "  "}),
    "C law of the wrong form": (("elements", "c"), {"type": "C", "law": "f = q/C"}),
    "law not a string": (("elements", "r"), {"type": "R", "law": 3}),
    "known not a boolean": (("elements", "src"), {"type": "Se", "effort": "V", "known": "no"}),
    "signal not an identifier": (
        ("elements", "i"),
        {"type": "Df", "measures": "flow", "signal": "2x"},
    ),
    "element id not an identifier": (("elements", "my-resistor"), {"type": "R", "resistance": "R"}),
    "bond with two arrows": (("bonds", 0), "src -> j -> r"),
}


def _changed(path: tuple[str | int, ...], value: Any) -> dict[str, Any]:
    document = _rc()
    target: Any = document
    for part in path[:-1]:
        target = target[part]
    if value is DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return document


def test_base_document_is_valid():
    assert _errors(_rc()) == []
    assert _loads(RC)


@pytest.mark.parametrize(("path", "value"), INVALID.values(), ids=list(INVALID))
def test_invalid_document_is_rejected_by_the_schema_and_the_loader(path, value):
    assert _errors(_changed(path, value)), "the schema accepted an invalid document"
    document = json.dumps(_changed(path, value))
    assert not _loads(document), "the loader accepted what the schema rejects"


VALID = {
    "integer junction types": "  j: {type: 1}\n",
    "MSe alias with a signal": "  src: {type: MSe, effort: 2*current + sin(t)}\n",
    "numeric expression": "  r: {type: R, resistance: 4.7}\n",
    "R law f = g(e)": '  r: {type: R, law: "f = e/R + e**3"}\n',
    "C law": '  c: {type: C, law: "e = q/C + q**3"}\n',
    "source known false": "  src: {type: Se, effort: V, known: false}\n",
}


@pytest.mark.parametrize("line", VALID.values(), ids=list(VALID))
def test_valid_variants_are_accepted_by_both(line: str):
    element_id = line.split(":")[0].strip()
    lines = [x for x in RC.splitlines(keepends=True) if not x.startswith(f"  {element_id}:")]
    at = lines.index("elements:\n") + 1
    text = "".join([*lines[:at], line, *lines[at:]])
    assert _errors(read_yaml(text, "rc.yaml")) == []
    assert _loads(text)


def test_empty_sections():
    document = _rc()
    document["parameters"] = None
    document["inputs"] = None
    document["elements"]["src"]["effort"] = 1
    document["elements"]["r"]["resistance"] = 2
    document["elements"]["c"]["capacitance"] = 3
    assert _errors(document) == []
    assert _loads(json.dumps(document))


# --- (d) the schema allows exactly each type's fields ----------------------------------


def test_schema_covers_every_type_name():
    branches = _type_branches()
    written = {name for name in branches if isinstance(name, str)}
    assert written == set(TYPE_NAMES)
    assert {name for name in branches if not isinstance(name, str)} == {0, 1}
    assert branches[0] is branches["0"] and branches[1] is branches["1"]
    enum = SCHEMA["$defs"]["elementTypeName"]["enum"]
    assert sorted(map(str, enum)) == sorted([*TYPE_NAMES, "0", "1"])


@pytest.mark.parametrize("name", list(TYPE_NAMES))
def test_schema_fields_match_element_type(name: str):
    etype = TYPE_NAMES[name]
    target = _type_branches()[name]
    assert target["additionalProperties"] is False
    assert set(target["properties"]) == {*etype.fields, "type"}
    required = {k for k, field in etype.fields.items() if field.required}
    assert set(target.get("required", [])) == {"type", *required}
    for field_name, field in etype.fields.items():
        if field.kind == "choice":
            assert set(target["properties"][field_name]["enum"]) == set(field.choices)
    if etype.law_form:
        coefficient = next(k for k in etype.fields if k != "law")
        alternatives = [set(alt["required"]) for alt in target["oneOf"]]
        assert sorted(alternatives, key=sorted) == sorted([{coefficient}, {"law"}], key=sorted)


# --- docs/model-format.md --------------------------------------------------------------


def _documented_models() -> list[str]:
    text = (ROOT / "docs" / "model-format.md").read_text(encoding="utf-8")
    blocks = text.split("```yaml\n")[1:]
    return [b.split("```")[0] for b in blocks if b.startswith("bgc:")]


def test_documented_example_is_the_zoo_file_and_valid():
    documented = _documented_models()
    assert documented, "docs/model-format.md has no complete example"
    zoo = ROOT / "models" / "single_link_manipulator.yaml"
    example = read_yaml(documented[0], "model-format.md")
    assert example == read_yaml(zoo.read_text(encoding="utf-8"), str(zoo))
    for text in documented:
        assert _errors(read_yaml(text, "model-format.md")) == []
        assert _loads(text)


def _documented_key_tables() -> list[dict[str, dict[str, str]]]:
    """Every table of docs/model-format.md whose first column is "Key": key -> its row."""
    text = (ROOT / "docs" / "model-format.md").read_text(encoding="utf-8")
    tables = []
    for block in text.split("\n\n"):
        rows = [line for line in block.splitlines() if line.startswith("|")]
        if not rows or not rows[0].startswith("| Key |"):
            continue
        header = [cell.strip() for cell in rows[0].strip("|").split("|")]
        table = {}
        for row in rows[2:]:
            cells = dict(zip(header, (c.strip() for c in row.strip("|").split("|")), strict=False))
            for key in re.findall(r"`([^`]+)`", cells["Key"]):
                table[key] = cells
        tables.append(table)
    return tables


@pytest.mark.parametrize(
    ("first", "table"),
    [
        ("bgc", spec.DOCUMENT),
        ("form", vocabulary.OBSERVER),
        ("dt", spec.DETECTION),
        ("name", scenarios.SCENARIO),
        ("file", scenarios.SIGNAL_FILE),
        ("fault", scenarios.FAULT_EVENT),
    ],
    ids=["top level", "observer", "detection", "scenario", "signal file", "fault event"],
)
def test_documented_key_tables_match_the_spec(first: str, table: spec.Table):
    """The docs list every key in the spec's order, with its default and whether required."""
    (documented,) = [t for t in _documented_key_tables() if next(iter(t)) == first]
    assert list(documented) == list(table.names)
    for key in table.keys:
        row = documented[key.name]
        if "Required" in row:
            assert row["Required"] == ("yes" if key.name in table.required else "no"), key.name
        if "Default" in row:
            assert row["Default"].replace("`", "") == key.default, key.name


def test_documented_defaults_are_the_ones_applied():
    """The spec's defaults (which the docs' tables show) are those the code applies."""
    applied = {
        **{f.name: f.default for f in dataclasses.fields(Settings)},
        **{f"detection.{f.name}": f.default for f in dataclasses.fields(Detection)},
    }
    keys = [(SETTING_FIELDS.get(k.name), k) for k in vocabulary.OBSERVER.keys]
    keys += [(f"detection.{k.name}", k) for k in spec.DETECTION.keys]
    compared = 0
    for name, key in keys:
        if name not in applied or applied[name] is dataclasses.MISSING:
            continue  # read elsewhere (ranges, region, operating point, thresholds)
        value, compared = applied[name], compared + 1
        if value is None:
            assert key.default in ("none", "slowest observer mode"), key.name
        elif isinstance(value, bool | str):
            assert key.default == (str(value).lower() if isinstance(value, bool) else value)
        else:
            assert float(key.default) == value, key.name
    assert compared == 18
