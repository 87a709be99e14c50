"""Load and validate a ``bgc: 1`` model file.

:func:`load_model` reads YAML 1.2 (:mod:`bgc.bondgraph.yamlio` keeps line numbers and rejects
duplicate keys) and :func:`build_model` checks the document part by part, each part a pure
function of the document (and of the parts it names) that returns a frozen value and the
problems it found: :func:`read_document` (the top-level keys, version, name), then the
parameters, the inputs, the elements, the bonds, the names bgc generates, the ports, and the
design sections (:func:`bgc.bondgraph.sections.read_sections`). The keys each mapping may hold
are declared once, in :mod:`bgc.bondgraph.spec`. Either every part is clean and a frozen
:class:`~bgc.bondgraph.model.Model` is returned, or one
:class:`~bgc.bondgraph.errors.ModelError` lists every problem found, each with file, line,
element and what was expected and found.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import sympy

from .elements import DETECTOR_JUNCTION, TYPE_NAMES, Family, Law, linear_law
from .errors import ModelError, Problem, did_you_mean
from .expr import RESERVED_NAMES, ExpressionError, is_identifier, parse_expression, parse_law
from .model import TIME, Bond, Element, Model, Parameter
from .sections import read_sections
from .spec import (
    DOCUMENT,
    FLAG,
    FORMAT_VERSION,
    INPUT,
    INVALID,
    MODEL_SECTIONS,
    PARAMETER,
    TEXT,
    Add,
    choice,
    collecting,
    keep,
    read_table,
)
from .yamlio import LocatedMap, percentage, read_yaml
from .yamlio import describe as _describe
from .yamlio import finite_number as _number
from .yamlio import line_of as _line

MAX_FILE_BYTES = 20_000_000

#: A problem before its file is known: (line, where, message).
Found = tuple[int | None, str, str]


@dataclass(frozen=True)
class Parameters:
    """The ``parameters`` section: the valid parameters, and the names declared with an
    invalid value (known to expressions, so that they are not reported again as unknown)."""

    parameters: tuple[Parameter, ...] = ()
    declared: tuple[str, ...] = ()


@dataclass(frozen=True)
class Inputs:
    """The ``inputs`` section: names in order, and the units of those that declare one."""

    names: tuple[str, ...] = ()
    units: Mapping[str, str] | None = None


@dataclass(frozen=True)
class Elements:
    """The ``elements`` section: each entry's node by id, the elements read, the symbols."""

    nodes: Mapping[str, LocatedMap]
    elements: tuple[Element, ...]
    symbols: Mapping[str, sympy.Symbol]

    @property
    def by_id(self) -> Mapping[str, Element]:
        return {e.id: e for e in self.elements}


@dataclass(frozen=True)
class Bonds:
    """The ``bonds`` section, and the elements bonded to one of unknown type (whose ports
    are not checked: the unknown type is reported already)."""

    bonds: tuple[Bond, ...]
    incomplete: frozenset[str]


def load_model(path: str | Path) -> Model:
    """Read, parse and validate a model file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        Listing every problem in the file.
    """
    file = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ModelError([Problem(file, None, "file", f"cannot read: {exc.strerror}")]) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ModelError(
            [Problem(file, None, "file", f"larger than {MAX_FILE_BYTES} bytes ({len(raw)})")]
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError([Problem(file, None, "file", f"not UTF-8 text: {exc.reason}")]) from None
    return load_model_text(text, file)


def load_model_text(text: str, file: str = "<string>") -> Model:
    """Parse and validate a model given as YAML text.

    Examples
    --------
    >>> m = load_model_text('''
    ... bgc: 1
    ... name: rc
    ... parameters: {R: 1.0, C: 2.0}
    ... inputs: [V]
    ... elements:
    ...   src: {type: Se, effort: V}
    ...   j: {type: "1"}
    ...   r: {type: R, resistance: R}
    ...   c: {type: C, capacitance: C}
    ... bonds: [src -> j, j -> r, j -> c]
    ... ''')
    >>> [e.id for e in m.elements], len(m.bonds)
    (['src', 'j', 'r', 'c'], 3)
    """
    return build_model(read_yaml(text, file), file)


def build_model(doc: Any, file: str) -> Model:
    """Check a located YAML document part by part and build the model.

    Parameters
    ----------
    doc : object
        What :func:`bgc.bondgraph.yamlio.read_yaml` returned.
    file : str
        Where the document came from, for the problems.

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        Listing every problem of every part, by line.
    """
    if not isinstance(doc, LocatedMap):
        keys = ", ".join(MODEL_SECTIONS)
        message = f"expected a mapping with keys {keys}, found {_describe(doc)}"
        raise ModelError([Problem(file, 1, "model", message)])
    (name, description), found = read_document(doc)
    parameters, found_parameters = read_parameters(doc)
    inputs, found_inputs = read_inputs(doc)
    elements, found_elements = read_elements(doc, parameters, inputs)
    bonds, found_bonds = read_bonds(doc, elements)
    by_id = elements.by_id
    names = set(p.name for p in parameters.parameters)
    sections, found_sections = read_sections(
        doc, by_id, names, set(elements.symbols), inputs.names, Path(file).parent
    )
    problems = (
        *found,
        *found_parameters,
        *found_inputs,
        *found_elements,
        *found_bonds,
        *check_generated_names(doc, elements),
        *check_ports(doc, elements, bonds),
        *found_sections,
    )
    if problems:
        ordered = sorted(problems, key=lambda p: (p[0] or 0, p[1]))
        raise ModelError(Problem(file, *p) for p in ordered)
    return Model(
        file=file,
        name=name,
        description=description,
        parameters=parameters.parameters,
        inputs=inputs.names,
        elements=elements.elements,
        bonds=bonds.bonds,
        symbols=elements.symbols,
        sections=sections,
        warnings=warnings(doc, parameters, inputs, elements),
        input_units=dict(inputs.units or {}),
    )


def read_document(doc: LocatedMap) -> tuple[tuple[str, str], tuple[Found, ...]]:
    """The top level: unknown sections, the format version, the name and the description.

    Returns
    -------
    tuple of (str, str)
        The name and the description.
    tuple of (line, where, message)
        Every problem found in it.
    """
    found, add = collecting()
    read_table(doc, DOCUMENT, "", add)
    version = doc.get("bgc")
    if version is None:
        add(1, "bgc", f"missing format version: expected 'bgc: {FORMAT_VERSION}'")
    elif isinstance(version, bool) or version != FORMAT_VERSION:
        add(
            _line(doc, "bgc"),
            "bgc",
            f"expected format version {FORMAT_VERSION}, found {_describe(version)}",
        )
    name = doc.get("name")
    if not is_identifier(name):
        add(
            _line(doc, "name") or 1,
            "name",
            f"expected the model name as an identifier, found {_describe(name)}",
        )
    description = doc.get("description", "")
    if not isinstance(description, str):
        add(
            _line(doc, "description"),
            "description",
            f"expected text, found {_describe(description)}",
        )
        description = ""
    return (str(name), description), tuple(found)


def warnings(
    doc: LocatedMap, parameters: Parameters, inputs: Inputs, elements: Elements
) -> tuple[str, ...]:
    """Design sections without an observer, unused parameters and inputs.

    Returns
    -------
    tuple of str
        The warnings, in that order.
    """
    found: list[str] = []
    if "observer" not in doc:
        found += [
            f"section '{k}' is checked but not used without an 'observer' section"
            for k in ("faults", "disturbances", "initial")
            if k in doc
        ]
    used = set()
    for element in elements.elements:
        for value in element.attrs.values():
            if isinstance(value, sympy.Basic):
                used |= {s.name for s in value.free_symbols}
            elif isinstance(value, Law):
                used |= {s.name for s in value.expression.free_symbols}
    for p in parameters.parameters:
        if p.name not in used and not p.name.endswith("_offset"):
            found.append(f"parameter '{p.name}' is not used by any element")
    for u in inputs.names:
        if u not in used:
            found.append(f"input '{u}' is not used by any element")
    return tuple(found)


# --- parameters and inputs ---------------------------------------------------------------


def read_parameters(doc: LocatedMap) -> tuple[Parameters, tuple[Found, ...]]:
    """The ``parameters`` section: a number, or ``{value, unit, description, uncertainty}``.

    Returns
    -------
    Parameters
    tuple of (line, where, message)
        Every problem found in it.
    """
    node = doc.get("parameters", LocatedMap())
    if node is None:
        return Parameters(), ()
    if not isinstance(node, LocatedMap):
        message = f"expected a mapping name: value, found {_describe(node)}"
        return Parameters(), ((_line(doc, "parameters"), "parameters", message),)
    found, add = collecting()
    parameters, declared = [], []
    for name, spec in node.items():
        where, line = f"parameters.{name}", _line(node, name)
        if not is_identifier(name) or name in RESERVED_NAMES:
            add(
                line,
                where,
                f"expected a parameter name (an identifier, not a "
                f"keyword or one of {', '.join(sorted(RESERVED_NAMES))}"
                f"), found {name!r}",
            )
            continue
        fields: dict[str, Any] = {"value": spec}
        if isinstance(spec, LocatedMap):
            texts_too = {} if "value" in spec else {"unit": keep, "description": keep}
            fields = read_table(spec, PARAMETER, where, add, **texts_too)
            if "value" not in spec:
                add(line, where, "missing 'value'")
                continue
            line = _line(spec, "value") or line
        number = _number(fields["value"])
        if number is None:
            add(line, where, f"expected a finite number, found {_describe(fields['value'])}")
            declared.append(str(name))
            continue
        interval = None
        if fields.get("uncertainty") is not None:
            interval = _uncertainty(
                fields["uncertainty"], number, _line(spec, "uncertainty"), where, add
            )
        unit, description = fields.get("unit"), fields.get("description")
        parameters.append(Parameter(str(name), number, unit, description, line, interval))
    return Parameters(tuple(parameters), tuple(declared)), tuple(found)


def _uncertainty(
    node: Any, value: float, line: int | None, where: str, add: Add
) -> tuple[float, float] | None:
    """``uncertainty: 5%`` (relative, of the value) or ``[lo, hi]`` (containing the value)."""
    fraction = percentage(node)
    if fraction is not None:
        if fraction >= 0:
            half = abs(value) * fraction
            return (value - half, value + half)
    elif isinstance(node, list) and len(node) == 2:
        lo, hi = _number(node[0]), _number(node[1])
        if lo is not None and hi is not None and lo <= value <= hi:
            return (lo, hi)
        if lo is not None and hi is not None:
            add(
                line,
                where,
                f"expected uncertainty [lo, hi] with lo <= {value:g} <= hi (the box must "
                f"contain the value), found [{lo:g}, {hi:g}]",
            )
            return None
    add(
        line,
        where,
        f"expected uncertainty as a percentage such as '5%' or as [lo, hi] "
        f"around the value {value:g}, found {_describe(node)}",
    )
    return None


def read_inputs(doc: LocatedMap) -> tuple[Inputs, tuple[Found, ...]]:
    """The ``inputs`` section: names, or ``{name, unit, description}``.

    Returns
    -------
    Inputs
    tuple of (line, where, message)
        Every problem found in it.
    """
    node = doc.get("inputs", [])
    if node is None:
        return Inputs(), ()
    if not isinstance(node, list):
        message = f"expected a list of input names, found {_describe(node)}"
        return Inputs(), ((_line(doc, "inputs"), "inputs", message),)
    found, add = collecting()
    names, units = [], {}
    for i, entry in enumerate(node):
        name = entry
        if isinstance(entry, LocatedMap):  # long form {name, unit, description}
            fields = read_table(entry, INPUT, f"inputs[{i}]", add)
            name = entry.get("name")
            if is_identifier(name) and fields.get("unit"):
                units[str(name)] = str(fields["unit"])
        if not is_identifier(name) or name in RESERVED_NAMES:
            add(
                _line(node, i),
                f"inputs[{i}]",
                f"expected an input name (an identifier), or {{name, unit, "
                f"description}}, found {_describe(name)}",
            )
        else:
            names.append(str(name))
    return Inputs(tuple(names), units), tuple(found)


# --- elements ------------------------------------------------------------------------------


def read_elements(
    doc: LocatedMap, parameters: Parameters, inputs: Inputs
) -> tuple[Elements, tuple[Found, ...]]:
    """The ``elements`` section, with the symbols their expressions may use (parameters,
    inputs, the signals detectors name, and ``t``).

    Returns
    -------
    Elements
    tuple of (line, where, message)
        Every problem found in it.
    """
    found, add = collecting()
    node: Any = doc.get("elements")
    nodes = _element_nodes(doc, node, add)
    signals = _signals(nodes, add)
    symbols = _symbols(doc, parameters, inputs, signals, add)
    elements = tuple(
        e for e in (_element(node, k, v, symbols, add) for k, v in nodes.items()) if e is not None
    )
    if not any(e.family is not Family.DETECTOR for e in elements) and nodes:
        add(_line(doc, "elements"), "elements", "no power elements: only detectors")
    return Elements(nodes, elements, symbols), tuple(found)


def _element_nodes(doc: LocatedMap, node: Any, add: Add) -> dict[str, LocatedMap]:
    if node is None:
        add(1, "elements", "missing section 'elements'")
        return {}
    if not isinstance(node, LocatedMap):
        add(
            _line(doc, "elements"),
            "elements",
            f"expected a mapping id: {{type, ...}}, found {_describe(node)}",
        )
        return {}
    nodes = {}
    for key, spec in node.items():
        where, line = f"elements.{key}", _line(node, key)
        if not is_identifier(key):
            add(line, where, f"expected an element id (an identifier), found {key!r}")
            continue
        if not isinstance(spec, LocatedMap):
            add(line, where, f"expected a mapping {{type: ..., ...}}, found {_describe(spec)}")
            continue
        nodes[str(key)] = spec
    return nodes


def _signals(nodes: Mapping[str, LocatedMap], add: Add) -> dict[str, str]:
    """Signal name -> detector id, for detectors that name their signal."""
    signals: dict[str, str] = {}
    for key, spec in nodes.items():
        etype = TYPE_NAMES.get(str(spec.get("type")))
        if "signal" not in spec or etype is None or etype.family is not Family.DETECTOR:
            continue
        signal = spec["signal"]
        where = f"elements.{key}"
        if not is_identifier(signal) or signal in RESERVED_NAMES:
            add(
                _line(spec, "signal"),
                where,
                f"expected a signal name (an identifier, not a keyword or a "
                f"reserved name), found {_describe(signal)}",
            )
        elif signal in signals:
            add(
                _line(spec, "signal"),
                where,
                f"signal '{signal}' is already measured by '{signals[signal]}'",
            )
        else:
            signals[str(signal)] = key
    return signals


def _symbols(
    doc: LocatedMap,
    parameters: Parameters,
    inputs: Inputs,
    signals: Mapping[str, str],
    add: Add,
) -> dict[str, sympy.Symbol]:
    owners: dict[str, str] = {}
    kinds = (
        ("parameter", [p.name for p in parameters.parameters]),
        ("input", list(inputs.names)),
        ("signal", list(signals)),
    )
    for kind, names in kinds:
        for name in names:
            if name in owners:
                section = {"parameter": "parameters", "input": "inputs", "signal": "elements"}[kind]
                add(
                    _line(doc, section),
                    f"{section}.{name}",
                    f"name '{name}' is both a {owners[name]} and a {kind}",
                )
            else:
                owners[name] = kind
    symbols = {name: sympy.Symbol(name, real=True) for name in (*owners, *parameters.declared)}
    symbols["t"] = TIME
    return symbols


def _element(
    elements_node: LocatedMap,
    key: str,
    spec: LocatedMap,
    symbols: Mapping[str, sympy.Symbol],
    add: Add,
) -> Element | None:
    where, line = f"elements.{key}", _line(elements_node, key)
    written = spec.get("type")
    if isinstance(written, int) and not isinstance(written, bool) and written in (0, 1):
        written = str(written)
    if not isinstance(written, str) or written not in TYPE_NAMES:
        add(
            _line(spec, "type") or line,
            where,
            f"unknown element type {_describe(written)}"
            f"{did_you_mean(str(written), TYPE_NAMES)}; "
            f"expected one of {', '.join(TYPE_NAMES)}",
        )
        return None
    etype = TYPE_NAMES[written]
    for field_name in spec:
        if field_name != "type" and field_name not in etype.fields:
            allowed = ", ".join(etype.fields) or "no other fields"
            add(
                _line(spec, field_name),
                where,
                f"unknown field '{field_name}' for {etype.name}"
                f"{did_you_mean(str(field_name), etype.fields)}; allowed: {allowed}",
            )
    attrs: dict[str, object] = {}
    for field_name, fspec in etype.fields.items():
        if field_name not in spec:
            if fspec.required:
                add(line, where, f"{etype.name} needs '{field_name}'")
            continue
        value, fline = spec[field_name], _line(spec, field_name)
        if fspec.kind == "expr":
            try:
                attrs[field_name] = parse_expression(value, symbols)
            except ExpressionError as exc:
                add(fline, where, f"{field_name}: {exc}")
        elif fspec.kind == "name":
            attrs[field_name] = str(value)  # checked in signals()
        elif fspec.kind != "law":  # the kinds of the format, without a "did you mean"
            kind = {"bool": FLAG, "text": TEXT}.get(fspec.kind) or choice(*fspec.choices)
            prefixed = _prefixed(add, f"{field_name}: ")
            result = replace(kind, suggest=()).check(value, fline, where, field_name, prefixed)
            if result is not INVALID and (result or fspec.kind == "bool"):
                attrs[field_name] = str(result) if isinstance(result, str) else result
    if etype.law_form:
        law = _law(etype, spec, attrs, symbols, where, line, add)
        if law is None:
            return Element(key, etype, written, attrs, line)
        coefficient_field = next(k for k in etype.fields if k != "law")
        attrs = {
            "law": law,
            **{k: v for k, v in attrs.items() if k not in ("law", coefficient_field)},
        }
    if etype.family is Family.SOURCE:
        attrs.setdefault("known", True)
    modulus = attrs.get("modulus")
    if isinstance(modulus, sympy.Expr) and modulus.is_zero:
        add(_line(spec, "modulus"), where, "modulus must not be zero")
    return Element(key, etype, written, attrs, line)


def _prefixed(add: Add, prefix: str) -> Add:
    return lambda line, where, message: add(line, where, prefix + message)


def _law(
    etype: Any,
    spec: LocatedMap,
    attrs: dict[str, object],
    symbols: Mapping[str, sympy.Symbol],
    where: str,
    line: int | None,
    add: Add,
) -> Law | None:
    coefficient_field = next(k for k in etype.fields if k != "law")
    given = [k for k in (coefficient_field, "law") if k in spec]
    if len(given) != 1:
        add(
            line,
            where,
            f"{etype.name} needs exactly one of '{coefficient_field}' or 'law', found {len(given)}",
        )
        return None
    if coefficient_field in spec:
        coefficient = attrs.get(coefficient_field)
        if not isinstance(coefficient, sympy.Expr):
            return None
        if TIME in coefficient.free_symbols:
            add(
                _line(spec, coefficient_field),
                where,
                f"{coefficient_field} may not depend on t; use 'law'",
            )
            return None
        if coefficient.is_zero:
            add(_line(spec, coefficient_field), where, f"{coefficient_field} must not be zero")
            return None
        return linear_law(etype, coefficient)
    try:
        output, inp, expression, variable = parse_law(spec["law"], etype.law_form, symbols)
    except ExpressionError as exc:
        add(_line(spec, "law"), where, f"law: {exc}")
        return None
    return Law(output, inp, expression, variable)


# --- bonds and ports ------------------------------------------------------------------------


def read_bonds(doc: LocatedMap, elements: Elements) -> tuple[Bonds, tuple[Found, ...]]:
    """The ``bonds`` section: ``"tail -> head"`` between elements of the model.

    Returns
    -------
    Bonds
    tuple of (line, where, message)
        Every problem found in it.
    """
    node = doc.get("bonds")
    if node is None:
        return Bonds((), frozenset()), ((1, "bonds", "missing section 'bonds'"),)
    if not isinstance(node, list):
        message = f"expected a list of 'a -> b' bonds, found {_describe(node)}"
        return Bonds((), frozenset()), ((_line(doc, "bonds"), "bonds", message),)
    found, add = collecting()
    nodes, by_id = elements.nodes, elements.by_id
    bonds, incomplete = [], set()
    for i, text in enumerate(node):
        where, line = f"bond {i + 1}", _line(node, i)
        parts = text.split("->") if isinstance(text, str) else []
        if len(parts) != 2 or not all(p.strip() for p in parts):
            add(line, where, f"expected 'tail -> head', found {_describe(text)}")
            continue
        tail, head = (p.strip() for p in parts)
        missing = [e for e in (tail, head) if e not in nodes]
        for e in missing:
            add(
                line,
                where,
                f"bond '{text}' refers to unknown element '{e}'{did_you_mean(e, nodes)}",
            )
        if missing:
            continue
        if tail == head:
            add(line, where, f"bond '{text}' connects '{tail}' to itself")
            continue
        if tail not in by_id or head not in by_id:
            incomplete |= {tail, head}
            continue  # an element of unknown type, already reported
        power = not (by_id[head].family is Family.DETECTOR or by_id[tail].family is Family.DETECTOR)
        bonds.append(Bond(i + 1, tail, head, power, line))
    return Bonds(tuple(bonds), frozenset(incomplete)), tuple(found)


def check_generated_names(doc: LocatedMap, elements: Elements) -> tuple[Found, ...]:
    """Names bgc generates (signals, outputs, output errors, states) must not clash.

    Returns
    -------
    tuple of (line, where, message)
        Every problem found.
    """
    found, add = collecting()
    node = doc.get("elements")
    taken: dict[str, str] = {name: "a model name" for name in elements.symbols}

    def claim(e: Element, name: str, owner: str, clash: str) -> None:
        """Take ``name`` for ``owner``; ``clash`` says what clashes with ``{other}``."""
        if name in taken:
            message = clash.format(name=name, other=taken[name])
            add(_line(node, e.id), f"elements.{e.id}", message)
        taken[name] = owner

    detectors = [e for e in elements.elements if e.family is Family.DETECTOR]
    for e in detectors:
        if "signal" not in e.attrs and e.attrs.get("measures") in ("displacement", "momentum"):
            claim(
                e,
                f"{e.id}_signal",
                f"the signal of '{e.id}'",
                "its unnamed signal '{name}' clashes with {other}; give the detector a "
                "'signal' name",
            )
    for e in detectors:
        claim(
            e,
            e.id,
            f"detector '{e.id}'",
            "detector id '{name}' names an output and clashes with {other}",
        )
    for e in elements.elements:
        unknown_source = e.family is Family.SOURCE and e.attrs.get("known") is False
        if (e.family is Family.DETECTOR or unknown_source) and e.id in RESERVED_NAMES:
            add(
                _line(node, e.id),
                f"elements.{e.id}",
                f"'{e.id}' is a reserved name; a detector or unknown source names "
                "a signal of the ARRs, so its id may not be one",
            )
        if e.family is Family.DETECTOR:
            claim(
                e,
                f"e_{e.id}",
                f"the output error of '{e.id}'",
                "the name of its output error '{name}' clashes with {other}",
            )
        if unknown_source:
            claim(
                e,
                e.id,
                f"the unknown source '{e.id}'",
                "an unknown source names its unknown signal: '{name}' clashes with {other}",
            )
    for e in elements.elements:
        if e.family is Family.STORAGE:
            state = f"{e.type.state_prefix}_{e.id}"
            claim(e, state, f"the state of '{e.id}'", "its state '{name}' clashes with {other}")
    return tuple(found)


def check_ports(doc: LocatedMap, elements: Elements, bonds: Bonds) -> tuple[Found, ...]:
    """Each element's power bonds: how many, and which way; a detector's one signal bond.

    Returns
    -------
    tuple of (line, where, message)
        Every problem found.
    """
    found, add = collecting()
    node, by_id = doc.get("elements"), elements.by_id
    into: dict[str, list[Bond]] = {e.id: [] for e in elements.elements}
    out_of: dict[str, list[Bond]] = {e.id: [] for e in elements.elements}
    for b in bonds.bonds:
        into[b.head].append(b)
        out_of[b.tail].append(b)
    for e in elements.elements:
        where, line = f"elements.{e.id}", _line(node, e.id)
        if e.id in bonds.incomplete:
            continue
        if e.family is Family.DETECTOR:
            _check_detector(e, into[e.id], out_of[e.id], by_id, where, line, add)
            continue
        power_in = [b for b in into[e.id] if b.power]
        power_out = [b for b in out_of[e.id] if b.power]
        if e.family is Family.JUNCTION and len(power_in) + len(power_out) == 0:
            add(line, where, "junction has no power bonds")
            continue
        fits_in, fits_out = (
            _fits(len(power_in), e.type.ports.into),
            _fits(len(power_out), e.type.ports.out_of),
        )
        if fits_in and fits_out:
            continue
        reversed_fits = _fits(len(power_out), e.type.ports.into) and _fits(
            len(power_in), e.type.ports.out_of
        )
        if reversed_fits and len(power_in) + len(power_out) == 1:
            # a one-port written the wrong way round: one line, on the bond's line
            (bond,) = power_in + power_out
            add(
                bond.line or line,
                where,
                f"bond {bond.index} '{bond}' is the wrong way round: "
                f"{_DIRECTIONS[e.family]}; write '{bond.head} -> {bond.tail}'",
            )
            continue
        add(
            line,
            where,
            f"a {e.type.name} takes {_count(e.type.ports.into)} power bond(s) "
            f"into it and {_count(e.type.ports.out_of)} out of it "
            f"({_DIRECTIONS[e.family]}), found {len(power_in)} into it"
            f"{_bond_list(power_in)} and {len(power_out)} out of it"
            f"{_bond_list(power_out)}",
        )
    return tuple(found)


def _check_detector(
    e: Element,
    into: list[Bond],
    out_of: list[Bond],
    by_id: Mapping[str, Element],
    where: str,
    line: int | None,
    add: Add,
) -> None:
    junction_type = DETECTOR_JUNCTION[e.type.name]
    if out_of:
        bond = out_of[0]
        add(
            bond.line,
            where,
            f"bond {bond.index} '{bond}' is the wrong way round: a detector only "
            f"receives a bond (junction -> {e.id}); write "
            f"'{bond.head} -> {bond.tail}'",
        )
    if len(into) + len(out_of) != 1:
        add(
            line,
            where,
            f"a detector needs exactly one bond, found "
            f"{len(into) + len(out_of)}" + _bond_list(into + out_of),
        )
        return
    if into:
        source = by_id[into[0].tail]
        if source.family is not Family.JUNCTION or source.type.name != junction_type:
            add(
                into[0].line,
                where,
                f"{e.type.name} must be bonded from a {junction_type}-junction, "
                f"found {source.type.name} '{source.id}'",
            )


_DIRECTIONS = {
    Family.SOURCE: "a source's bond points away from it: 'source -> junction'",
    Family.STORAGE: "a storage element's bond points into it: 'junction -> element'",
    Family.RESISTOR: "a resistor's bond points into it: 'junction -> element'",
    Family.TWO_PORT: "port 1 is the bond into it, port 2 the bond out of it",
    Family.JUNCTION: "",
}


def _fits(count: int, allowed: tuple[int, int | None]) -> bool:
    low, high = allowed
    return count >= low and (high is None or count <= high)


def _count(allowed: tuple[int, int | None]) -> str:
    low, high = allowed
    return (
        f"exactly {low}"
        if low == high
        else (f"at least {low}" if high is None else f"{low} to {high}")
    )


def _bond_list(bonds: list[Bond]) -> str:
    """`` (bond 3 'a -> b', bond 5 'a -> c')``: bonds by their 1-based number and text."""
    return f" ({', '.join(f'bond {b.index} {str(b)!r}' for b in bonds)})" if bonds else ""
