"""The ``scenarios`` section: named simulation runs of the plant with inputs, disturbances,
faults and measurement noise.

:func:`read_scenarios` checks the section against its tables (:data:`SCENARIO`,
:data:`FAULT_EVENT`, :data:`NOISE`, :data:`SIGNAL_FILE`) and the model's names, and returns
frozen :class:`Scenario` values with every problem found, each with its line. Signals are
expressions in ``t`` (parsed by the same safe parser as the laws) or columns of a CSV or
``.npz`` file, read and checked here. What depends on the compiled plant (the length of an
initial state, derivatives a file input would need) is checked when a scenario is bound to
the plant (:mod:`bgc.simulation.signals`).

Examples
--------
A scenario in a model (see docs/model-format.md#scenarios)::

    scenarios:
      - name: pulse
        duration: 10
        inputs: {u: "0.5*sin(t)"}
        disturbances: {d1: "5*sin(10*t)"}
        faults: [{fault: f1, profile: pulse, start: 6, width: 0.5, size: 1}]
        noise: {all: {relative: 2%}}
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import sympy

from .errors import ExpressionError, did_you_mean
from .expr import RESERVED_NAMES, is_identifier, parse_expression
from .model import TIME, Channels
from .spec import (
    INITIAL,
    INVALID,
    NONNEGATIVE,
    POSITIVE,
    TEXT,
    Add,
    Key,
    Kind,
    Table,
    choice,
    is_mapping,
    keep,
    read_table,
    samples,
)
from .yamlio import LocatedMap, describe, finite_number, line_of, percentage

#: How a file signal is read between its samples.
INTERPOLATIONS = ("linear", "hold")
#: The fault profiles.
PROFILES = ("step", "pulse", "ramp", "drift", "expression")
#: The keys each profile needs (beyond ``profile`` and ``start``).
PROFILE_KEYS: Mapping[str, tuple[str, ...]] = {
    "step": ("size",),
    "pulse": ("size", "width"),
    "ramp": ("size", "end"),
    "drift": ("rate",),
    "expression": ("expression",),
}
#: The relative tolerance of "duration is a whole number of samples".
SAMPLES_RTOL = 1e-9


def _finite(value: Any) -> Any:
    number = finite_number(value)
    return INVALID if number is None else number


FINITE = Kind("a finite number", {"type": "number"}, _finite)
_SIGNAL_SCHEMA = {
    "oneOf": [
        {"type": ["string", "number"]},
        {"$ref": "#/$defs/signalFile"},
    ]
}
SIGNAL_FILE = Table(
    (
        Key("file", TEXT, "A CSV file with a header row (a column t and the signal's) or an .npz."),
        Key("column", TEXT, "The column (CSV) or array (.npz) of the signal.", "the signal's name"),
        Key(
            "interpolate",
            choice(*INTERPOLATIONS),
            "Between samples: linear, or hold (the last sample's value).",
            "an input's: hold with detection.input_hold zoh, else linear; a disturbance's: linear",
        ),
    ),
    "unknown key{hint}; expected {keys}",
    required=("file",),
)
FAULT_EVENT = Table(
    (
        Key("fault", TEXT, "A fault of the faults section (matrix columns are f1, f2, ...)."),
        Key("parameter", TEXT, "Or a parameter: its value in the equations changes by f(t)."),
        Key("profile", choice(*PROFILES), "The fault signal f(t)."),
        Key("start", NONNEGATIVE, "Onset in seconds: f = 0 before it.", "0"),
        Key("size", FINITE, "step, pulse: the value; ramp: the final value."),
        Key("width", POSITIVE, "pulse: its length in seconds."),
        Key("end", POSITIVE, "ramp: when it reaches size (then held)."),
        Key("rate", FINITE, "drift: the growth per second, f = rate (t - start)."),
        Key("expression", TEXT, "expression: f(t) from start on, an expression in t."),
    ),
    "unknown key{hint}; expected {keys}",
    required=("profile",),
)
NOISE = Table(
    (
        Key(
            "relative",
            Kind("", {"type": ["string", "number"]}),
            "Standard deviation as a fraction ('2%' or 0.02) of the output's peak-to-peak "
            "range over the same run without faults and noise.",
        ),
        Key("std", NONNEGATIVE, "Standard deviation in the output's unit."),
    ),
    "unknown key{hint}; expected {keys_or}",
)
SCENARIO = Table(
    (
        Key("name", TEXT, "The scenario's name (an identifier), unique in the model."),
        Key("description", TEXT, "Free text."),
        Key("duration", POSITIVE, "Length of the run in seconds, a whole number of samples."),
        Key("dt", POSITIVE, "Sample step in seconds.", "detection.dt"),
        Key(
            "inputs",
            Kind("", {"type": "object", "additionalProperties": _SIGNAL_SCHEMA}),
            "input: signal (an expression in t, or {file, column, interpolate}).",
            "zero",
        ),
        Key(
            "disturbances",
            Kind("", {"type": "object", "additionalProperties": _SIGNAL_SCHEMA}),
            "disturbance: signal; matrix columns are d1, d2, ...",
            "zero",
        ),
        Key(
            "faults",
            Kind("", {"type": "array", "items": {"$ref": "#/$defs/faultEvent"}}),
            "Fault events, each {fault | parameter, profile, start, ...}.",
            "none",
        ),
        Key(
            "noise",
            Kind("", {"type": "object", "additionalProperties": {"$ref": "#/$defs/noise"}}),
            "output (or all): {relative} or {std}; Gaussian, seeded.",
            "none",
        ),
        Key("seed", samples(0), "Seed of the noise.", "0"),
        Key(
            "initial",
            Kind("", {"type": "object", "additionalProperties": False, **INITIAL.schema()}),
            "{x, x_hat}: the plant's and the observer's initial states.",
            "the initial section",
        ),
    ),
    "unknown key{hint}; expected one of {keys}",
    required=("name", "duration"),
)


@dataclass(frozen=True, eq=False)
class Signal:
    """A signal of time: an expression in ``t``, or samples of a file.

    ``times`` and ``values`` hold a file's samples (read-only arrays); ``text`` is the
    expression or ``file:column`` as written.
    """

    text: str
    expression: sympy.Expr | None = None
    times: np.ndarray | None = None
    values: np.ndarray | None = None
    interpolate: str = "linear"
    line: int | None = None

    @property
    def breakpoints(self) -> tuple[float, ...]:
        """Times where the signal (held) jumps: the file's sample times; none otherwise."""
        if self.times is None or self.interpolate != "hold":
            return ()
        return tuple(float(t) for t in self.times)


@dataclass(frozen=True)
class FaultEvent:
    """One fault of a scenario: ``target`` is a fault of the ``faults`` section
    (``kind == "fault"``) or a parameter (``kind == "parameter"``) whose value changes by
    the profile's ``f(t)``."""

    target: str
    kind: str
    profile: str
    start: float = 0.0
    size: float | None = None
    width: float | None = None
    end: float | None = None
    rate: float | None = None
    expression: sympy.Expr | None = None
    line: int | None = None

    @property
    def breakpoints(self) -> tuple[float, ...]:
        """Where f(t) or its slope jumps."""
        if self.profile == "pulse":
            assert self.width is not None
            return (self.start, self.start + self.width)
        if self.profile == "ramp":
            assert self.end is not None
            return (self.start, self.end)
        return (self.start,)


@dataclass(frozen=True)
class Noise:
    """Gaussian measurement noise on one output: a standard deviation ``std``, or
    ``relative`` times the output's peak-to-peak range over the fault-free, noise-free run."""

    output: str
    relative: float | None = None
    std: float | None = None


@dataclass(frozen=True)
class Scenario:
    """One named run of the ``scenarios`` section."""

    name: str
    duration: float
    dt: float
    samples: int
    description: str = ""
    inputs: Mapping[str, Signal] = field(default_factory=dict)
    disturbances: Mapping[str, Signal] = field(default_factory=dict)
    faults: tuple[FaultEvent, ...] = ()
    noise: tuple[Noise, ...] = ()
    seed: int = 0
    x0: tuple[float, ...] | None = None
    x_hat0: tuple[float, ...] | None = None
    line: int | None = None
    lines: Mapping[str, int | None] = field(default_factory=dict)

    @property
    def fault_free(self) -> bool:
        return not self.faults

    @property
    def onset(self) -> float | None:
        """The first fault's start, or None for a fault-free scenario."""
        return min(f.start for f in self.faults) if self.faults else None


def channel_names(channels: Channels | None, prefix: str) -> tuple[str, ...]:
    """The column names of a ``faults`` or ``disturbances`` section: its entries' names, or
    ``<prefix>1, <prefix>2, ...`` for matrices (as the observer record names them)."""
    if channels is None:
        return ()
    if channels.entries:
        return tuple(e.name for e in channels.entries)
    width = max((m.shape[1] for m in channels.matrices.values()), default=0)
    return tuple(f"{prefix}{j + 1}" for j in range(width))


def _percent(value: Any) -> float | None:
    """``'2%'`` or a number (0.02) as a fraction."""
    if isinstance(value, str):
        return percentage(value)
    number = finite_number(value)
    return None if number is None else float(number)


@dataclass(frozen=True)
class _Names:
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    parameters: frozenset[str]
    faults: tuple[str, ...]
    disturbances: tuple[str, ...]
    base: Path
    #: The interpolation of a file input that declares none: the detector's input hold.
    hold: str = "linear"


def _expression(text: Any, line: int | None, where: str, add: Add) -> sympy.Expr | None:
    if isinstance(text, bool) or not isinstance(text, str | int | float):
        add(line, where, f"expected an expression in t, found {describe(text)}")
        return None
    try:
        return parse_expression(text, {"t": TIME})
    except ExpressionError as exc:
        add(line, where, f"{exc} (a signal is an expression in t only)")
        return None


def _read_file(path: Path, column: str, line: int | None, where: str, add: Add):
    """``(times, values)`` of one column of a CSV or ``.npz`` file, checked."""
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as archive:
                missing = [k for k in ("t", column) if k not in archive]
                if missing:
                    add(
                        line,
                        where,
                        f"{path.name}: no array {', '.join(missing)}; it has "
                        f"{', '.join(archive.files)}",
                    )
                    return None
                times = np.asarray(archive["t"], dtype=float)
                values = np.asarray(archive[column], dtype=float)
        else:
            with path.open(newline="", encoding="utf-8") as handle:
                rows = [r for r in csv.reader(handle) if r]
            header = [h.strip() for h in rows[0]] if rows else []
            missing = [k for k in ("t", column) if k not in header]
            if missing:
                found = ", ".join(header) or "no header"
                add(line, where, f"{path.name}: no column {', '.join(missing)}; found {found}")
                return None
            a, b = header.index("t"), header.index(column)
            times = np.array([float(r[a]) for r in rows[1:]])
            values = np.array([float(r[b]) for r in rows[1:]])
    except (OSError, ValueError, IndexError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        add(line, where, f"cannot read {path}: {reason}")
        return None
    if times.ndim != 1 or values.shape != times.shape or len(times) < 2:
        add(
            line,
            where,
            f"{path.name}: expected t and {column} as two columns of equal length >= 2, "
            f"found shapes {times.shape} and {values.shape}",
        )
        return None
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(values))):
        add(line, where, f"{path.name}: t or {column} holds NaN or infinity")
        return None
    if not np.all(np.diff(times) > 0):
        add(line, where, f"{path.name}: t must increase")
        return None
    times.setflags(write=False)
    values.setflags(write=False)
    return times, values


def _signal(
    name: str, node: Any, line: int | None, where: str, names: _Names, add: Add, default: str
):
    if isinstance(node, LocatedMap):
        values = read_table(node, SIGNAL_FILE, where, add)
        if "file" not in values or not values["file"]:
            add(line, where, "expected {file, column, interpolate} with a file")
            return None
        column = values.get("column") or name
        read = _read_file(
            names.base / values["file"], column, line_of(node, "file") or line, where, add
        )
        if read is None:
            return None
        return Signal(
            f"{values['file']}:{column}",
            times=read[0],
            values=read[1],
            interpolate=values.get("interpolate", default),
            line=line,
        )
    expression = _expression(node, line, where, add)
    return None if expression is None else Signal(str(node), expression, line=line)


def _signals(
    node: Any,
    line: int | None,
    where: str,
    allowed: tuple[str, ...],
    what: str,
    names: _Names,
    add: Add,
    default: str,
) -> dict[str, Signal]:
    if not is_mapping(node, line, where, f"a mapping {what}: signal", add):
        return {}
    found = {}
    for key, value in node.items():
        at, key_line = f"{where}.{key}", line_of(node, key) or line
        if key not in allowed:
            listing = (
                f"expected one of {', '.join(allowed)}" if allowed else f"the model has no {what}s"
            )
            add(
                key_line, at, f"no {what} named {key!r}{did_you_mean(str(key), allowed)}; {listing}"
            )
            continue
        signal = _signal(str(key), value, key_line, at, names, add, default)
        if signal is not None:
            found[str(key)] = signal
    return found


def _fault(node: Any, line: int | None, where: str, names: _Names, add: Add):
    if not is_mapping(node, line, where, "{fault | parameter, profile, start, ...}", add):
        return None
    values = read_table(node, FAULT_EVENT, where, add)
    ok = len(values) == len([k for k in node if k in FAULT_EVENT.by_name])
    fault, parameter = node.get("fault"), node.get("parameter")
    if (fault is None) == (parameter is None):
        add(
            line,
            where,
            "expected exactly one of 'fault' (a fault of the faults section) and 'parameter'",
        )
        return None
    if fault is not None and fault not in names.faults:
        listing = ", ".join(names.faults) or "none: the model has no faults section"
        add(
            line_of(node, "fault") or line,
            where,
            f"no fault named {fault!r}{did_you_mean(str(fault), names.faults)}; "
            f"expected one of {listing}",
        )
        ok = False
    if parameter is not None and parameter not in names.parameters:
        add(
            line_of(node, "parameter") or line,
            where,
            f"no parameter named {parameter!r}{did_you_mean(str(parameter), names.parameters)}",
        )
        ok = False
    profile = values.get("profile")
    if "profile" not in node:
        add(line, where, f"missing 'profile'; expected one of {', '.join(PROFILES)}")
    if profile is None:
        return None
    needed = PROFILE_KEYS[profile]
    missing = [k for k in needed if k not in node]
    if missing:
        add(line, where, f"profile {profile} needs {' and '.join(missing)}")
        ok = False
    extra = [
        k for k in ("size", "width", "end", "rate", "expression") if k in node and k not in needed
    ]
    if extra:
        add(
            line,
            where,
            f"profile {profile} does not take {', '.join(extra)}; it takes {', '.join(needed)}",
        )
        ok = False
    start = values.get("start", 0.0)
    if profile == "ramp" and "end" in values and values["end"] <= start:
        add(
            line_of(node, "end") or line,
            f"{where}.end",
            f"a ramp must end after its start ({start:g} s), found {values['end']:g}",
        )
        ok = False
    expression = None
    if profile == "expression" and "expression" in values:
        expression = _expression(
            values["expression"], line_of(node, "expression") or line, f"{where}.expression", add
        )
        ok = ok and expression is not None
    if not ok:
        return None
    kind = "fault" if fault is not None else "parameter"
    return FaultEvent(
        str(fault if fault is not None else parameter),
        kind,
        profile,
        float(start),
        values.get("size"),
        values.get("width"),
        values.get("end"),
        values.get("rate"),
        expression,
        line,
    )


def _noise(node: Any, line: int | None, where: str, names: _Names, add: Add):
    if not is_mapping(node, line, where, "a mapping output: {relative} or {std}", add):
        return ()
    found = []
    for output, spec in node.items():
        at, key_line = f"{where}.{output}", line_of(node, output) or line
        if output != "all" and output not in names.outputs:
            listing = ", ".join(names.outputs) or "none"
            add(
                key_line,
                at,
                f"no output named {output!r}"
                f"{did_you_mean(str(output), names.outputs)}; expected all or one of {listing}",
            )
            continue
        if not is_mapping(spec, key_line, at, "{relative: 2%} or {std: number}", add):
            continue
        values = read_table(spec, NOISE, at, add)
        if len([k for k in spec if k in NOISE.by_name]) != 1:
            add(key_line, at, "expected exactly one of relative and std")
            continue
        relative = None
        if "relative" in spec:
            relative = _percent(spec["relative"])
            if relative is None or relative < 0:
                add(
                    line_of(spec, "relative") or key_line,
                    f"{at}.relative",
                    f"expected a nonnegative fraction such as 2% or 0.02, found "
                    f"{describe(spec['relative'])}",
                )
                continue
        elif "std" not in values:
            continue
        targets = names.outputs if output == "all" else (str(output),)
        found += [Noise(o, relative, values.get("std")) for o in targets]
    by_output = {n.output: n for n in found}  # a named output overrides all
    return tuple(by_output[o] for o in names.outputs if o in by_output)


def _scenario(
    node: Any, line: int | None, where: str, names: _Names, dt: float | None, initial, add: Add
) -> Scenario | None:
    if not is_mapping(node, line, where, "a mapping {name, duration, ...}", add):
        return None
    values = read_table(
        node,
        SCENARIO,
        where,
        add,
        inputs=keep,
        disturbances=keep,
        faults=keep,
        noise=keep,
        initial=keep,
    )
    ok = True
    for key in SCENARIO.required:
        if key not in node:
            add(line, where, f"missing '{key}'")
            ok = False
    name = node.get("name")
    if "name" in node and (not is_identifier(name) or name in RESERVED_NAMES):
        add(
            line_of(node, "name") or line,
            f"{where}.name",
            f"expected a name (an identifier), found {describe(name)}",
        )
        ok = False
    step = values.get("dt", dt)
    duration = values.get("duration")
    count = 0
    if step is None:
        add(line, where, "no sample step: give dt here or in the detection section")
        ok = False
    elif duration is not None:
        ratio = duration / step
        count = round(ratio)
        if count < 1 or abs(ratio - count) > SAMPLES_RTOL * max(1.0, ratio):
            add(
                line_of(node, "duration") or line,
                f"{where}.duration",
                f"expected a whole number of samples of dt = {step:g} s, found "
                f"{duration:g} s = {ratio:.10g} samples",
            )
            ok = False
    signals: dict[str, dict[str, Signal]] = {}
    for key, allowed, what, default in (
        ("inputs", names.inputs, "input", names.hold),
        ("disturbances", names.disturbances, "disturbance", "linear"),
    ):
        signals[key] = (
            _signals(
                node[key], line_of(node, key), f"{where}.{key}", allowed, what, names, add, default
            )
            if key in node
            else {}
        )
    inputs, disturbances = signals["inputs"], signals["disturbances"]
    faults = []
    if "faults" in node:
        events = node["faults"]
        if not isinstance(events, list):
            add(
                line_of(node, "faults"),
                f"{where}.faults",
                f"expected a list of fault events, found {describe(events)}",
            )
        else:
            for i, event in enumerate(events):
                read = _fault(event, line_of(events, i) or line, f"{where}.faults[{i}]", names, add)
                if read is None:
                    ok = False
                else:
                    faults.append(read)
    noise = ()
    if "noise" in node:
        noise = _noise(node["noise"], line_of(node, "noise"), f"{where}.noise", names, add)
    x0, x_hat0 = (initial.x, initial.x_hat) if initial is not None else (None, None)
    if "initial" in node and is_mapping(
        node["initial"],
        line_of(node, "initial"),
        f"{where}.initial",
        "{x: [...], x_hat: [...]}",
        add,
    ):
        vectors = read_table(node["initial"], INITIAL, f"{where}.initial", add)
        x0, x_hat0 = vectors.get("x", x0), vectors.get("x_hat", x_hat0)
    if not ok or step is None or duration is None:
        return None
    lines = {k: line_of(node, k) for k in node}
    return Scenario(
        str(name),
        float(duration),
        float(step),
        int(count),
        str(values.get("description") or ""),
        inputs,
        disturbances,
        tuple(faults),
        noise,
        int(values.get("seed", 0)),
        x0,
        x_hat0,
        line,
        lines,
    )


def read_scenarios(
    node: Any,
    line: int | None,
    *,
    inputs: tuple[str, ...],
    outputs: tuple[str, ...],
    parameters: set[str],
    faults: Channels | None,
    disturbances: Channels | None,
    dt: float | None,
    initial: Any,
    base: Path,
    add: Add,
    input_hold: str = "foh",
) -> tuple[Scenario, ...]:
    """Check and read the ``scenarios`` section.

    Parameters
    ----------
    node : object
        The section as read from the model file (a list of scenarios).
    line : int or None
        Where the section starts.
    inputs, outputs : tuple of str
        The model's inputs and its outputs (detector ids).
    parameters : set of str
        Parameter names (targets of component faults).
    faults, disturbances : Channels or None
        The model's channel sections (their column names are what scenarios drive).
    dt : float or None
        ``detection.dt``, the default sample step.
    input_hold : {"foh", "zoh"}
        ``detection.input_hold``: a file input that declares no interpolation is linear
        between its samples (foh) or held (zoh), as the detector takes it.
    initial : Initial or None
        The ``initial`` section, the default initial states.
    base : Path
        The folder file signals are relative to (the model file's).
    add : callable
        Records each problem.

    Returns
    -------
    tuple of Scenario
        The valid scenarios, in file order.
    """
    if not isinstance(node, list) or not node:
        add(line, "scenarios", f"expected a list of scenarios, found {describe(node)}")
        return ()
    names = _Names(
        inputs,
        outputs,
        frozenset(parameters),
        channel_names(faults, "f"),
        channel_names(disturbances, "d"),
        base,
        "hold" if input_hold == "zoh" else "linear",
    )
    found: list[Scenario] = []
    seen: dict[str, int | None] = {}
    for i, item in enumerate(node):
        item_line = line_of(node, i) or line
        scenario = _scenario(item, item_line, f"scenarios[{i}]", names, dt, initial, add)
        name = item.get("name") if isinstance(item, LocatedMap) else None
        if isinstance(name, str) and name in seen:
            add(
                line_of(item, "name") or item_line,
                f"scenarios[{i}].name",
                f"'{name}' is already a scenario on line {seen[name]}",
            )
            continue
        if isinstance(name, str):
            seen[name] = line_of(item, "name") or item_line
        if scenario is not None:
            found.append(scenario)
    return tuple(found)
