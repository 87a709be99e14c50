"""The observer-design, detection and scenario sections of a model: ``faults``,
``disturbances``, ``initial``, ``observer``, ``detection``, ``scenarios`` (the last read by
:mod:`bgc.bondgraph.scenarios`).

:func:`read_sections` checks them against their tables (:mod:`bgc.bondgraph.spec`; the
``observer`` keys are the synthesis' vocabulary, :mod:`bgc.synthesis.vocabulary`) and against
the model's names, and returns frozen values with every problem found. What depends on the
compiled plant (matrix dimensions, state names in ``ranges``) is checked when the sections are
bound to the plant (:mod:`bgc.synthesis.setup`), again with lines. :func:`derive_schema` writes
the tables into the JSON Schema (``python -m bgc.bondgraph.sections`` rewrites the packaged
file; tests/test_schema.py checks that it is up to date).

A channel section is either matrices (``Q1``/``Q2`` for faults, ``D1``/``D2`` for
disturbances, in the compiled state order) or a list of named entries::

    faults:
      - {name: f_act, at: amp}        # additive on a source's value or a detector's output
      - {name: f_B, parameter: B}     # a component fault: dB times where B acts
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from bgc.synthesis.vocabulary import OBSERVER

from . import scenarios as scenario_spec
from .elements import Family
from .errors import did_you_mean
from .expr import RESERVED_NAMES, is_identifier
from .model import Channels, Detection, Element, Entry, Initial, ObserverSpec, Sections
from .spec import (
    DERIVATIVE,
    DESIGN_SECTIONS,
    DETECTION,
    DOCUMENT,
    ENTRY,
    INITIAL,
    INPUT,
    INVALID,
    MATRICES,
    NONNEGATIVE,
    PARAMETER,
    POSITIVE,
    TEXT,
    THRESHOLDS,
    Add,
    Kind,
    Table,
    collecting,
    is_mapping,
    keep,
    read_table,
)
from .yamlio import LocatedMap, describe, line_of

#: Matrix names of each channel section: (state rows, output rows).
CHANNEL_MATRICES = {section: table.names for section, table in MATRICES.items()}
#: Where each table's mapping is in the JSON Schema.
SCHEMA_TABLES: Mapping[str, Table] = {
    "": DOCUMENT,
    "$defs/parameter": PARAMETER,
    "properties/inputs/items/oneOf/1": INPUT,
    "$defs/channelEntry": ENTRY,
    "properties/faults/oneOf/0": MATRICES["faults"],
    "properties/disturbances/oneOf/0": MATRICES["disturbances"],
    "properties/initial": INITIAL,
    "properties/observer": OBSERVER,
    "properties/detection": DETECTION,
    "properties/scenarios/items": scenario_spec.SCENARIO,
    "$defs/signalFile": scenario_spec.SIGNAL_FILE,
    "$defs/faultEvent": scenario_spec.FAULT_EVENT,
    "$defs/noise": scenario_spec.NOISE,
}
SCHEMA_FILE = Path(__file__).with_name("schema") / "model.schema.json"


def _channels(
    node: Any,
    line: int | None,
    section: str,
    elements: Mapping[str, Element],
    parameters: set[str],
    taken: set[str],
    add: Add,
) -> Channels | None:
    names = CHANNEL_MATRICES[section]
    if isinstance(node, LocatedMap):
        matrices = read_table(node, MATRICES[section], section, add)
        if not node:
            add(line, section, f"expected {' and/or '.join(names)}, found an empty mapping")
        if len(matrices) == 2 and matrices[names[0]].shape[1] != matrices[names[1]].shape[1]:
            add(
                line,
                section,
                f"{names[0]} has {matrices[names[0]].shape[1]} columns and "
                f"{names[1]} {matrices[names[1]].shape[1]}: one column per "
                f"{section[:-1]}",
            )
        return Channels(section, matrices, (), line)
    if not isinstance(node, list) or not node:
        add(
            line,
            section,
            f"expected {' and '.join(names)} matrices or a list of named entries "
            f"{{name, at | parameter}}, found {describe(node)}",
        )
        return None
    entries = []
    seen: dict[str, int | None] = {}
    for i, item in enumerate(node):
        where, item_line = f"{section}[{i}]", line_of(node, i) or line
        if not isinstance(item, LocatedMap):
            add(item_line, where, f"expected {{name, at | parameter}}, found {describe(item)}")
            continue
        read_table(item, ENTRY, where, add, description=keep)
        name = item.get("name")
        if not is_identifier(name) or name in RESERVED_NAMES:
            add(
                line_of(item, "name") or item_line,
                where,
                f"expected a name (an identifier), found {describe(name)}",
            )
            name = None
        elif name in seen:
            add(line_of(item, "name"), where, f"'{name}' is already named on line {seen[name]}")
        elif name in taken:
            add(line_of(item, "name"), where, f"'{name}' is already a name in the model")
        else:
            seen[str(name)] = line_of(item, "name")
        at, parameter = item.get("at"), item.get("parameter")
        if (at is None) == (parameter is None):
            add(
                item_line,
                where,
                "expected exactly one of 'at' (a source or detector) and 'parameter'",
            )
        elif at is not None:
            element = elements.get(at) if isinstance(at, str) else None
            if element is None:
                add(
                    line_of(item, "at"),
                    where,
                    f"'at' names no element: {describe(at)}{did_you_mean(str(at), elements)}",
                )
                at = None
            elif element.family not in (Family.SOURCE, Family.DETECTOR):
                add(
                    line_of(item, "at"),
                    where,
                    f"'at' must be a source or a detector; "
                    f"'{at}' is {element.written_type} (for a component fault name its "
                    f"parameter)",
                )
                at = None
        elif not isinstance(parameter, str) or parameter not in parameters:
            add(
                line_of(item, "parameter"),
                where,
                f"'parameter' names no parameter: "
                f"{describe(parameter)}{did_you_mean(str(parameter), parameters)}",
            )
            parameter = None
        description = item.get("description")
        if description is not None:
            description = TEXT.check(description, line_of(item, "description"), where, "", add)
        if name is not None and (at or parameter):
            text = description if isinstance(description, str) else None
            entries.append(Entry(str(name), at, parameter, item_line, text))
    return Channels(section, {}, tuple(entries), line)


def _initial(node: Any, line: int | None, add: Add) -> Initial | None:
    if not is_mapping(node, line, "initial", "{x: [...], x_hat: [...]}", add):
        return None
    vectors = read_table(node, INITIAL, "initial", add)
    lines = {k: line_of(node, k) for k in INITIAL.names}
    return Initial(vectors.get("x"), vectors.get("x_hat"), lines)


def _observer(node: Any, line: int | None, add: Add) -> ObserverSpec | None:
    if node is None:
        node = LocatedMap()
    if not is_mapping(
        node, line, "observer", f"a mapping of settings ({', '.join(OBSERVER.names)})", add
    ):
        return None
    values = read_table(node, OBSERVER, "observer", add)
    ranges, region = values.pop("ranges", {}), values.pop("region", ())
    point = values.pop("operating_point", None)
    lines = {k: line_of(node, k) for k in node}
    return ObserverSpec(values, ranges, lines, line, point, region)


def _detection(node: Any, line: int | None, detectors: set[str], add: Add) -> Detection | None:
    if not is_mapping(node, line, "detection", f"a mapping ({', '.join(DETECTION.names)})", add):
        return None

    def thresholds(node: Any, line: int | None, where: str, add: Add) -> Any:
        kinds = ", ".join(THRESHOLDS.names)
        if not is_mapping(
            node, line, where, f"a mapping kind: {{detector: threshold}} with kinds {kinds}", add
        ):
            return {}
        return read_table(node, THRESHOLDS, where, add, **dict.fromkeys(THRESHOLDS.names, rows))

    def by_detector(kind: Kind, what: str) -> Callable[..., Any]:
        """A reader of a mapping detector -> number of ``kind`` (``what`` names the value)."""

        def read(node: Any, line: int | None, where: str, add: Add) -> Any:
            if not is_mapping(node, line, where, f"detector: {what}", add):
                return {}
            result = {}
            for row, value in node.items():
                if row not in detectors:
                    hint = did_you_mean(str(row), detectors)
                    add(line_of(node, row), f"{where}.{row}", f"no detector named {row!r}{hint}")
                    continue
                number = kind.check(value, line_of(node, row), f"{where}.{row}", "", add)
                if number is not INVALID:
                    result[str(row)] = number
            return result

        return read

    rows = by_detector(POSITIVE, "threshold")

    found: dict[str, Any] = {}

    def derivative(node: Any, line: int | None, where: str, add: Add) -> Any:
        if not is_mapping(node, line, where, f"a mapping ({', '.join(DERIVATIVE.names)})", add):
            return INVALID
        values = read_table(node, DERIVATIVE, where, add)
        method = values.get("method", "backward")
        fit = {k: values[k] for k in ("window", "degree") if k in values}
        found["line"] = line_of(node, "degree") if "degree" in node else line
        if method == "backward":
            for key in fit:
                add(line_of(node, key), f"{where}.{key}", "only for method savitzky-golay")
            return {"method": method}
        missing = [k for k in ("window", "degree") if k not in node]
        if missing:
            add(line, where, f"method savitzky-golay needs {' and '.join(missing)}")
            return INVALID
        if len(fit) == 2 and fit["window"] < fit["degree"] + 1:
            add(
                line_of(node, "window"),
                f"{where}.window",
                f"expected a window of at least degree + 1 = {fit['degree'] + 1} samples "
                f"(a least-squares fit of degree {fit['degree']}), found {fit['window']}",
            )
            return INVALID
        return {"method": method, **fit} if len(fit) == 2 else INVALID

    sigmas = by_detector(NONNEGATIVE, "standard deviation")

    values = read_table(
        node,
        DETECTION,
        "detection",
        add,
        thresholds=thresholds,
        derivative=derivative,
        sigma_y=sigmas,
    )
    return Detection(line=line, derivative_line=found.get("line"), **values)


def read_sections(
    doc: LocatedMap,
    elements: Mapping[str, Element],
    parameters: set[str],
    taken: set[str],
    inputs: tuple[str, ...] = (),
    base: Path = Path("."),
) -> tuple[Sections, tuple[tuple[int | None, str, str], ...]]:
    """Check and read the observer-design sections of a model document.

    Parameters
    ----------
    doc : LocatedMap
        The whole model document.
    elements : mapping of str to Element
        The model's valid elements by id.
    parameters : set of str
        Parameter names.
    taken : set of str
        Every name already used by the model (entry names must differ).
    inputs : tuple of str
        The model's inputs (what scenarios drive).
    base : Path
        The folder of the model file (file signals of scenarios are relative to it).

    Returns
    -------
    Sections
        The sections read.
    tuple of (line, where, message)
        Every problem found in them.
    """
    found, add = collecting()
    lines = {k: line_of(doc, k) for k in DESIGN_SECTIONS}
    channels: dict[str, Channels | None] = {"faults": None, "disturbances": None}
    for section in channels:
        if section in doc:
            read = _channels(
                doc[section], lines[section], section, elements, parameters, taken, add
            )
            taken = taken | {e.name for e in read.entries} if read else taken
            channels[section] = read
    initial = _initial(doc["initial"], lines["initial"], add) if "initial" in doc else None
    observer = _observer(doc["observer"], lines["observer"], add) if "observer" in doc else None
    detectors = {k for k, e in elements.items() if e.family is Family.DETECTOR}
    detection = None
    if "detection" in doc:
        detection = _detection(doc["detection"], lines["detection"], detectors, add)
    faults, disturbances = channels["faults"], channels["disturbances"]
    scenarios: tuple[scenario_spec.Scenario, ...] = ()
    if "scenarios" in doc:
        scenarios = scenario_spec.read_scenarios(
            doc["scenarios"],
            lines["scenarios"],
            inputs=inputs,
            outputs=tuple(sorted(detectors, key=list(elements).index)),
            parameters=parameters,
            faults=faults,
            disturbances=disturbances,
            dt=detection.dt if detection is not None else None,
            initial=initial,
            base=base,
            add=add,
            input_hold=detection.input_hold if detection is not None else "foh",
        )
    sections = Sections(faults, disturbances, initial, observer, detection, scenarios, lines)
    return sections, tuple(found)


def derive_schema(schema: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON Schema with every table's keys, descriptions and value schemas written in.

    Parameters
    ----------
    schema : mapping
        The schema as it stands; what the tables do not describe (element types, names,
        expressions, bonds) is kept.

    Returns
    -------
    dict
    """
    result = copy.deepcopy(dict(schema))
    for pointer, table in SCHEMA_TABLES.items():
        node = result
        for part in pointer.split("/") if pointer else ():
            node = node[int(part)] if isinstance(node, list) else node[part]
        node.pop("required", None)
        node.update(table.schema(node.get("properties")))
        node["additionalProperties"] = False
    return result


if __name__ == "__main__":  # python -m bgc.bondgraph.sections: rewrite the packaged schema
    text = json.dumps(derive_schema(json.loads(SCHEMA_FILE.read_text())), indent=2)
    SCHEMA_FILE.write_text(text + "\n", encoding="utf-8")
