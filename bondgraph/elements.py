"""Element types: each says its fields, its ports, its causality and its law.

An :class:`ElementType` is data. The loader reads :attr:`ElementType.fields`
to validate a model, the causality algorithm reads :attr:`ElementType.causality`
and :attr:`ElementType.ports`, and the equation builder calls
:attr:`ElementType.equations` with the element's bonds once causality is known.
Adding an element type means adding one entry to :data:`ELEMENT_TYPES`.

Causality is written per bond as ``effort_in``: whether the element receives
effort on that bond (the causal stroke is at the element's end of the bond).
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import sympy


class Family(enum.Enum):
    """What an element is, for validation, causality order and reporting."""

    SOURCE = "source"
    STORAGE = "storage"
    RESISTOR = "resistor"
    TWO_PORT = "two-port"
    JUNCTION = "junction"
    DETECTOR = "detector"


@dataclass(frozen=True)
class Law:
    """A one-port constitutive law ``output = expression(variable)``.

    Parameters
    ----------
    output, input : str
        Port or state variable names: ``"e"``, ``"f"``, ``"q"`` or ``"p"``.
    expression : sympy.Expr
        Right-hand side, in terms of ``variable``.
    variable : sympy.Symbol
        Placeholder for the input variable.
    linear_coefficient : sympy.Expr or None
        For laws written with a coefficient (``resistance: B``), the coefficient
        such that ``output = coefficient * input``.
    """

    output: str
    input: str
    expression: sympy.Expr
    variable: sympy.Symbol
    linear_coefficient: sympy.Expr | None = None

    def apply(self, value: sympy.Expr) -> sympy.Expr:
        """The output for a given input value."""
        return self.expression.xreplace({self.variable: value})

    def inverse(self) -> Law | None:
        """The law solved for its input, or ``None`` when there is no unique inverse."""
        y = sympy.Symbol(f"__law_{self.output}", real=True)
        if self.linear_coefficient is not None:
            return Law(
                self.input, self.output, y / self.linear_coefficient, y, 1 / self.linear_coefficient
            )
        try:
            solutions = sympy.solve(sympy.Eq(self.expression, y), self.variable, dict=False)
        except (NotImplementedError, ValueError, TypeError):
            return None
        real = [s for s in solutions if self._is_real_inverse(s, y)]
        if len(real) != 1:
            return None
        return Law(self.input, self.output, real[0], y)

    def _is_real_inverse(self, candidate: sympy.Expr, y: sympy.Symbol) -> bool:
        """Whether ``candidate(y)`` is real and solves the law at some sample points.

        Other symbols (parameters) and signals (inputs as functions of time in the ARR
        stage) take a positive sample value.
        """
        both = candidate + self.expression
        others: dict[sympy.Basic, sympy.Expr] = {
            s: sympy.Float(1.3) for s in both.free_symbols if s not in (y, self.variable)
        }
        others.update({f: sympy.Float(1.3) for f in both.atoms(sympy.Derivative)})
        others.update(
            {
                f: sympy.Float(1.3)
                for f in both.atoms(sympy.Function)
                if isinstance(f, sympy.core.function.AppliedUndef)
            }
        )
        for value in (-2.3, -0.7, 0.4, 1.9, 5.1):
            try:
                x = complex(candidate.xreplace({**others, y: sympy.Float(value)}).evalf())
                if abs(x.imag) > 1e-12 * max(1.0, abs(x.real)):
                    continue
                back = complex(self.apply(sympy.Float(x.real)).xreplace(others).evalf())
            except (TypeError, ValueError, ZeroDivisionError, OverflowError):
                continue
            if abs(back - value) <= 1e-9 * max(1.0, abs(value)):
                return True
        return False


@dataclass(frozen=True)
class Port:
    """A bond as seen from one element, once causality is known.

    ``sign`` is +1 when positive power flows into the element, -1 when out of it.
    """

    bond: int
    effort: sympy.Symbol
    flow: sympy.Symbol
    effort_in: bool
    sign: int


@dataclass(frozen=True)
class Assign:
    """``target := expression`` in the causal order of the bond graph."""

    target: sympy.Symbol
    expression: sympy.Expr
    element: str


@dataclass(frozen=True)
class AssignRate:
    """``target := d/dt expression``: the output of storage in derivative causality."""

    target: sympy.Symbol
    expression: sympy.Expr
    element: str
    state: sympy.Symbol


@dataclass(frozen=True)
class Rate:
    """``d/dt state = variable``: the state equation of storage in integral causality."""

    state: sympy.Symbol
    variable: sympy.Symbol
    element: str


Relation = Assign | AssignRate | Rate


# --- causality rules -------------------------------------------------------------------


@dataclass(frozen=True)
class Fixed:
    """A source: always the same causality (``effort_in`` on its one bond)."""

    effort_in: bool


@dataclass(frozen=True)
class Storage:
    """Storage: integral causality (``integral_effort_in``) preferred, derivative allowed."""

    integral_effort_in: bool


@dataclass(frozen=True)
class Free:
    """A resistor: either causality; the one its law is written in is preferred."""


@dataclass(frozen=True)
class ExactlyOne:
    """Exactly one port has ``effort_in == polarity``.

    ``polarity`` is one bool for every port (junctions) or one per port (two-ports).
    0-junction: one bond sets the effort. 1-junction: one bond sets the flow.
    TF: effort passes through. GY: effort in on one side means effort in on both.
    """

    polarity: bool | tuple[bool, ...]

    def literal(self, position: int) -> bool:
        """The polarity of the port at ``position``."""
        if isinstance(self.polarity, bool):
            return self.polarity
        return self.polarity[position]


CausalRule = Fixed | Storage | Free | ExactlyOne


@dataclass(frozen=True)
class FieldSpec:
    """A field an element may have in the model file."""

    kind: str  # "expr", "law", "choice", "name", "bool", "text"
    required: bool = False
    choices: tuple[str, ...] = ()
    description: str = ""


@dataclass(frozen=True)
class PortCount:
    """How many power bonds an element must have, into it and out of it."""

    into: tuple[int, int | None]
    out_of: tuple[int, int | None]


EquationBuilder = Callable[
    [str, Mapping[str, object], Sequence[Port], sympy.Symbol | None], list[Relation]
]


@dataclass(frozen=True)
class ElementType:
    """One kind of bond-graph element, described declaratively."""

    name: str
    family: Family
    fields: Mapping[str, FieldSpec]
    ports: PortCount
    causality: CausalRule | None
    equations: EquationBuilder | None
    description: str = ""
    aliases: tuple[str, ...] = field(default=())
    #: For storage: the state's prefix and the law's (output, input) names.
    state_prefix: str = ""
    law_form: Mapping[str, str] = field(default_factory=dict)


# --- constitutive equations ----------------------------------------------------------


def _only(ports: Sequence[Port]) -> Port:
    (port,) = ports
    return port


def _source_equations(attribute: str) -> EquationBuilder:
    def build(element, attrs, ports, state):
        port = _only(ports)
        target = port.effort if attribute == "effort" else port.flow
        return [Assign(target, attrs[attribute], element)]

    return build


def _storage_equations(element, attrs, ports, state):
    """C: e = g(q), d/dt q = f.  I: f = g(p), d/dt p = e.  Derivative: the inverse law."""
    port = _only(ports)
    law: Law = attrs["law"]
    variables = {"e": port.effort, "f": port.flow}
    assert state is not None
    is_capacitor = law.input == "q"
    rate_variable = port.flow if is_capacitor else port.effort
    if port.effort_in != is_capacitor:  # integral causality
        return [
            Assign(variables[law.output], law.apply(state), element),
            Rate(state, rate_variable, element),
        ]
    inverse = law.inverse()
    if inverse is None:
        raise NotInvertibleError(element, law)
    return [AssignRate(rate_variable, inverse.apply(variables[law.output]), element, state)]


class NotInvertibleError(Exception):
    """A law must be used the other way round and cannot be solved for its input."""

    def __init__(self, element: str, law: Law):
        super().__init__(element)
        self.element = element
        self.law = law


def _resistor_equations(element, attrs, ports, state):
    port = _only(ports)
    law: Law = attrs["law"]
    variables = {"e": port.effort, "f": port.flow}
    wanted_output = "f" if port.effort_in else "e"
    if law.output != wanted_output:
        inverse = law.inverse()
        if inverse is None:
            raise NotInvertibleError(element, law)
        law = inverse
    return [Assign(variables[law.output], law.apply(variables[law.input]), element)]


def _tf_equations(element, attrs, ports, state):
    """TF: e1 = n·e2, f2 = n·f1 (port 1 is the bond into the TF)."""
    one, two = ports
    n = attrs["modulus"]
    if two.effort_in:
        return [
            Assign(one.effort, n * two.effort, element),
            Assign(two.flow, n * one.flow, element),
        ]
    return [Assign(two.effort, one.effort / n, element), Assign(one.flow, two.flow / n, element)]


def _gy_equations(element, attrs, ports, state):
    """GY: e1 = r·f2, e2 = r·f1."""
    one, two = ports
    r = attrs["modulus"]
    if not one.effort_in:
        return [
            Assign(one.effort, r * two.flow, element),
            Assign(two.effort, r * one.flow, element),
        ]
    return [Assign(two.flow, one.effort / r, element), Assign(one.flow, two.effort / r, element)]


def _junction_equations(common: str) -> EquationBuilder:
    """0-junction (common effort, flows balance) or 1-junction (common flow, efforts balance)."""

    def build(element, attrs, ports, state):
        strong_effort_in = common == "effort"
        (strong,) = [p for p in ports if p.effort_in == strong_effort_in]
        others = [p for p in ports if p is not strong]

        def common_of(p: Port) -> sympy.Symbol:
            return p.effort if common == "effort" else p.flow

        def balanced_of(p: Port) -> sympy.Symbol:
            return p.flow if common == "effort" else p.effort

        relations: list[Relation] = [
            Assign(common_of(p), common_of(strong), element) for p in others
        ]
        total = sympy.Add(*(p.sign * balanced_of(p) for p in others))
        relations.append(Assign(balanced_of(strong), -strong.sign * total, element))
        return relations

    return build


_EXPR = FieldSpec("expr", required=True)
#: Whether the element appears as a column of the fault signature matrix (default true).
_FAULTABLE = FieldSpec("bool", description="false: not a column of the fault signature matrix")
#: Whether a source's value is known (default true); unknown sources are eliminated from ARRs.
_KNOWN = FieldSpec("bool", description="false: an unknown input or disturbance")
#: The unit of a storage element's state (q or p) or of a detector's measured signal: text,
#: copied into the compiled output and the generated code, not checked.
_UNIT = FieldSpec("text", description="the unit of the state or of the measured signal")

ELEMENT_TYPES: Mapping[str, ElementType] = {
    t.name: t
    for t in (
        *(
            ElementType(
                name,
                Family.SOURCE,
                {value: _EXPR, "known": _KNOWN, "faultable": _FAULTABLE},
                PortCount((0, 0), (1, 1)),
                Fixed(effort_in=value == "flow"),
                _source_equations(value),
                f"{value} source",
                aliases=(f"M{name}",),
            )
            for name, value in (("Se", "effort"), ("Sf", "flow"))
        ),
        *(
            ElementType(
                name,
                Family.STORAGE,
                {
                    coefficient: FieldSpec("expr"),
                    "law": FieldSpec("law"),
                    "faultable": _FAULTABLE,
                    "unit": _UNIT,
                },
                PortCount((1, 1), (0, 0)),
                Storage(integral_effort_in=name == "I"),
                _storage_equations,
                f"{description}: {output} = {state}/{name} or {output} = g({state})",
                state_prefix=state,
                law_form={output: state},
            )
            for name, coefficient, description, output, state in (
                ("C", "capacitance", "capacitor", "e", "q"),
                ("I", "inertance", "inertia", "f", "p"),
            )
        ),
        ElementType(
            "R",
            Family.RESISTOR,
            {"resistance": FieldSpec("expr"), "law": FieldSpec("law"), "faultable": _FAULTABLE},
            PortCount((1, 1), (0, 0)),
            Free(),
            _resistor_equations,
            "resistor: e = R·f, e = g(f) or f = g(e)",
            law_form={"e": "f", "f": "e"},
        ),
        *(
            ElementType(
                name,
                Family.TWO_PORT,
                {"modulus": _EXPR, "faultable": _FAULTABLE},
                PortCount((1, 1), (1, 1)),
                ExactlyOne(polarity),
                equations,
                description,
                aliases=(f"M{name}",),
            )
            for name, polarity, equations, description in (
                ("TF", (True, True), _tf_equations, "transformer: e1 = n·e2, f2 = n·f1"),
                ("GY", (True, False), _gy_equations, "gyrator: e1 = r·f2, e2 = r·f1"),
            )
        ),
        *(
            ElementType(
                name,
                Family.JUNCTION,
                {},
                PortCount((0, None), (0, None)),
                ExactlyOne(common == "effort"),
                _junction_equations(common),
                f"{name}-junction: common {common}, {balanced}s balance",
            )
            for name, common, balanced in (("0", "effort", "flow"), ("1", "flow", "effort"))
        ),
        *(
            ElementType(
                name,
                Family.DETECTOR,
                {
                    "measures": FieldSpec("choice", True, measures),
                    "signal": FieldSpec("name"),
                    "faultable": _FAULTABLE,
                    "unit": _UNIT,
                },
                PortCount((1, 1), (0, 0)),
                None,
                None,
                f"{measures[0]} detector, on a {junction}-junction",
            )
            for name, measures, junction in (
                ("De", ("effort", "momentum"), "0"),
                ("Df", ("flow", "displacement"), "1"),
            )
        ),
    )
}

#: Every accepted spelling of a type -> its canonical type.
TYPE_NAMES: Mapping[str, ElementType] = {
    **ELEMENT_TYPES,
    **{alias: t for t in ELEMENT_TYPES.values() for alias in t.aliases},
}

#: The junction a detector must sit on.
DETECTOR_JUNCTION = {"De": "0", "Df": "1"}


def linear_law(family_type: ElementType, coefficient: sympy.Expr) -> Law:
    """The law of a storage or resistor given by its coefficient.

    C: e = q/C. I: f = p/I. R: e = R·f.
    """
    ((output, inp),) = [next(iter(family_type.law_form.items()))]
    variable = sympy.Symbol(f"__law_{inp}", real=True)
    if family_type.name == "R":
        return Law(output, inp, coefficient * variable, variable, coefficient)
    return Law(output, inp, variable / coefficient, variable, 1 / coefficient)
