"""The observer-design and detection sections of a model: ``faults``, ``disturbances``,
``initial``, ``observer``, ``detection``.

:func:`read_sections` checks their structure while the model loads (every problem with its
line, reported with the rest of the model's problems) and returns frozen specs. What depends
on the compiled plant (matrix dimensions, state names in ``ranges``) is checked when the specs
are bound to the plant (:mod:`bgc.synthesis.setup`), again with lines.

A channel section is either matrices (``Q1``/``Q2`` for faults, ``D1``/``D2`` for
disturbances, in the compiled state order) or a list of named entries::

    faults:
      - {name: f_act, at: amp}        # additive on a source's value or a detector's output
      - {name: f_B, parameter: B}     # a component fault: dB times where B acts
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .elements import Family
from .errors import did_you_mean
from .expr import RESERVED_NAMES, is_identifier
from .yamlio import LocatedMap
from .yamlio import describe as _describe
from .yamlio import finite_number as _finite
from .yamlio import line_of as _line

#: Matrix names of each channel section: (state rows, output rows).
CHANNEL_MATRICES = {"faults": ("Q1", "Q2"), "disturbances": ("D1", "D2")}
ENTRY_KEYS = ("name", "at", "parameter", "description")
INITIAL_KEYS = ("x", "x_hat")
#: The observer section's keys.
#: The words allowed for the observer's form, objective and solver.
OBSERVER_CHOICES = {
    "form": ("printed", "dilated", "direct", "structured"),
    "objective": ("min-mu", "paper"),
    "solver": ("clarabel", "cvxopt"),
}
OBSERVER_KEYS = (
    "form",
    "objective",
    "beta",
    "lambda",
    "margin",
    "strictness",
    "gain_bound",
    "solver",
    "band",
    "ranges",
    "region",
    "max_lmi_rows",
    "operating_point",
    "least_norm",
)
#: The comparisons an ``observer.region`` constraint may use.
REGION_SENSES = (">=", "<=")
#: Keys of ``observer.operating_point``.
OPERATING_POINT_KEYS = ("x", "u")

if TYPE_CHECKING:
    from .model import Element

Add = Callable[[int | None, str, str], None]


@dataclass(frozen=True)
class Matrix:
    """A numeric matrix written in the model, with its line."""

    rows: tuple[tuple[float, ...], ...]
    line: int | None

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.rows), len(self.rows[0]) if self.rows else 0)


@dataclass(frozen=True)
class Entry:
    """A named fault or disturbance: ``at`` an element, or on a ``parameter``."""

    name: str
    at: str | None
    parameter: str | None
    line: int | None
    description: str | None = None


@dataclass(frozen=True)
class Channels:
    """A ``faults`` or ``disturbances`` section."""

    section: str
    matrices: Mapping[str, Matrix]
    entries: tuple[Entry, ...]
    line: int | None


@dataclass(frozen=True)
class Initial:
    x: tuple[float, ...] | None
    x_hat: tuple[float, ...] | None
    lines: Mapping[str, int | None]


@dataclass(frozen=True)
class OperatingPoint:
    """``observer.operating_point``: where a fault direction that depends on the state and
    the inputs is evaluated (``x`` one value per state, ``u`` one per plant input; either may
    be left out)."""

    x: tuple[float, ...] | None
    u: tuple[float, ...] | None
    lines: Mapping[str, int | None]
    line: int | None


@dataclass(frozen=True)
class Inequality:
    """One constraint of ``observer.region``, ``left >= right`` or ``left <= right``, as text;
    its names are resolved against the plant (:mod:`bgc.bondgraph.region`)."""

    text: str
    left: str
    sense: str
    right: str
    index: int
    line: int | None


@dataclass(frozen=True)
class ObserverSpec:
    """The ``observer`` section as written; ``values`` holds the keys given."""

    values: Mapping[str, Any]
    #: name -> (lo, hi) for states and inputs, used by parameter uncertainty.
    ranges: Mapping[str, tuple[float, float]]
    lines: Mapping[str, int | None]
    line: int | None
    operating_point: OperatingPoint | None = None
    #: ``observer.region``: linear inequalities in the states (and outputs), as written.
    region: tuple[Inequality, ...] = ()


#: Residual kinds of ``detection.thresholds``.
THRESHOLD_KINDS = ("arrs", "earrs", "iearrs")
DETECTION_KEYS = ("dt", "t0", "L_w", "T", "margin", "thresholds")


@dataclass(frozen=True)
class Detection:
    """The ``detection`` section: sampling, windows, margin and thresholds by kind and row."""

    dt: float | None = None
    t0: int = 0
    L_w: int | None = None
    T: float | None = None
    margin: float = 1.0
    thresholds: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    line: int | None = None


@dataclass(frozen=True)
class Sections:
    faults: Channels | None = None
    disturbances: Channels | None = None
    initial: Initial | None = None
    observer: ObserverSpec | None = None
    detection: Detection | None = None
    #: Where each section starts.
    lines: Mapping[str, int | None] = field(default_factory=dict)


def read_matrix(node: Any, line: int | None, where: str, add: Add) -> Matrix | None:
    """A list of equal-length rows of finite numbers (a row vector may be written flat)."""
    if isinstance(node, list) and node and not any(isinstance(r, list) for r in node):
        node = [node]
    if not isinstance(node, list) or not node or not all(isinstance(r, list) for r in node):
        add(line, where, f"expected a matrix as a list of rows of numbers, found {_describe(node)}")
        return None
    rows = []
    ok = True
    for i, row in enumerate(node):
        numbers = [_finite(v) for v in row]
        for j, (raw, number) in enumerate(zip(row, numbers, strict=True)):
            if number is None:
                add(
                    _line(row, j) or _line(node, i) or line,
                    f"{where}[{i}][{j}]",
                    f"expected a finite number, found {_describe(raw)}",
                )
                ok = False
        if len(row) != len(node[0]):
            add(
                _line(node, i) or line,
                f"{where}[{i}]",
                f"expected {len(node[0])} entries like row 0, found {len(row)}",
            )
            ok = False
        rows.append(tuple(n or 0.0 for n in numbers))
    return Matrix(tuple(rows), line) if ok else None


def _channels(
    doc: LocatedMap,
    section: str,
    elements: Mapping[str, Element],
    parameters: set[str],
    taken: set[str],
    add: Add,
) -> Channels | None:
    node, line = doc[section], _line(doc, section)
    names = CHANNEL_MATRICES[section]
    if isinstance(node, LocatedMap):
        matrices = {}
        for key, value in node.items():
            if key not in names:
                add(
                    _line(node, key),
                    f"{section}.{key}",
                    f"unknown key{did_you_mean(str(key), names)}; expected {' or '.join(names)}"
                    f" (or a list of named entries)",
                )
                continue
            matrix = read_matrix(value, _line(node, key), f"{section}.{key}", add)
            if matrix is not None:
                matrices[str(key)] = matrix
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
            f"{{name, at | parameter}}, found {_describe(node)}",
        )
        return None
    entries = []
    seen: dict[str, int | None] = {}
    for i, item in enumerate(node):
        where, item_line = f"{section}[{i}]", _line(node, i) or line
        if not isinstance(item, LocatedMap):
            add(item_line, where, f"expected {{name, at | parameter}}, found {_describe(item)}")
            continue
        for key in item:
            if key not in ENTRY_KEYS:
                add(
                    _line(item, key),
                    where,
                    f"unknown key '{key}'"
                    f"{did_you_mean(str(key), ENTRY_KEYS)}; expected {', '.join(ENTRY_KEYS)}",
                )
        name = item.get("name")
        if not is_identifier(name) or name in RESERVED_NAMES:
            add(
                _line(item, "name") or item_line,
                where,
                f"expected a name (an identifier), found {_describe(name)}",
            )
            name = None
        elif name in seen:
            add(_line(item, "name"), where, f"'{name}' is already named on line {seen[name]}")
        elif name in taken:
            add(_line(item, "name"), where, f"'{name}' is already a name in the model")
        else:
            seen[str(name)] = _line(item, "name")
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
                    _line(item, "at"),
                    where,
                    f"'at' names no element: {_describe(at)}{did_you_mean(str(at), elements)}",
                )
                at = None
            elif element.family not in (Family.SOURCE, Family.DETECTOR):
                add(
                    _line(item, "at"),
                    where,
                    f"'at' must be a source or a detector; "
                    f"'{at}' is {element.written_type} (for a component fault name its "
                    f"parameter)",
                )
                at = None
        elif not isinstance(parameter, str) or parameter not in parameters:
            add(
                _line(item, "parameter"),
                where,
                f"'parameter' names no parameter: "
                f"{_describe(parameter)}{did_you_mean(str(parameter), parameters)}",
            )
            parameter = None
        description = item.get("description")
        if description is not None and not isinstance(description, str):
            add(_line(item, "description"), where, f"expected text, found {_describe(description)}")
            description = None
        if name is not None and (at or parameter):
            entries.append(Entry(str(name), at, parameter, item_line, description))
    return Channels(section, {}, tuple(entries), line)


def _initial(doc: LocatedMap, add: Add) -> Initial | None:
    node, line = doc["initial"], _line(doc, "initial")
    if not isinstance(node, LocatedMap):
        add(line, "initial", f"expected {{x: [...], x_hat: [...]}}, found {_describe(node)}")
        return None
    vectors: dict[str, tuple[float, ...] | None] = {"x": None, "x_hat": None}
    for key, value in node.items():
        where = f"initial.{key}"
        if key not in INITIAL_KEYS:
            add(
                _line(node, key),
                where,
                f"unknown key{did_you_mean(str(key), INITIAL_KEYS)}; expected x, x_hat",
            )
            continue
        numbers = [_finite(v) for v in value] if isinstance(value, list) else None
        if numbers is None or any(n is None for n in numbers):
            add(
                _line(node, key),
                where,
                f"expected a list of finite numbers, found {_describe(value)}",
            )
            continue
        vectors[str(key)] = tuple(float(n) for n in numbers if n is not None)
    return Initial(vectors["x"], vectors["x_hat"], {k: _line(node, k) for k in INITIAL_KEYS})


def _observer(doc: LocatedMap, add: Add) -> ObserverSpec | None:
    choices = OBSERVER_CHOICES
    node, line = doc["observer"], _line(doc, "observer")
    if node is None:
        node = LocatedMap()
    if not isinstance(node, LocatedMap):
        add(
            line,
            "observer",
            f"expected a mapping of settings ({', '.join(OBSERVER_KEYS)}), found {_describe(node)}",
        )
        return None
    values: dict[str, Any] = {}
    ranges: dict[str, tuple[float, float]] = {}
    point = None
    region: tuple[Inequality, ...] = ()
    for key, value in node.items():
        where, key_line = f"observer.{key}", _line(node, key)
        if key not in OBSERVER_KEYS:
            add(
                key_line,
                where,
                f"unknown setting{did_you_mean(str(key), OBSERVER_KEYS)}; "
                f"expected one of {', '.join(OBSERVER_KEYS)}",
            )
        elif key in choices:
            if value not in choices[key]:
                add(
                    key_line,
                    where,
                    f"expected one of {', '.join(choices[key])}, found "
                    f"{_describe(value)}{did_you_mean(str(value), choices[key])}",
                )
            else:
                values[key] = str(value)
        elif key == "ranges":
            ranges = _ranges(value, key_line, add)
        elif key == "region":
            region = _region(value, key_line, add)
        elif key == "operating_point":
            point = _operating_point(value, key_line, add)
        elif key == "least_norm":
            if not isinstance(value, bool):
                add(key_line, where, f"expected true or false, found {_describe(value)}")
            else:
                values[key] = value
        elif key == "max_lmi_rows":
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                add(key_line, where, f"expected a positive integer, found {_describe(value)}")
            else:
                values[key] = int(value)
        else:
            number = _finite(value)
            positive = key != "margin"
            if number is None or number < 0 or (positive and number == 0):
                add(
                    key_line,
                    where,
                    f"expected a {'positive' if positive else 'nonnegative'} "
                    f"finite number, found {_describe(value)}",
                )
            else:
                values[key] = number
    return ObserverSpec(values, ranges, {k: _line(node, k) for k in node}, line, point, region)


def _region(node: Any, line: int | None, add: Add) -> tuple[Inequality, ...]:
    """``observer.region``: a list of ``"<expression> >= <expression>"`` (or ``<=``); the
    expressions are parsed once the plant's names are known."""
    if not isinstance(node, list):
        add(
            line,
            "observer.region",
            f'expected a list of constraints such as "h1 - h3 >= 0.01", found {_describe(node)}',
        )
        return ()
    found = []
    for index, item in enumerate(node):
        item_line = _line(node, index) or line
        where = f"observer.region[{index}]"
        if not isinstance(item, str):
            add(
                item_line,
                where,
                f'expected a constraint "<expression> >= <expression>" '
                f"(or <=) as text, found {_describe(item)}",
            )
            continue
        senses = [s for s in REGION_SENSES if s in item]
        if (
            len(senses) != 1
            or item.count(senses[0]) != 1
            or "==" in item
            or item.replace(senses[0], "").count("<") + item.replace(senses[0], "").count(">")
        ):
            add(
                item_line,
                where,
                f"expected exactly one '>=' or '<=' between two expressions, found {item!r}",
            )
            continue
        left, right = (part.strip() for part in item.split(senses[0]))
        if not left or not right:
            add(
                item_line,
                where,
                f"expected an expression on each side of '{senses[0]}', found {item!r}",
            )
            continue
        found.append(Inequality(item, left, senses[0], right, index, item_line))
    return tuple(found)


def _operating_point(node: Any, line: int | None, add: Add) -> OperatingPoint | None:
    where = "observer.operating_point"
    if not isinstance(node, LocatedMap) or not node:
        add(
            line,
            where,
            f"expected {{x: [...], u: [...]}} (one value per state, one per "
            f"input; either may be left out), found {_describe(node)}",
        )
        return None
    vectors: dict[str, tuple[float, ...] | None] = {"x": None, "u": None}
    ok = True
    for key, value in node.items():
        if key not in OPERATING_POINT_KEYS:
            add(
                _line(node, key),
                f"{where}.{key}",
                f"unknown key{did_you_mean(str(key), OPERATING_POINT_KEYS)}; expected x, u",
            )
            ok = False
            continue
        numbers = [_finite(v) for v in value] if isinstance(value, list) else None
        if numbers is None or any(n is None for n in numbers):
            add(
                _line(node, key),
                f"{where}.{key}",
                f"expected a list of finite numbers, found {_describe(value)}",
            )
            ok = False
            continue
        vectors[str(key)] = tuple(float(n) for n in numbers if n is not None)
    if not ok:
        return None
    return OperatingPoint(
        vectors["x"], vectors["u"], {k: _line(node, k) for k in OPERATING_POINT_KEYS}, line
    )


def _ranges(node: Any, line: int | None, add: Add) -> dict[str, tuple[float, float]]:
    if not isinstance(node, LocatedMap):
        add(
            line,
            "observer.ranges",
            f"expected a mapping name: [lo, hi] of states and inputs, found {_describe(node)}",
        )
        return {}
    ranges = {}
    for name, value in node.items():
        pair = [_finite(v) for v in value] if isinstance(value, list) else []
        if len(pair) != 2 or None in pair or pair[0] > pair[1]:  # type: ignore[operator]
            add(
                _line(node, name),
                f"observer.ranges.{name}",
                f"expected [lo, hi] with finite lo <= hi, found {_describe(value)}",
            )
            continue
        ranges[str(name)] = (float(pair[0]), float(pair[1]))  # type: ignore[arg-type]
    return ranges


def _detection(doc: LocatedMap, detectors: set[str], add: Add) -> Detection | None:
    node, line = doc["detection"], _line(doc, "detection")
    if not isinstance(node, LocatedMap):
        add(
            line,
            "detection",
            f"expected a mapping ({', '.join(DETECTION_KEYS)}), found {_describe(node)}",
        )
        return None
    values: dict[str, Any] = {}
    thresholds: dict[str, dict[str, float]] = {}
    for key, value in node.items():
        where, key_line = f"detection.{key}", _line(node, key)
        if key not in DETECTION_KEYS:
            add(
                key_line,
                where,
                f"unknown key{did_you_mean(str(key), DETECTION_KEYS)}; "
                f"expected one of {', '.join(DETECTION_KEYS)}",
            )
        elif key in ("t0", "L_w"):
            minimum = 0 if key == "t0" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                add(
                    key_line,
                    where,
                    f"expected a whole number of samples >= {minimum}, found {_describe(value)}",
                )
            else:
                values[key] = int(value)
        elif key == "thresholds":
            thresholds = _thresholds(value, key_line, detectors, add)
        else:
            number = _finite(value)
            if number is None or number <= 0:
                add(key_line, where, f"expected a positive finite number, found {_describe(value)}")
            else:
                values[key] = number
    return Detection(thresholds=thresholds, line=line, **values)


def _thresholds(
    node: Any, line: int | None, detectors: set[str], add: Add
) -> dict[str, dict[str, float]]:
    if not isinstance(node, LocatedMap):
        add(
            line,
            "detection.thresholds",
            f"expected a mapping kind: {{detector: threshold}} "
            f"with kinds {', '.join(THRESHOLD_KINDS)}, found "
            f"{_describe(node)}",
        )
        return {}
    result: dict[str, dict[str, float]] = {}
    for kind, rows in node.items():
        where = f"detection.thresholds.{kind}"
        if kind not in THRESHOLD_KINDS:
            add(
                _line(node, kind),
                where,
                f"unknown residual kind"
                f"{did_you_mean(str(kind), THRESHOLD_KINDS)}; expected "
                f"{', '.join(THRESHOLD_KINDS)}",
            )
            continue
        if not isinstance(rows, LocatedMap):
            add(_line(node, kind), where, f"expected detector: threshold, found {_describe(rows)}")
            continue
        result[str(kind)] = {}
        for row, value in rows.items():
            number = _finite(value)
            if row not in detectors:
                add(
                    _line(rows, row),
                    f"{where}.{row}",
                    f"no detector named {row!r}{did_you_mean(str(row), detectors)}",
                )
            elif number is None or number <= 0:
                add(
                    _line(rows, row),
                    f"{where}.{row}",
                    f"expected a positive finite number, found {_describe(value)}",
                )
            else:
                result[str(kind)][str(row)] = number
    return result


def read_sections(
    doc: LocatedMap,
    elements: Mapping[str, Element],
    parameters: set[str],
    taken: set[str],
    add: Add,
) -> Sections:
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
    add : callable
        ``add(line, where, message)`` records a problem.

    Returns
    -------
    Sections
    """
    faults = disturbances = initial = observer = None
    if "faults" in doc:
        faults = _channels(doc, "faults", elements, parameters, taken, add)
    if "disturbances" in doc:
        names = {e.name for e in faults.entries} if faults else set()
        disturbances = _channels(doc, "disturbances", elements, parameters, taken | names, add)
    if "initial" in doc:
        initial = _initial(doc, add)
    if "observer" in doc:
        observer = _observer(doc, add)
    detection = None
    if "detection" in doc:
        detectors = {k for k, e in elements.items() if e.family is Family.DETECTOR}
        detection = _detection(doc, detectors, add)
    return Sections(
        faults,
        disturbances,
        initial,
        observer,
        detection,
        {k: _line(doc, k) for k in ("faults", "disturbances", "initial", "observer", "detection")},
    )
