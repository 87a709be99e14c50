"""The validated model: frozen values produced by :mod:`bgc.bondgraph.loader`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import sympy

if TYPE_CHECKING:
    from .scenarios import Scenario

from .elements import ElementType, Family

#: The symbol for time in every expression.
TIME = sympy.Symbol("t")


@dataclass(frozen=True)
class Parameter:
    """A named numeric parameter."""

    name: str
    value: float
    unit: str | None = None
    description: str | None = None
    line: int | None = None
    #: ``(lo, hi)`` from ``uncertainty:``, or None for an exactly known parameter.
    uncertainty: tuple[float, float] | None = None


@dataclass(frozen=True)
class Element:
    """One element of the bond graph.

    ``attrs`` holds the parsed fields: sympy expressions (``effort``, ``modulus``),
    a :class:`~bgc.bondgraph.elements.Law` under ``"law"`` for storage and
    resistors, strings for detectors (``measures``, ``signal``).
    """

    id: str
    type: ElementType
    written_type: str
    attrs: Mapping[str, object]
    line: int | None = None

    @property
    def family(self) -> Family:
        return self.type.family

    @property
    def signal(self) -> str | None:
        """A detector's signal name, if it has one."""
        value = self.attrs.get("signal")
        return value if isinstance(value, str) else None

    @property
    def unit(self) -> str | None:
        """The declared unit of a storage element's state or a detector's signal."""
        value = self.attrs.get("unit")
        return value if isinstance(value, str) else None

    @property
    def measures(self) -> str | None:
        """What a detector measures: effort, flow, momentum or displacement."""
        value = self.attrs.get("measures")
        return value if isinstance(value, str) else None


@dataclass(frozen=True)
class Bond:
    """A bond ``tail -> head``: positive power flows from tail to head.

    ``index`` is 1-based in file order. A bond to a detector is a signal bond
    (``power`` is False): it carries no power and gets no causal stroke.
    """

    index: int
    tail: str
    head: str
    power: bool
    line: int | None = None

    def other(self, element: str) -> str:
        """The element at the other end of the bond."""
        return self.head if element == self.tail else self.tail

    def __str__(self) -> str:
        return f"{self.tail} -> {self.head}"


# --- the observer-design and detection sections, as checked when the model loads ---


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
    """The ``initial`` section: the plant's and the observer's initial states."""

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
    #: The derivative estimator: ``{"method": "backward"}`` or ``{"method": "savitzky-golay",
    #: "window": W, "degree": d}``, and the line of its degree (or of the mapping).
    derivative: Mapping[str, Any] = field(default_factory=lambda: {"method": "backward"})
    derivative_line: int | None = None
    #: How the detector takes the inputs over a sample period: "foh" (linear between
    #: samples) or "zoh" (held at the last sample).
    input_hold: str = "foh"
    #: The ARRs' noise margin: its factor k and each detector's noise standard deviation.
    noise_k: float = 0.0
    sigma_y: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Sections:
    """The observer-design and detection sections read (None: not in the model)."""

    faults: Channels | None = None
    disturbances: Channels | None = None
    initial: Initial | None = None
    observer: ObserverSpec | None = None
    detection: Detection | None = None
    #: The ``scenarios`` section (:class:`bgc.bondgraph.scenarios.Scenario`), in file order.
    scenarios: tuple[Scenario, ...] = ()
    #: Where each section starts.
    lines: Mapping[str, int | None] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Model:
    """A validated bond-graph model.

    Attributes
    ----------
    file : str
        Where the model came from.
    name, description : str
    parameters : tuple of Parameter
        In file order.
    inputs : tuple of str
        Input names, in file order.
    elements : tuple of Element
        In file order.
    bonds : tuple of Bond
        In file order.
    symbols : mapping of str to sympy.Symbol
        Every name an expression may use: parameters, inputs, signals and ``t``.
    sections : Sections
        The observer-design, detection and scenario sections (``faults``,
        ``disturbances``, ``initial``, ``observer``, ``detection``, ``scenarios``), checked
        for structure.
    warnings : tuple of str
    input_units : mapping of str to str
        The declared units of inputs.
    """

    file: str
    name: str
    description: str
    parameters: tuple[Parameter, ...]
    inputs: tuple[str, ...]
    elements: tuple[Element, ...]
    bonds: tuple[Bond, ...]
    symbols: Mapping[str, sympy.Symbol]
    sections: Sections = field(default_factory=Sections)
    warnings: tuple[str, ...] = ()
    #: Units of the inputs that declare one (``inputs: [{name, unit}]``).
    input_units: Mapping[str, str] = field(default_factory=dict)

    @cached_property
    def by_id(self) -> Mapping[str, Element]:
        """Elements by id."""
        return {e.id: e for e in self.elements}

    @cached_property
    def bonds_of(self) -> Mapping[str, tuple[Bond, ...]]:
        """Each element's bonds (power and signal), in file order."""
        table: dict[str, list[Bond]] = {e.id: [] for e in self.elements}
        for bond in self.bonds:
            table[bond.tail].append(bond)
            table[bond.head].append(bond)
        return {k: tuple(v) for k, v in table.items()}

    def power_bonds_of(self, element: str) -> tuple[Bond, ...]:
        """An element's power bonds; for two-ports, port 1 (the bond in) first."""
        bonds = [b for b in self.bonds_of[element] if b.power]
        if self.by_id[element].family is Family.TWO_PORT:
            bonds.sort(key=lambda b: b.tail == element)
        return tuple(bonds)

    @cached_property
    def parameter_values(self) -> Mapping[sympy.Symbol, float]:
        """Parameter symbol -> numeric value."""
        return {self.symbols[p.name]: p.value for p in self.parameters}

    @cached_property
    def detectors(self) -> tuple[Element, ...]:
        """Detectors in file order: the model's outputs."""
        return tuple(e for e in self.elements if e.family is Family.DETECTOR)
