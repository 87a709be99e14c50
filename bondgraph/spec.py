"""The model format's keys, declared once.

A :class:`Table` lists the keys one mapping of a model file may hold (a section such as
``detection``, or the long form of a parameter); each :class:`Key` has a :class:`Kind` (what
its value must be), its default as the documentation states it and a line of documentation.
From the tables come

- the checks: :func:`read_table` reports every unknown key (with a suggestion) and every value
  that is not of its key's kind, each with its line, and returns the values read;
- the JSON Schema of those mappings (:func:`bgc.bondgraph.sections.derive_schema` writes the
  keys, their descriptions and their value schemas into ``schema/model.schema.json``);
- the key tables of ``docs/model-format.md`` (a test compares keys, required and defaults).

The observer's design settings are the synthesis' vocabulary and are declared with it
(:mod:`bgc.synthesis.vocabulary`); this module declares the kinds they use.

Examples
--------
>>> table = Table((Key("dt", POSITIVE, "Sample time."), Key("t0", samples(0), "First sample.")))
>>> problems, add = collecting()
>>> read_table({"dt": 0.5, "t0": -1, "T": 2, "d": 1}, table, "detection", add)
{'dt': 0.5}
>>> for line, where, message in problems:
...     print(f"{where}: {message}")
detection.T: unknown key; expected one of dt, t0
detection.d: unknown key (did you mean 'dt'?); expected one of dt, t0
detection.t0: expected a whole number of samples >= 0, found int -1
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import did_you_mean
from .model import Inequality, Matrix, OperatingPoint
from .yamlio import LocatedMap, describe, finite_number, line_of

#: ``add(line, where, message)`` records a problem.
Add = Callable[[int | None, str, str], None]
#: Reads a structured value: ``(value, line, where, add)`` -> the value read, or INVALID.
Reader = Callable[[Any, int | None, str, Add], Any]
#: What a value converts to when it is not of its key's kind.
INVALID: Any = type("Invalid", (), {"__repr__": lambda self: "INVALID"})()


@dataclass(frozen=True)
class Kind:
    """What the value of a key must be.

    Parameters
    ----------
    expected : str
        What a wrong value is told it should be ("a positive finite number"); ``{key}``
        names the key.
    schema : mapping or None
        The JSON Schema of a valid value; None keeps the schema file's own (structures such
        as the elements, described there in full).
    convert : callable
        value -> the value read, or INVALID.
    suggest : tuple of str
        Words a wrong value is compared with for a "did you mean".
    read : callable, optional
        A reader for a structured value, which reports its own problems (replaces
        ``convert`` and ``expected``).
    """

    expected: str
    schema: Mapping[str, Any] | None
    convert: Callable[[Any], Any] = lambda value: value
    suggest: tuple[str, ...] = ()
    read: Reader | None = None

    def check(self, value: Any, line: int | None, where: str, key: str, add: Add) -> Any:
        """The value read, or INVALID after a problem was recorded."""
        if self.read is not None:
            return self.read(value, line, where, add)
        result = self.convert(value)
        if result is INVALID:
            hint = did_you_mean(str(value), self.suggest) if self.suggest else ""
            add(
                line,
                where,
                f"expected {self.expected.format(key=key)}, found {describe(value)}{hint}",
            )
        return result


@dataclass(frozen=True)
class Key:
    """One key of a mapping: its kind, its description (empty: the schema file's own) and its
    default as the documentation states it."""

    name: str
    kind: Kind
    doc: str = ""
    default: str = "none"


@dataclass(frozen=True)
class Table:
    """The keys of one mapping, and how an unknown key is reported.

    ``unknown`` is formatted with ``key``, ``hint`` (the "did you mean"), ``keys`` (the names
    joined by commas) and ``keys_or`` (joined by "or"). Problems name ``where.key``; with
    ``at_key`` False they name the mapping itself (``where``).
    """

    keys: tuple[Key, ...]
    unknown: str = "unknown key{hint}; expected one of {keys}"
    at_key: bool = True
    required: tuple[str, ...] = ()
    by_name: Mapping[str, Key] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_name", {k.name: k for k in self.keys})

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys)

    def schema(self, old: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """``properties`` (and ``required``) of the mapping's JSON Schema; a key whose kind has
        no schema keeps its subschema from ``old``."""
        properties = {}
        for key in self.keys:
            kept = dict((old or {}).get(key.name, {}))
            doc = {"description": key.doc or kept.pop("description", None)}
            kept.pop("description", None)
            properties[key.name] = {**doc, **(kept if key.kind.schema is None else key.kind.schema)}
        required = {"required": list(self.required)} if self.required else {}
        return {"properties": properties, **required}


def read_table(
    node: Mapping[Any, Any], table: Table, where: str, add: Add, **readers: Reader
) -> dict[str, Any]:
    """Check every key of ``node`` against ``table``; return key -> value for the valid ones.

    Unknown keys are reported first, then each value that is not of its key's kind, in the
    table's order.

    Parameters
    ----------
    node : mapping
        A located mapping of the model (:class:`~bgc.bondgraph.yamlio.LocatedMap`).
    table : Table
    where : str
        What the mapping is, for the problems (``"observer"``, ``"parameters.K"``).
    add : callable
        ``add(line, where, message)`` records a problem.
    **readers : callable
        Replace the kind's check of the keys they name (a value checked against more of the
        model than the value itself, such as thresholds by detector).

    Returns
    -------
    dict
        Key -> value read, for the keys that are in the table and valid.
    """
    names = table.names
    for key in node:
        if key not in table.by_name:
            hint = did_you_mean(str(key), names)
            keys, keys_or = ", ".join(names), " or ".join(names)
            unknown = table.unknown.format(key=key, hint=hint, keys=keys, keys_or=keys_or)
            add(line_of(node, key), _at(table, where, key), unknown)
    values = {}
    for spec in table.keys:
        key = spec.name
        if key not in node:
            continue
        value, line, at = node[key], line_of(node, key), _at(table, where, key)
        read = readers.get(key)
        result = read(value, line, at, add) if read else spec.kind.check(value, line, at, key, add)
        if result is not INVALID:
            values[key] = result
    return values


def _at(table: Table, where: str, key: Any) -> str:
    return (f"{where}.{key}" if where else str(key)) if table.at_key else where


def collecting() -> tuple[list[tuple[int | None, str, str]], Add]:
    """A new list of problems and the ``add`` that appends to it."""
    found: list[tuple[int | None, str, str]] = []
    return found, lambda line, where, message: found.append((line, where, message))


def is_mapping(node: Any, line: int | None, where: str, expected: str, add: Add) -> bool:
    """Whether ``node`` is a mapping; if not, records "expected ``expected``, found ..."."""
    if not isinstance(node, LocatedMap):
        add(line, where, f"expected {expected}, found {describe(node)}")
    return isinstance(node, LocatedMap)


#: A reader that keeps the value as written (checked by the caller).
def keep(value: Any, line: int | None, where: str, add: Add) -> Any:
    return value


# --- kinds of values --------------------------------------------------------------------


def _number(positive: bool) -> Callable[[Any], Any]:
    def convert(value: Any) -> Any:
        number = finite_number(value)
        ok = number is not None and (number > 0 if positive else number >= 0)
        return number if ok else INVALID

    return convert


def _whole(minimum: int) -> Callable[[Any], Any]:
    def convert(value: Any) -> Any:
        ok = isinstance(value, int) and not isinstance(value, bool) and value >= minimum
        return int(value) if ok else INVALID

    return convert


def _vector(value: Any) -> Any:
    numbers = [finite_number(v) for v in value] if isinstance(value, list) else None
    if numbers is None or any(n is None for n in numbers):
        return INVALID
    return tuple(float(n) for n in numbers if n is not None)


def _text(value: Any) -> Any:
    return value if value is None or isinstance(value, str) else INVALID


_VECTOR_SCHEMA = {"type": "array", "items": {"type": "number"}}
POSITIVE = Kind(
    "a positive finite number", {"type": "number", "exclusiveMinimum": 0}, _number(True)
)
NONNEGATIVE = Kind("a nonnegative finite number", {"type": "number", "minimum": 0}, _number(False))
COUNT = Kind("a positive integer", {"type": "integer", "minimum": 1}, _whole(1))
FLAG = Kind("true or false", {"type": "boolean"}, lambda v: v if isinstance(v, bool) else INVALID)
VECTOR = Kind("a list of finite numbers", _VECTOR_SCHEMA, _vector)
TEXT = Kind("text", {"type": ["string", "null"]}, _text)
#: Text whose message names the key ("expected unit as text").
NAMED_TEXT = Kind("{key} as text", {"type": ["string", "null"]}, _text)
#: Checked by the reader of the mapping that holds it (names, numbers, structures).
CHECKED_THERE = Kind("", None)


def samples(minimum: int) -> Kind:
    """A whole number of samples, at least ``minimum``."""
    expected = f"a whole number of samples >= {minimum}"
    return Kind(expected, {"type": "integer", "minimum": minimum}, _whole(minimum))


def choice(*words: str) -> Kind:
    """One of ``words``."""
    convert = lambda v: str(v) if isinstance(v, str) and v in words else INVALID  # noqa: E731
    return Kind(f"one of {', '.join(words)}", {"enum": list(words)}, convert, words)


def read_matrix(node: Any, line: int | None, where: str, add: Add) -> Any:
    """A list of equal-length rows of finite numbers (a row vector may be written flat)."""
    if isinstance(node, list) and node and not any(isinstance(r, list) for r in node):
        node = [node]
    if not isinstance(node, list) or not node or not all(isinstance(r, list) for r in node):
        add(line, where, f"expected a matrix as a list of rows of numbers, found {describe(node)}")
        return INVALID
    rows = []
    ok = True
    for i, row in enumerate(node):
        numbers = [finite_number(v) for v in row]
        for j, (raw, number) in enumerate(zip(row, numbers, strict=True)):
            if number is None:
                add(
                    line_of(row, j) or line_of(node, i) or line,
                    f"{where}[{i}][{j}]",
                    f"expected a finite number, found {describe(raw)}",
                )
                ok = False
        if len(row) != len(node[0]):
            add(
                line_of(node, i) or line,
                f"{where}[{i}]",
                f"expected {len(node[0])} entries like row 0, found {len(row)}",
            )
            ok = False
        rows.append(tuple(n or 0.0 for n in numbers))
    return Matrix(tuple(rows), line) if ok else INVALID


MATRIX = Kind("", {"$ref": "#/$defs/matrix"}, read=read_matrix)


def _ranges(node: Any, line: int | None, where: str, add: Add) -> Any:
    if not is_mapping(node, line, where, "a mapping name: [lo, hi] of states and inputs", add):
        return {}
    ranges = {}
    for name, value in node.items():
        pair = [finite_number(v) for v in value] if isinstance(value, list) else []
        if len(pair) != 2 or None in pair or pair[0] > pair[1]:  # type: ignore[operator]
            add(
                line_of(node, name),
                f"{where}.{name}",
                f"expected [lo, hi] with finite lo <= hi, found {describe(value)}",
            )
            continue
        ranges[str(name)] = (float(pair[0]), float(pair[1]))  # type: ignore[arg-type]
    return ranges


#: The comparisons an ``observer.region`` constraint may use.
REGION_SENSES = (">=", "<=")


def _region(node: Any, line: int | None, where: str, add: Add) -> Any:
    """A list of ``"<expression> >= <expression>"`` (or ``<=``); the expressions are parsed
    once the plant's names are known (:mod:`bgc.bondgraph.region`)."""
    if not isinstance(node, list):
        add(
            line,
            where,
            f'expected a list of constraints such as "h1 - h3 >= 0.01", found {describe(node)}',
        )
        return ()
    found = []
    for index, item in enumerate(node):
        item_line, at = line_of(node, index) or line, f"{where}[{index}]"
        if not isinstance(item, str):
            add(
                item_line,
                at,
                f'expected a constraint "<expression> >= <expression>" '
                f"(or <=) as text, found {describe(item)}",
            )
            continue
        senses = [s for s in REGION_SENSES if s in item]
        rest = item.replace(senses[0], "") if len(senses) == 1 else ""
        if (
            len(senses) != 1
            or item.count(senses[0]) != 1
            or "==" in item
            or "<" in rest
            or ">" in rest
        ):
            add(
                item_line,
                at,
                f"expected exactly one '>=' or '<=' between two expressions, found {item!r}",
            )
            continue
        left, right = (part.strip() for part in item.split(senses[0]))
        if not left or not right:
            add(
                item_line,
                at,
                f"expected an expression on each side of '{senses[0]}', found {item!r}",
            )
            continue
        found.append(Inequality(item, left, senses[0], right, index, item_line))
    return tuple(found)


OPERATING_POINT = Table(
    (
        Key(
            "x",
            VECTOR,
            "One value per state, in the compiled order (default: initial.x, else zeros).",
        ),
        Key("u", VECTOR, "One value per plant input, in the compiled order (default: zeros)."),
    ),
    unknown="unknown key{hint}; expected {keys}",
)


def _operating_point(node: Any, line: int | None, where: str, add: Add) -> Any:
    if not isinstance(node, LocatedMap) or not node:
        add(
            line,
            where,
            f"expected {{x: [...], u: [...]}} (one value per state, one per "
            f"input; either may be left out), found {describe(node)}",
        )
        return None
    problems, collect = collecting()
    vectors = read_table(node, OPERATING_POINT, where, collect)
    for problem in problems:
        add(*problem)
    if problems:
        return None
    lines = {k: line_of(node, k) for k in OPERATING_POINT.names}
    return OperatingPoint(vectors.get("x"), vectors.get("u"), lines, line)


RANGES = Kind(
    "",
    {"type": "object", "additionalProperties": {**_VECTOR_SCHEMA, "minItems": 2, "maxItems": 2}},
    read=_ranges,
)
REGION = Kind(
    "",
    {"type": "array", "items": {"type": "string", "pattern": "^[^<>]*(>=|<=)[^<>]*$"}},
    read=_region,
)
POINT = Kind(
    "",
    {
        "type": "object",
        "additionalProperties": False,
        "minProperties": 1,
        **OPERATING_POINT.schema(),
    },
    read=_operating_point,
)


# --- the format's tables ----------------------------------------------------------------

FORMAT_VERSION = 1

#: The top-level sections; the first seven describe the bond graph, the observer design,
#: detection and scenario sections follow (read by :mod:`bgc.bondgraph.sections`). Each
#: section is described in its own subschema of the schema file.
DOCUMENT = Table(
    tuple(
        Key(name, Kind("", {"const": FORMAT_VERSION}) if name == "bgc" else CHECKED_THERE, "")
        for name in (
            *("bgc", "name", "description", "parameters", "inputs", "elements", "bonds"),
            *("faults", "disturbances", "initial", "observer", "detection", "scenarios"),
        )
    ),
    unknown="unknown section{hint}; expected one of {keys}",
    required=("bgc", "name", "elements", "bonds"),
)
#: The sections of the bond graph itself, and the design, detection and scenario sections.
MODEL_SECTIONS = DOCUMENT.names[:7]
DESIGN_SECTIONS = DOCUMENT.names[7:]

PARAMETER = Table(
    (
        Key("value", CHECKED_THERE, "The parameter's numeric value (finite)."),
        Key("unit", NAMED_TEXT, "Unit, as free text (e.g. N*m/rad); not checked. Null is none."),
        Key("description", NAMED_TEXT, "What the parameter is, as free text. Null is none."),
        Key(
            "uncertainty",
            CHECKED_THERE,
            "A percentage of the value such as '5%', or [lo, hi] containing the value; the "
            "observer treats it as a norm-bounded disturbance channel, and the ARRs' adaptive "
            "thresholds bound their deviation over it.",
        ),
    ),
    unknown="unknown key '{key}'{hint}; expected {keys}",
    at_key=False,
    required=("value",),
)
INPUT = Table(
    (
        Key("name", CHECKED_THERE, "The input's name."),
        Key("unit", NAMED_TEXT, "Text: copied into the compiled output and code, not checked."),
        Key("description", NAMED_TEXT, "Text."),
    ),
    PARAMETER.unknown,
    at_key=False,
    required=("name",),
)
#: A named fault or disturbance.
ENTRY = Table(
    (
        Key("name", CHECKED_THERE, "The fault's or disturbance's name, unique in the model."),
        Key("at", CHECKED_THERE, "A source (additive on its value) or a detector (on its output)."),
        Key("parameter", CHECKED_THERE, "A parameter: a component fault dp where it acts."),
        Key("description", TEXT, "Free text."),
    ),
    PARAMETER.unknown,
    at_key=False,
    required=("name",),
)
#: The matrices of each channel section: (state rows, output rows).
MATRICES = {
    section: Table(
        tuple(Key(name, MATRIX, f"Matrix {name}.") for name in names),
        "unknown key{hint}; expected {keys_or} (or a list of named entries)",
    )
    for section, names in (("faults", ("Q1", "Q2")), ("disturbances", ("D1", "D2")))
}
INITIAL = Table(
    (
        Key("x", VECTOR, "The plant's initial state, one value per state in the compiled order."),
        Key("x_hat", VECTOR, "The observer's initial estimate."),
    ),
    "unknown key{hint}; expected {keys}",
)
#: Residual kinds of ``detection.thresholds``, each a mapping detector -> threshold.
THRESHOLDS = Table(
    tuple(
        Key(kind, Kind("", {"type": "object", "additionalProperties": POSITIVE.schema}), doc)
        for kind in ("arrs", "earrs", "iearrs")
        for doc in (f"Thresholds of the {kind} by detector.",)
    ),
    "unknown residual kind{hint}; expected {keys}",
)
#: The derivative estimator of ``detection.derivative``.
DERIVATIVE = Table(
    (
        Key(
            "method",
            choice("backward", "savitzky-golay"),
            "backward: the backward difference on order + 2 samples; savitzky-golay: the "
            "derivative at the newest sample of the least-squares polynomial of degree "
            "`degree` through the last `window` samples.",
            "backward",
        ),
        Key("window", samples(2), "Savitzky-Golay: samples W of the fit, W >= degree + 1."),
        Key(
            "degree",
            COUNT,
            "Savitzky-Golay: degree d of the fitted polynomial, at least the highest "
            "derivative order the residuals need.",
        ),
    ),
    "unknown key{hint}; expected {keys}",
)
DETECTION = Table(
    (
        Key("dt", POSITIVE, "Sample time in seconds."),
        Key("t0", samples(0), "Settling sample: J_L starts here.", "0"),
        Key("L_w", samples(1), "J_L window in samples."),
        Key("T", POSITIVE, "Sliding IEARR window in seconds."),
        Key("margin", POSITIVE, "Thresholds: margin x sup of J_L over fault-free data.", "1"),
        Key(
            "thresholds",
            Kind("", {"type": "object", "additionalProperties": False, **THRESHOLDS.schema()}),
            "Thresholds by residual kind (arrs, earrs, iearrs) and detector.",
        ),
        Key(
            "derivative",
            Kind("", {"type": "object", "additionalProperties": False, **DERIVATIVE.schema()}),
            "The estimator of every derivative of a sampled signal (method, window, degree).",
            "backward",
        ),
        Key(
            "input_hold",
            choice("foh", "zoh"),
            "How the observer takes the inputs over a sample period: foh, linear from one "
            "sample to the next (smooth inputs); zoh, held at the last sample (a "
            "digital-to-analogue converter). File inputs of a scenario that do not declare "
            "their interpolation follow it.",
            "foh",
        ),
        Key(
            "noise_k",
            NONNEGATIVE,
            "The ARRs' noise margin m(t): noise_k x the norm of the ARR's weights on the noisy "
            "samples, each output's scaled by its sigma_y; the adaptive alarm is |r| > a(t) + "
            "m(t).",
            "0",
        ),
        Key(
            "sigma_y",
            Kind("", {"type": "object", "additionalProperties": NONNEGATIVE.schema}),
            "detector: the standard deviation of its measurement noise, in its unit (for the "
            "noise margin; a detector left out has none).",
        ),
    )
)
