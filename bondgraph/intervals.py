"""Interval bounds of sympy expressions, for Lipschitz constants.

:func:`bound` encloses the range of an expression when each free symbol ranges
over an interval (unbounded by default). The enclosure is conservative: it may
be wider than the true range, never narrower. It is used to bound Jacobians of
nonlinear terms, whose 2-norm bound is then a Lipschitz constant.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import sympy

INF = math.inf


@dataclass(frozen=True)
class Interval:
    """A closed interval ``[lo, hi]``; either end may be infinite."""

    lo: float
    hi: float

    @property
    def magnitude(self) -> float:
        """``max |x|`` over the interval."""
        return max(abs(self.lo), abs(self.hi))

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.lo) and math.isfinite(self.hi)

    def __add__(self, other: Interval) -> Interval:
        return Interval(self.lo + other.lo, self.hi + other.hi)

    def __mul__(self, other: Interval) -> Interval:
        if (self.lo == self.hi == 0) or (other.lo == other.hi == 0):
            return Interval(0.0, 0.0)
        products = [_mul(a, b) for a in (self.lo, self.hi) for b in (other.lo, other.hi)]
        return Interval(min(products), max(products))

    def contains(self, x: float) -> bool:
        return self.lo <= x <= self.hi


EVERYTHING = Interval(-INF, INF)


def _mul(a: float, b: float) -> float:
    if a == 0 or b == 0:
        return 0.0
    return a * b


def _monotone(f: Callable[[float], float]):
    def apply(x: Interval) -> Interval:
        return Interval(f(x.lo), f(x.hi))

    return apply


def _periodic(f: Callable[[float], float], peaks: float):
    """sin (peaks at pi/2) or cos (peaks at 0): exact range over a finite interval."""

    def apply(x: Interval) -> Interval:
        if not x.bounded or x.hi - x.lo >= 2 * math.pi:
            return Interval(-1.0, 1.0)
        values = [f(x.lo), f(x.hi)]
        k = math.ceil((x.lo - peaks) / math.pi)
        while peaks + k * math.pi <= x.hi:
            values.append(1.0 if k % 2 == 0 else -1.0)
            k += 1
        return Interval(min(values), max(values))

    return apply


def _safe(f: Callable[[float], float], at_inf: float, at_minus_inf: float):
    def g(v: float) -> float:
        if v == INF:
            return at_inf
        if v == -INF:
            return at_minus_inf
        return f(v)

    return g


def _log(x: Interval) -> Interval:
    if x.hi <= 0:
        return Interval(-INF, INF)  # undefined for real arguments: no bound
    lo = -INF if x.lo <= 0 else math.log(x.lo)
    return Interval(lo, INF if x.hi == INF else math.log(x.hi))


def _abs(x: Interval) -> Interval:
    if x.lo >= 0:
        return x
    if x.hi <= 0:
        return Interval(-x.hi, -x.lo)
    return Interval(0.0, x.magnitude)


def _sign(x: Interval) -> Interval:
    return Interval(
        -1.0 if x.lo < 0 else (0.0 if x.lo == 0 else 1.0),
        1.0 if x.hi > 0 else (0.0 if x.hi == 0 else -1.0),
    )


def _dirac(x: Interval) -> Interval:
    """DiracDelta (from differentiating sign or abs): 0 away from 0, unbounded at 0."""
    return Interval(0.0, 0.0) if not x.contains(0.0) else EVERYTHING


def _heaviside(x: Interval) -> Interval:
    return Interval(0.0 if x.lo <= 0 else 1.0, 1.0 if x.hi >= 0 else 0.0)


def _reciprocal(x: Interval) -> Interval:
    if x.contains(0.0):
        return EVERYTHING
    return Interval(1 / x.hi if x.hi != INF else 0.0, 1 / x.lo if x.lo != -INF else 0.0)


def _exp(v: float) -> float:
    try:
        return math.exp(v)
    except OverflowError:
        return INF


_FUNCTIONS: Mapping[type, Callable[[Interval], Interval]] = {
    sympy.sin: _periodic(math.sin, math.pi / 2),
    sympy.cos: _periodic(math.cos, 0.0),
    sympy.tanh: _monotone(_safe(math.tanh, 1.0, -1.0)),
    sympy.atan: _monotone(_safe(math.atan, math.pi / 2, -math.pi / 2)),
    sympy.exp: _monotone(_safe(_exp, INF, 0.0)),
    sympy.log: _log,
    sympy.Abs: _abs,
    sympy.sign: _sign,
    sympy.DiracDelta: _dirac,
    sympy.Heaviside: _heaviside,
}

#: A hook of :func:`bound`: an enclosure of a subexpression, or None to go on into it.
Enclosure = Callable[[sympy.Expr], "Interval | None"]


def _power(base: Interval, exponent: sympy.Expr) -> Interval:
    if exponent.is_Integer:
        n = int(exponent)
        if n == 0:
            return Interval(1.0, 1.0)
        if n < 0:
            return _power(_reciprocal(base), sympy.Integer(-n))
        if n % 2 == 1:
            return Interval(_pow(base.lo, n), _pow(base.hi, n))
        magnitude = _abs(base)
        return Interval(_pow(magnitude.lo, n), _pow(magnitude.hi, n))
    if exponent.is_Rational and exponent > 0:
        if base.lo < 0:
            base = Interval(0.0, max(base.hi, 0.0))
        e = float(exponent)
        return Interval(base.lo**e, INF if base.hi == INF else base.hi**e)
    if exponent.is_Rational and exponent < 0:  # 1/sqrt(x): the reciprocal of the power
        return _reciprocal(_power(base, -exponent))
    return EVERYTHING


def _pow(v: float, n: int) -> float:
    try:
        return v**n
    except OverflowError:
        return INF if v > 0 or n % 2 == 0 else -INF


def bound(
    expression: sympy.Expr,
    ranges: Mapping[sympy.Symbol, Interval],
    enclose: Enclosure | None = None,
) -> Interval:
    """Enclose the range of ``expression`` over the given symbol ranges.

    Symbols not in ``ranges`` are unbounded. Unknown functions give an unbounded result.
    ``enclose``, when given, is asked first at every subexpression (an operating region's
    exact range of an affine form, :meth:`bgc.bondgraph.region.Region.enclosure`); None
    from it means: enclose the subexpression from its arguments.

    Examples
    --------
    >>> x = sympy.Symbol("x")
    >>> bound(-0.3087 * sympy.cos(x), {})
    Interval(lo=-0.3087, hi=0.3087)
    >>> bound(3 * x**2, {}).bounded
    False
    """
    if enclose is not None:
        found = enclose(expression)
        if found is not None:
            return found
    if expression.is_Number:
        value = float(expression)
        return Interval(value, value)
    if expression is sympy.pi or expression is sympy.E:
        value = float(expression)
        return Interval(value, value)
    if expression.is_Symbol:
        return ranges.get(expression, EVERYTHING)
    if expression.is_Add:
        total = Interval(0.0, 0.0)
        for arg in expression.args:
            total = total + bound(arg, ranges, enclose)
        return total
    if expression.is_Mul:
        product = Interval(1.0, 1.0)
        for arg in expression.args:
            product = product * bound(arg, ranges, enclose)
        return product
    if expression.is_Pow:
        base, exponent = expression.args
        if exponent.is_Number:
            return _power(bound(base, ranges, enclose), exponent)
        return EVERYTHING
    function = _FUNCTIONS.get(type(expression))
    if function is not None and len(expression.args) == 1:
        return function(bound(expression.args[0], ranges, enclose))
    return EVERYTHING


@dataclass(frozen=True)
class LipschitzBound:
    """A Lipschitz bound (2-norm) of a vector function in some variables.

    ``entries`` holds the nonzero Jacobian entry bounds as (row, variable index,
    sup |entry|). ``bound`` is ``inf`` when some entry is unbounded; ``unbounded``
    then names those entries as (row, variable name). ``local``: the bound holds over the
    operating region only (see :mod:`bgc.bondgraph.region`), not over all states.
    """

    bound: float
    entries: tuple[tuple[int, int, float], ...]
    unbounded: tuple[tuple[int, str], ...]
    local: bool = False

    @property
    def globally_lipschitz(self) -> bool:
        return math.isfinite(self.bound)


def lipschitz_bound(
    functions: list[sympy.Expr],
    variables: list[sympy.Symbol],
    values: Mapping[sympy.Symbol, float],
    enclose: Enclosure | None = None,
) -> LipschitzBound:
    """2-norm Lipschitz bound of ``functions`` in ``variables`` from Jacobian intervals.

    Every Jacobian entry is enclosed by :func:`bound` with the parameters at their
    values and every other symbol unbounded; the
    spectral norm of the matrix of entry magnitudes bounds the Jacobian's 2-norm.
    Only the entries of variables that a function reads are formed, so the cost
    follows the nonlinear terms, not the size of the system. ``enclose`` is passed to
    :func:`bound` (an operating region: the bound then holds over that region only).

    Examples
    --------
    >>> x1, x2, a = sympy.symbols("x1 x2 a")
    >>> lipschitz_bound([0, -a * sympy.sin(x2)], [x1, x2], {a: 0.3087}).bound
    0.3087
    """
    position = {v: j for j, v in enumerate(variables)}
    entries = []
    unbounded = []
    for i, f in enumerate(functions):
        f = sympy.sympify(f)
        if f == 0:
            continue
        # each function looks up its own symbols: the cost does not grow with the number of
        # parameters or of variables
        f = f.xreplace({s: sympy.Float(values[s]) for s in f.free_symbols if s in values})
        for v in sorted((s for s in f.free_symbols if s in position), key=position.__getitem__):
            entry = sympy.diff(f, v)
            if entry == 0:
                continue
            magnitude = bound(entry, {}, enclose).magnitude
            if not math.isfinite(magnitude):
                unbounded.append((i, v.name))
            entries.append((i, position[v], magnitude))
    if unbounded:
        total = INF
    elif not entries:
        total = 0.0
    else:
        rows = {i: r for r, i in enumerate(sorted({i for i, _, _ in entries}))}
        cols = {j: c for c, j in enumerate(sorted({j for _, j, _ in entries}))}
        matrix = np.zeros((len(rows), len(cols)))
        for i, j, m in entries:
            matrix[rows[i], cols[j]] = m
        total = float(np.linalg.norm(matrix, 2))
    return LipschitzBound(total, tuple(entries), tuple(unbounded), enclose is not None)
