"""Whether an ARR is sensitive to an element's fault: the entries of the fault signature matrix.

Every element ``e`` gets its own fault signal ``fault[e](t)`` (:func:`fault_signal`), added to
what the element computes (see :func:`bgc.bondgraph.arr.derive_arrs`): a resistor's or a
storage element's causal output (its effort or its flow), a source's value, a detector's
reading, a TF's or GY's modulus. The ARR is derived with these signals in it; it is sensitive
to ``e`` when its derivative with respect to ``fault[e]``, to one of its time derivatives or
inside one of its integrals, is not identically zero. Two elements that share a parameter
stay apart, and a relation that the elimination used but that cancels leaves no trace.

:func:`sensitivity` decides that: symbolically when the coefficient reduces to zero (or is a
nonzero number), else by exact evaluation at random rational points (a nonzero value proves
sensitivity), else, when every point gives zero and ``simplify`` cannot prove it, the answer is
:data:`UNDECIDED`, never a guess.
"""

from __future__ import annotations

import functools
import hashlib
import random
from collections.abc import Iterable

import sympy

from .model import TIME

#: The answer when neither a proof of zero nor a nonzero value was found.
UNDECIDED = None

#: Random points tried before an expression that is zero at all of them is called undecided.
POINTS = 4

#: One function of (element marker, t) for every fault: a new sympy function class per
#: element would cost a fraction of a millisecond each.
_FAULT = sympy.Function("fault[]", real=True)  # not an identifier: no model name clashes


@functools.lru_cache(maxsize=65536)
def fault_signal(element: str) -> sympy.Expr:
    """The additive fault ``fault[]([<element>], t)`` of an element.

    The marker ``[<element>]`` is a symbol that no model name can be (names are
    identifiers), so the fault never clashes with a parameter or a signal.
    """
    return _FAULT(sympy.Symbol(f"[{element}]", real=True), TIME)


def fault_element(function: sympy.Expr) -> str | None:
    """The element of a fault signal, or None for any other expression."""
    if getattr(function, "func", None) is _FAULT:
        return function.args[0].name[1:-1]
    return None


def faults_in(expression: sympy.Expr) -> set[str]:
    """The elements whose fault signal appears in ``expression``."""
    found = set()
    for function in expression.atoms(sympy.Function):
        element = fault_element(function)
        if element is not None:
            found.add(element)
    return found


def without_faults(expression: sympy.Expr) -> sympy.Expr:
    """``expression`` with every fault signal set to zero (derivatives and integrals of
    zero removed)."""
    zeros = {
        f: sympy.Integer(0)
        for f in expression.atoms(sympy.Function)
        if fault_element(f) is not None
    }
    if not zeros:
        return expression
    return _zero_out(expression, zeros)


def _zero_out(expression: sympy.Expr, zeros: dict) -> sympy.Expr:
    replaced = expression.xreplace(zeros)

    def vanishes(node: sympy.Basic) -> bool:
        if isinstance(node, sympy.Derivative):
            return node.expr == 0
        if isinstance(node, sympy.Integral):
            return node.function == 0
        return False

    return replaced.replace(vanishes, lambda node: sympy.Integer(0))


def sensitivity(expression: sympy.Expr, element: str) -> bool | None:
    """Whether ``expression`` depends on the fault of ``element`` (None: undecided).

    The other faults are set to zero. The expression's dependence is read through its
    atoms: the fault signal and its time derivatives (partial derivatives), and integrals
    whose integrand depends on the fault (the integral's coefficient and the integrand's
    dependence must both be nonzero).

    Parameters
    ----------
    expression : sympy.Expr
        An ARR with fault signals (:attr:`bgc.bondgraph.arr.ARR.with_faults`).
    element : str

    Returns
    -------
    bool or None
        True when a coefficient is shown not to be identically zero, False when every
        coefficient is shown to be zero, None (:data:`UNDECIDED`) otherwise.

    Examples
    --------
    >>> a, b = sympy.symbols("a b", positive=True)
    >>> f = fault_signal("r")
    >>> sensitivity(a * f.diff(TIME) + b * fault_signal("c"), "r")
    True
    >>> sensitivity((a + b) * f - a * f - b * f + 1, "r")
    False
    >>> sensitivity((sympy.sin(a)**2 + sympy.cos(a)**2 - 1) * f, "r")
    False
    """
    return sensitivities(expression, (element,))[element]


def sensitivities(expression: sympy.Expr, elements: Iterable[str]) -> dict[str, bool | None]:
    """:func:`sensitivity` for several elements, reading the expression once.

    Terms in which one fault atom (the signal or a derivative of it) is a plain factor are
    sorted by atom and their coefficients summed; only the other terms (a fault inside a
    nonlinear function, an integral, a product of faults) go through partial derivatives.
    """
    linear: dict[str, dict[sympy.Expr, list[sympy.Expr]]] = {}
    general: dict[str, list[sympy.Expr]] = {}
    for term in sympy.Add.make_args(expression):
        factors = sympy.Mul.make_args(term)
        carriers = [f for f in factors if _carrier_element(f) is not None]
        rest = [f for f in factors if _carrier_element(f) is None]
        if len(carriers) == 1 and not any(faults_in(r) for r in rest):
            (carrier,) = carriers
            linear.setdefault(_carrier_element(carrier) or "", {}).setdefault(carrier, []).append(
                sympy.Mul(*rest)
            )
            continue
        for owner in faults_in(term):
            general.setdefault(owner, []).append(term)
    answers: dict[str, bool | None] = {}
    for element in elements:
        own = fault_signal(element)
        coefficients = [
            sympy.Add(*c)
            for _, c in sorted(
                linear.get(element, {}).items(), key=lambda kv: sympy.default_sort_key(kv[0])
            )
        ]
        if general.get(element):
            rest = sympy.Add(*general[element])
            others = {
                f: sympy.Integer(0)
                for f in rest.atoms(sympy.Function)
                if fault_element(f) not in (None, element)
            }
            rest = _zero_out(rest, others) if others else rest
            linear_part = sympy.Add(
                *(c * a for a, cs in linear.get(element, {}).items() for c in cs)
            )
            coefficients = list(_coefficients(linear_part + rest, own))
        found = [_nonzero(c) for c in coefficients]
        if any(a is True for a in found):
            answers[element] = True
        elif all(a is False for a in found):
            answers[element] = False
        else:
            answers[element] = UNDECIDED
    return answers


def _carrier_element(factor: sympy.Expr) -> str | None:
    """The element whose fault ``factor`` is (the signal, a derivative of it, or its integral
    in t), else None."""
    if isinstance(factor, sympy.Derivative):
        return fault_element(factor.expr)
    if isinstance(factor, sympy.Integral) and factor.limits == ((TIME,),):
        inner = factor.function
        return _carrier_element(inner) if not isinstance(inner, sympy.Integral) else None
    return fault_element(factor)


def _coefficients(expression: sympy.Expr, own: sympy.Expr) -> Iterable[sympy.Expr]:
    """Expressions whose joint non-vanishing means dependence on ``own``.

    For every atom that carries the fault (the signal, a derivative of it), the partial
    derivative (a function of the signals and of the fault itself); for an integral that
    holds it, the product of the integral's partial derivative and the integrand's own
    coefficients.
    """
    integrals = [i for i in expression.atoms(sympy.Integral) if i.has(own)]
    placeholders = {
        i: sympy.Dummy(f"integral{k}")
        for k, i in enumerate(sorted(integrals, key=sympy.default_sort_key))
    }
    back = {p: i for i, p in placeholders.items()}
    outer = expression.xreplace(placeholders)
    # A derivative of the fault inside an integral is handled with the integral.
    carriers = [a for a in outer.atoms(sympy.Derivative) if a.expr == own]
    if outer.has(own):
        carriers.append(own)
    for carrier in sorted(carriers, key=sympy.default_sort_key):
        yield sympy.diff(outer, carrier).xreplace(back)
    for integral, placeholder in placeholders.items():
        slope = sympy.diff(outer, placeholder).xreplace(back)
        # Dependence through the integral needs both factors nonzero: their product is
        # nonzero iff both are (a product of functions that are not identically zero is
        # not identically zero).
        for coefficient in _coefficients(integral.function, own):
            yield slope * coefficient


def _nonzero(expression: sympy.Expr) -> bool | None:
    """True if ``expression`` is not identically zero, False if it is, None if undecided.

    A nonzero value at a point proves the first; zero at every point is only a reason to
    look for a proof (``cancel``, then ``simplify``).
    """
    if expression == 0:
        return False
    atoms = _variables(expression)
    rng = random.Random(_seed(expression))
    evaluated = 0
    for _ in range(3 * POINTS):
        if evaluated >= POINTS:
            break
        point = {a: sympy.Rational(rng.randint(-97, 97) or 1, rng.randint(2, 61)) for a in atoms}
        value = _evaluate(expression, point)
        if value is None:
            continue
        evaluated += 1
        if value:
            return True
    if sympy.cancel(sympy.expand(expression)) == 0 or sympy.simplify(expression) == 0:
        return False
    return UNDECIDED


def _variables(expression: sympy.Expr) -> list[sympy.Basic]:
    """The atoms a point must give values to: symbols, signals y(t), their derivatives,
    integrals (each integral is an independent value)."""
    integrals = sorted(expression.atoms(sympy.Integral), key=sympy.default_sort_key)
    placeholders = {i: sympy.Dummy() for i in integrals}
    bare = expression.xreplace(placeholders)
    derivatives = sorted(bare.atoms(sympy.Derivative), key=sympy.default_sort_key)
    bare = bare.xreplace({d: sympy.Dummy() for d in derivatives})
    functions = sorted(
        (f for f in bare.atoms(sympy.Function) if isinstance(f, sympy.core.function.AppliedUndef)),
        key=sympy.default_sort_key,
    )
    symbols = sorted(expression.free_symbols - {TIME}, key=sympy.default_sort_key)
    return [*integrals, *derivatives, *functions, *symbols, TIME]


def _evaluate(expression: sympy.Expr, point: dict) -> bool | None:
    """Whether the expression is nonzero at ``point`` (None: could not be evaluated).

    Rational arithmetic is exact; a value that is not rational (sin of a rational, say) is
    evaluated to 60 digits and counts as nonzero only when far above that precision.
    """
    value = expression.xreplace(point)  # outer atoms match first
    try:
        if value.has(sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
            return None
        if value.is_Rational:
            return value != 0
        number = sympy.N(value, 60)
        if not number.is_number or number.has(sympy.zoo, sympy.nan):
            return None
        magnitude = abs(complex(number))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return None
    return magnitude > 1e-40


def _seed(expression: sympy.Expr) -> int:
    """A seed from the expression's text, so the points (and the answer) are reproducible."""
    return int.from_bytes(hashlib.sha256(sympy.srepr(expression).encode()).digest()[:8], "big")


__all__ = [
    "UNDECIDED",
    "fault_element",
    "fault_signal",
    "faults_in",
    "sensitivities",
    "sensitivity",
    "without_faults",
]
