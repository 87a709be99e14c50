"""Load and validate a ``bgc: 1`` model file.

:func:`load_model` reads YAML 1.2 (:mod:`bgc.bondgraph.yamlio` keeps line numbers
and rejects duplicate keys), checks the whole model and either returns a frozen
:class:`~bgc.bondgraph.model.Model` or raises one
:class:`~bgc.bondgraph.errors.ModelError` listing every problem found, each
with file, line, element and what was expected and found.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sympy

from .elements import DETECTOR_JUNCTION, TYPE_NAMES, Family, Law, linear_law
from .errors import ModelError, Problem, did_you_mean
from .expr import RESERVED_NAMES, ExpressionError, is_identifier, parse_expression, parse_law
from .model import TIME, Bond, Element, Model, Parameter
from .sections import read_sections
from .yamlio import LocatedMap, read_yaml
from .yamlio import describe as _describe
from .yamlio import finite_number as _number
from .yamlio import line_of as _line

FORMAT_VERSION = 1
MAX_FILE_BYTES = 20_000_000

TOP_LEVEL_KEYS = ("bgc", "name", "description", "parameters", "inputs", "elements", "bonds")
#: Sections that later stages of bgc will read; accepted and kept, not yet used.
#: The observer-design sections (read by :mod:`bgc.bondgraph.sections`).
DESIGN_SECTIONS = ("faults", "disturbances", "initial", "observer", "detection")
RESERVED_SECTIONS = ("scenarios",)
PARAMETER_KEYS = ("value", "unit", "description", "uncertainty")
INPUT_KEYS = ("name", "unit", "description")


@dataclass
class _Collector:
    """Collects problems while the model is checked (local to one load)."""

    file: str
    problems: list[Problem] = field(default_factory=list)

    def add(self, line: int | None, where: str, message: str) -> None:
        self.problems.append(Problem(self.file, line, where, message))


def _plain(node: Any) -> Any:
    """ruamel containers -> plain dicts, lists and scalars."""
    if isinstance(node, Mapping):
        return {str(k): _plain(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_plain(v) for v in node]
    if isinstance(node, str):
        return str(node)
    return node


def _uncertainty(
    node: Any, value: float, line: int | None, where: str, out: _Collector
) -> tuple[float, float] | None:
    """``uncertainty: 5%`` (relative, of the value) or ``[lo, hi]`` (containing the value)."""
    if isinstance(node, str) and node.strip().endswith("%"):
        percent = _number(_float_or_none(node.strip()[:-1]))
        if percent is not None and percent >= 0:
            half = abs(value) * percent / 100
            return (value - half, value + half)
    elif isinstance(node, list) and len(node) == 2:
        lo, hi = _number(node[0]), _number(node[1])
        if lo is not None and hi is not None and lo <= value <= hi:
            return (lo, hi)
    out.add(
        line,
        where,
        f"expected uncertainty as a percentage such as '5%' or as [lo, hi] "
        f"around the value {value:g}, found {_describe(node)}",
    )
    return None


def _float_or_none(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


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
    document = read_yaml(text, file)
    return _Validator(file, _Collector(file)).run(document)


@dataclass
class _Validator:
    file: str
    out: _Collector
    #: Names declared with an invalid value: known to expressions, not to the model.
    declared: list[str] = field(default_factory=list)
    #: Elements with a bond to an element of unknown type (their ports are not checked).
    incomplete: set[str] = field(default_factory=set)
    #: Units of the inputs declared in the long form.
    input_units: dict[str, str] = field(default_factory=dict)

    def run(self, doc: Any) -> Model:
        out = self.out
        if not isinstance(doc, LocatedMap):
            out.add(
                1,
                "model",
                f"expected a mapping with keys {', '.join(TOP_LEVEL_KEYS)}, found {_describe(doc)}",
            )
            raise ModelError(out.problems)
        for key in doc:
            if key not in (*TOP_LEVEL_KEYS, *DESIGN_SECTIONS, *RESERVED_SECTIONS):
                known = (*TOP_LEVEL_KEYS, *DESIGN_SECTIONS, *RESERVED_SECTIONS)
                out.add(
                    _line(doc, key),
                    str(key),
                    f"unknown section{did_you_mean(str(key), known)}; "
                    f"expected one of {', '.join(known)}",
                )
        version = doc.get("bgc")
        if version is None:
            out.add(1, "bgc", f"missing format version: expected 'bgc: {FORMAT_VERSION}'")
        elif isinstance(version, bool) or version != FORMAT_VERSION:
            out.add(
                _line(doc, "bgc"),
                "bgc",
                f"expected format version {FORMAT_VERSION}, found {_describe(version)}",
            )
        name = doc.get("name")
        if not is_identifier(name):
            out.add(
                _line(doc, "name") or 1,
                "name",
                f"expected the model name as an identifier, found {_describe(name)}",
            )
        description = doc.get("description", "")
        if not isinstance(description, str):
            out.add(
                _line(doc, "description"),
                "description",
                f"expected text, found {_describe(description)}",
            )
            description = ""

        parameters = self.parameters(doc)
        inputs = self.inputs(doc)
        elements_node = doc.get("elements")
        element_nodes = self.element_nodes(doc, elements_node)
        signals = self.signals(elements_node, element_nodes)
        symbols = self.symbols(doc, parameters, inputs, signals)
        elements = [
            e
            for e in (
                self.element(doc["elements"], k, v, symbols) for k, v in element_nodes.items()
            )
            if e is not None
        ]
        by_id = {e.id: e for e in elements}
        bonds = self.bonds(doc, element_nodes, by_id)
        self.check_generated_names(elements_node, elements, symbols)
        self.check_ports(elements_node, elements, bonds, by_id)
        if not any(e.family is not Family.DETECTOR for e in elements) and element_nodes:
            out.add(_line(doc, "elements"), "elements", "no power elements: only detectors")

        sections = read_sections(doc, by_id, {p.name for p in parameters}, set(symbols), out.add)
        reserved = {k: _plain(doc[k]) for k in RESERVED_SECTIONS if k in doc}
        warnings = [
            f"section '{k}' is reserved for a later version of bgc and is not used yet"
            for k in reserved
        ]
        if "observer" not in doc:
            warnings += [
                f"section '{k}' is checked but not used without an 'observer' section"
                for k in ("faults", "disturbances", "initial")
                if k in doc
            ]
        used = set()
        for element in elements:
            for value in element.attrs.values():
                if isinstance(value, sympy.Basic):
                    used |= {s.name for s in value.free_symbols}
                elif isinstance(value, Law):
                    used |= {s.name for s in value.expression.free_symbols}
        for p in parameters:
            if p.name not in used and not p.name.endswith("_offset"):
                warnings.append(f"parameter '{p.name}' is not used by any element")
        for u in inputs:
            if u not in used:
                warnings.append(f"input '{u}' is not used by any element")

        if out.problems:
            raise ModelError(sorted(out.problems, key=lambda p: (p.line or 0, p.where)))
        assert isinstance(name, str)
        return Model(
            file=self.file,
            name=name,
            description=description,
            parameters=tuple(parameters),
            inputs=tuple(inputs),
            elements=tuple(elements),
            bonds=tuple(bonds),
            symbols=symbols,
            reserved=reserved,
            sections=sections,
            warnings=tuple(warnings),
            input_units=dict(self.input_units),
        )

    # --- sections ---------------------------------------------------------------------

    def parameters(self, doc: LocatedMap) -> list[Parameter]:
        node = doc.get("parameters", LocatedMap())
        if node is None:
            return []
        if not isinstance(node, LocatedMap):
            self.out.add(
                _line(doc, "parameters"),
                "parameters",
                f"expected a mapping name: value, found {_describe(node)}",
            )
            return []
        parameters = []
        for name, spec in node.items():
            where, line = f"parameters.{name}", _line(node, name)
            if not is_identifier(name) or name in RESERVED_NAMES:
                self.out.add(
                    line,
                    where,
                    f"expected a parameter name (an identifier, not a "
                    f"keyword or one of {', '.join(sorted(RESERVED_NAMES))}"
                    f"), found {name!r}",
                )
                continue
            unit = description = uncertainty = None
            value: Any = spec
            if isinstance(spec, LocatedMap):
                for key in spec:
                    if key not in PARAMETER_KEYS:
                        self.out.add(
                            _line(spec, key),
                            where,
                            f"unknown key '{key}'{did_you_mean(str(key), PARAMETER_KEYS)};"
                            f" expected {', '.join(PARAMETER_KEYS)}",
                        )
                if "value" not in spec:
                    self.out.add(line, where, "missing 'value'")
                    continue
                value = spec["value"]
                unit, description = spec.get("unit"), spec.get("description")
                uncertainty = spec.get("uncertainty")
                for key, text in (("unit", unit), ("description", description)):
                    if text is not None and not isinstance(text, str):
                        self.out.add(
                            _line(spec, key),
                            where,
                            f"expected {key} as text, found {_describe(text)}",
                        )
                line = _line(spec, "value") or line
            number = _number(value)
            if number is None:
                self.out.add(line, where, f"expected a finite number, found {_describe(value)}")
                self.declared.append(str(name))
                continue
            interval = None
            if uncertainty is not None:
                interval = _uncertainty(
                    uncertainty, number, _line(spec, "uncertainty"), where, self.out
                )
            parameters.append(
                Parameter(
                    str(name),
                    number,
                    str(unit) if isinstance(unit, str) else None,
                    str(description) if isinstance(description, str) else None,
                    line,
                    interval,
                )
            )
        return parameters

    def inputs(self, doc: LocatedMap) -> list[str]:
        node = doc.get("inputs", [])
        if node is None:
            return []
        if not isinstance(node, list):
            self.out.add(
                _line(doc, "inputs"),
                "inputs",
                f"expected a list of input names, found {_describe(node)}",
            )
            return []
        names = []
        for i, entry in enumerate(node):
            name = entry
            if isinstance(entry, LocatedMap):  # long form {name, unit, description}
                for key in entry:
                    if key not in INPUT_KEYS:
                        self.out.add(
                            _line(entry, key),
                            f"inputs[{i}]",
                            f"unknown key '{key}'{did_you_mean(str(key), INPUT_KEYS)};"
                            f" expected {', '.join(INPUT_KEYS)}",
                        )
                name = entry.get("name")
                for key in ("unit", "description"):
                    text = entry.get(key)
                    if text is not None and not isinstance(text, str):
                        self.out.add(
                            _line(entry, key),
                            f"inputs[{i}]",
                            f"expected {key} as text, found {_describe(text)}",
                        )
                if is_identifier(name) and isinstance(entry.get("unit"), str) and entry["unit"]:
                    self.input_units[str(name)] = str(entry["unit"])
            if not is_identifier(name) or name in RESERVED_NAMES:
                self.out.add(
                    _line(node, i),
                    f"inputs[{i}]",
                    f"expected an input name (an identifier), or {{name, unit, "
                    f"description}}, found {_describe(name)}",
                )
            else:
                names.append(str(name))
        return names

    def element_nodes(self, doc: LocatedMap, node: Any) -> dict[str, LocatedMap]:
        if node is None:
            self.out.add(1, "elements", "missing section 'elements'")
            return {}
        if not isinstance(node, LocatedMap):
            self.out.add(
                _line(doc, "elements"),
                "elements",
                f"expected a mapping id: {{type, ...}}, found {_describe(node)}",
            )
            return {}
        nodes = {}
        for key, spec in node.items():
            where, line = f"elements.{key}", _line(node, key)
            if not is_identifier(key):
                self.out.add(line, where, f"expected an element id (an identifier), found {key!r}")
                continue
            if not isinstance(spec, LocatedMap):
                self.out.add(
                    line, where, f"expected a mapping {{type: ..., ...}}, found {_describe(spec)}"
                )
                continue
            nodes[str(key)] = spec
        return nodes

    def signals(self, elements_node: Any, nodes: Mapping[str, LocatedMap]) -> dict[str, str]:
        """Signal name -> detector id, for detectors that name their signal."""
        signals: dict[str, str] = {}
        for key, spec in nodes.items():
            etype = TYPE_NAMES.get(str(spec.get("type")))
            if "signal" not in spec or etype is None or etype.family is not Family.DETECTOR:
                continue
            signal = spec["signal"]
            where = f"elements.{key}"
            if not is_identifier(signal) or signal in RESERVED_NAMES:
                self.out.add(
                    _line(spec, "signal"),
                    where,
                    f"expected a signal name (an identifier, not a keyword or a "
                    f"reserved name), found {_describe(signal)}",
                )
            elif signal in signals:
                self.out.add(
                    _line(spec, "signal"),
                    where,
                    f"signal '{signal}' is already measured by '{signals[signal]}'",
                )
            else:
                signals[str(signal)] = key
        return signals

    def symbols(
        self,
        doc: LocatedMap,
        parameters: list[Parameter],
        inputs: list[str],
        signals: Mapping[str, str],
    ) -> dict[str, sympy.Symbol]:
        owners: dict[str, str] = {}
        kinds = (
            ("parameter", [p.name for p in parameters]),
            ("input", inputs),
            ("signal", list(signals)),
        )
        for kind, names in kinds:
            for name in names:
                if name in owners:
                    section = {"parameter": "parameters", "input": "inputs", "signal": "elements"}[
                        kind
                    ]
                    self.out.add(
                        _line(doc, section),
                        f"{section}.{name}",
                        f"name '{name}' is both a {owners[name]} and a {kind}",
                    )
                else:
                    owners[name] = kind
        symbols = {name: sympy.Symbol(name, real=True) for name in (*owners, *self.declared)}
        symbols["t"] = TIME
        return symbols

    def element(
        self,
        elements_node: LocatedMap,
        key: str,
        spec: LocatedMap,
        symbols: Mapping[str, sympy.Symbol],
    ) -> Element | None:
        where, line = f"elements.{key}", _line(elements_node, key)
        written = spec.get("type")
        if isinstance(written, int) and not isinstance(written, bool) and written in (0, 1):
            written = str(written)
        if not isinstance(written, str) or written not in TYPE_NAMES:
            self.out.add(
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
                self.out.add(
                    _line(spec, field_name),
                    where,
                    f"unknown field '{field_name}' for {etype.name}"
                    f"{did_you_mean(str(field_name), etype.fields)}; allowed: {allowed}",
                )
        attrs: dict[str, object] = {}
        for field_name, fspec in etype.fields.items():
            if field_name not in spec:
                if fspec.required:
                    self.out.add(line, where, f"{etype.name} needs '{field_name}'")
                continue
            value, fline = spec[field_name], _line(spec, field_name)
            if fspec.kind == "expr":
                try:
                    attrs[field_name] = parse_expression(value, symbols)
                except ExpressionError as exc:
                    self.out.add(fline, where, f"{field_name}: {exc}")
            elif fspec.kind == "choice":
                if value not in fspec.choices:
                    choices = ", ".join(fspec.choices)
                    self.out.add(
                        fline,
                        where,
                        f"{field_name}: expected one of {choices}, found {_describe(value)}",
                    )
                else:
                    attrs[field_name] = str(value)
            elif fspec.kind == "bool":
                if not isinstance(value, bool):
                    self.out.add(
                        fline,
                        where,
                        f"{field_name}: expected true or false, found {_describe(value)}",
                    )
                else:
                    attrs[field_name] = value
            elif fspec.kind == "name":
                attrs[field_name] = str(value)  # checked in signals()
            elif fspec.kind == "text":
                if value is not None and not isinstance(value, str):
                    self.out.add(
                        fline, where, f"{field_name}: expected text, found {_describe(value)}"
                    )
                elif value:
                    attrs[field_name] = str(value)
        if etype.law_form:
            law = self.law(etype, spec, attrs, symbols, where, line)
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
            self.out.add(_line(spec, "modulus"), where, "modulus must not be zero")
        return Element(key, etype, written, attrs, line)

    def law(
        self,
        etype: Any,
        spec: LocatedMap,
        attrs: dict[str, object],
        symbols: Mapping[str, sympy.Symbol],
        where: str,
        line: int | None,
    ) -> Law | None:
        coefficient_field = next(k for k in etype.fields if k != "law")
        given = [k for k in (coefficient_field, "law") if k in spec]
        if len(given) != 1:
            self.out.add(
                line,
                where,
                f"{etype.name} needs exactly one of '{coefficient_field}' "
                f"or 'law', found {len(given)}",
            )
            return None
        if coefficient_field in spec:
            coefficient = attrs.get(coefficient_field)
            if not isinstance(coefficient, sympy.Expr):
                return None
            if TIME in coefficient.free_symbols:
                self.out.add(
                    _line(spec, coefficient_field),
                    where,
                    f"{coefficient_field} may not depend on t; use 'law'",
                )
                return None
            if coefficient.is_zero:
                self.out.add(
                    _line(spec, coefficient_field), where, f"{coefficient_field} must not be zero"
                )
                return None
            return linear_law(etype, coefficient)
        try:
            output, inp, expression, variable = parse_law(spec["law"], etype.law_form, symbols)
        except ExpressionError as exc:
            self.out.add(_line(spec, "law"), where, f"law: {exc}")
            return None
        return Law(output, inp, expression, variable)

    def bonds(
        self, doc: LocatedMap, nodes: Mapping[str, LocatedMap], by_id: Mapping[str, Element]
    ) -> list[Bond]:
        node = doc.get("bonds")
        if node is None:
            self.out.add(1, "bonds", "missing section 'bonds'")
            return []
        if not isinstance(node, list):
            self.out.add(
                _line(doc, "bonds"),
                "bonds",
                f"expected a list of 'a -> b' bonds, found {_describe(node)}",
            )
            return []
        bonds = []
        for i, text in enumerate(node):
            where, line = f"bond {i + 1}", _line(node, i)
            parts = text.split("->") if isinstance(text, str) else []
            if len(parts) != 2 or not all(p.strip() for p in parts):
                self.out.add(line, where, f"expected 'tail -> head', found {_describe(text)}")
                continue
            tail, head = (p.strip() for p in parts)
            missing = [e for e in (tail, head) if e not in nodes]
            for e in missing:
                self.out.add(
                    line,
                    where,
                    f"bond '{text}' refers to unknown element '{e}'{did_you_mean(e, nodes)}",
                )
            if missing:
                continue
            if tail == head:
                self.out.add(line, where, f"bond '{text}' connects '{tail}' to itself")
                continue
            if tail not in by_id or head not in by_id:
                self.incomplete |= {tail, head}
                continue  # an element of unknown type, already reported
            power = not (
                by_id[head].family is Family.DETECTOR or by_id[tail].family is Family.DETECTOR
            )
            bonds.append(Bond(i + 1, tail, head, power, line))
        return bonds

    def check_generated_names(
        self, node: Any, elements: list[Element], symbols: Mapping[str, sympy.Symbol]
    ) -> None:
        """Names bgc generates (signals, outputs, output errors, states) must not clash."""
        taken: dict[str, str] = {name: "a model name" for name in symbols}

        def claim(e: Element, name: str, owner: str, clash: str) -> None:
            """Take ``name`` for ``owner``; ``clash`` says what clashes with ``{other}``."""
            if name in taken:
                self.out.add(_line(node, e.id), f"elements.{e.id}", clash.format(other=taken[name]))
            taken[name] = owner

        for e in elements:
            if (
                e.family is Family.DETECTOR
                and "signal" not in e.attrs
                and e.attrs.get("measures") in ("displacement", "momentum")
            ):
                unnamed = f"{e.id}_signal"
                claim(
                    e,
                    unnamed,
                    f"the signal of '{e.id}'",
                    f"its unnamed signal '{unnamed}' clashes with {{other}}; give the detector "
                    f"a 'signal' name",
                )
        for e in elements:
            if e.family is Family.DETECTOR:
                claim(
                    e,
                    e.id,
                    f"detector '{e.id}'",
                    f"detector id '{e.id}' names an output and clashes with {{other}}",
                )
        for e in elements:
            unknown_source = e.family is Family.SOURCE and e.attrs.get("known") is False
            if (e.family is Family.DETECTOR or unknown_source) and e.id in RESERVED_NAMES:
                self.out.add(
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
                    f"the name of its output error 'e_{e.id}' clashes with {{other}}",
                )
            if unknown_source:
                claim(
                    e,
                    e.id,
                    f"the unknown source '{e.id}'",
                    f"an unknown source names its unknown signal: '{e.id}' clashes with {{other}}",
                )
        for e in elements:
            if e.family is Family.STORAGE:
                state = f"{e.type.state_prefix}_{e.id}"
                claim(
                    e,
                    state,
                    f"the state of '{e.id}'",
                    f"its state '{state}' clashes with {{other}}",
                )

    def check_ports(
        self, node: Any, elements: list[Element], bonds: list[Bond], by_id: Mapping[str, Element]
    ) -> None:
        into: dict[str, list[Bond]] = {e.id: [] for e in elements}
        out_of: dict[str, list[Bond]] = {e.id: [] for e in elements}
        for b in bonds:
            into[b.head].append(b)
            out_of[b.tail].append(b)
        for e in elements:
            where, line = f"elements.{e.id}", _line(node, e.id)
            if e.id in self.incomplete:
                continue
            if e.family is Family.DETECTOR:
                self.check_detector(e, into[e.id], out_of[e.id], by_id, where, line)
                continue
            power_in = [b for b in into[e.id] if b.power]
            power_out = [b for b in out_of[e.id] if b.power]
            if e.family is Family.JUNCTION and len(power_in) + len(power_out) == 0:
                self.out.add(line, where, "junction has no power bonds")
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
                self.out.add(
                    bond.line or line,
                    where,
                    f"bond {bond.index} '{bond}' is the wrong way round: "
                    f"{_DIRECTIONS[e.family]}; write '{bond.head} -> {bond.tail}'",
                )
                continue
            self.out.add(
                line,
                where,
                f"a {e.type.name} takes {_count(e.type.ports.into)} power bond(s) "
                f"into it and {_count(e.type.ports.out_of)} out of it "
                f"({_DIRECTIONS[e.family]}), found {len(power_in)} into it"
                f"{_bond_list(power_in)} and {len(power_out)} out of it"
                f"{_bond_list(power_out)}",
            )

    def check_detector(
        self,
        e: Element,
        into: list[Bond],
        out_of: list[Bond],
        by_id: Mapping[str, Element],
        where: str,
        line: int | None,
    ) -> None:
        junction_type = DETECTOR_JUNCTION[e.type.name]
        if out_of:
            bond = out_of[0]
            self.out.add(
                bond.line,
                where,
                f"bond {bond.index} '{bond}' is the wrong way round: a detector only "
                f"receives a bond (junction -> {e.id}); write "
                f"'{bond.head} -> {bond.tail}'",
            )
        if len(into) + len(out_of) != 1:
            self.out.add(
                line,
                where,
                f"a detector needs exactly one bond, found "
                f"{len(into) + len(out_of)}" + _bond_list(into + out_of),
            )
            return
        if into:
            source = by_id[into[0].tail]
            if source.family is not Family.JUNCTION or source.type.name != junction_type:
                self.out.add(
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


def iter_expressions(model: Model) -> Iterator[tuple[Element, str, sympy.Expr]]:
    """Every expression of the model: (element, field, expression)."""
    for element in model.elements:
        for key, value in element.attrs.items():
            if isinstance(value, sympy.Expr):
                yield element, key, value
            elif isinstance(value, Law):
                yield element, key, value.expression
