"""Adaptive thresholds of the ARRs from the parameters' declared uncertainty.

An ARR ``r(y, u, theta)`` is computed with the nominal parameters ``theta0``; the plant has
some ``theta`` in the declared box ``[lo_i, hi_i]`` (``uncertainty`` of a parameter, which
the loader checks contains ``theta0_i``). :func:`adaptive_thresholds` derives, per ARR, an
expression ``a(t)`` in the measured signals with ``a(t) >= |r(theta) - r(theta0)|`` for every
``theta`` in the box, evaluated from the samples like the ARR itself:

- **exact**, when ``r`` is affine in the uncertain parameters:
  ``r(theta) = r(theta0) + sum_i c_i (theta_i - theta0_i)`` with ``c_i = dr/dtheta_i``
  free of them; with the box's centre ``thetac_i`` and half-width ``w_i``,
  ``a = |sum_i c_i (thetac_i - theta0_i)| + sum_i |c_i| w_i``, attained at a vertex of the
  box (the supremum, not a bound of it);
- **interval**, otherwise, when ``r`` separates into ``sum_k h_k(theta) g_k(y, u)`` (parameter
  factors times signal factors): ``a = sum_k M_k |g_k|`` with ``M_k`` an interval-arithmetic
  enclosure (:func:`~bgc.bondgraph.intervals.bound`) of ``sup |h_k(theta) - h_k(theta0)|``
  over the box, guaranteed (possibly not tight);
- **none**, when a parameter and a signal meet inside a function (``sin(theta y)``): no
  guaranteed bound is derived, and none is pretended (the reason is given).

Each threshold also carries the ARR's sensitivities ``dr/dy_j^(k)`` to the measured outputs and
their derivatives, from which the code-generation IR builds the declared noise margin
``m(t)`` (``detection.noise_k``, ``detection.sigma_y``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import sympy
from sympy.core.function import AppliedUndef

from .arr import ARR
from .intervals import Interval, bound
from .model import TIME, Model

#: Relative widening of interval bounds, covering the round-off of their float arithmetic.
ROUNDING = 1e-12


@dataclass(frozen=True)
class UncertainParameter:
    """A parameter an ARR reads, with its declared value and box."""

    name: str
    value: float
    lo: float
    hi: float

    @property
    def centre(self) -> float:
        return (self.lo + self.hi) / 2

    @property
    def half_width(self) -> float:
        return (self.hi - self.lo) / 2


@dataclass(frozen=True)
class IntervalTerm:
    """One term ``h(theta) g(y, u)`` of the interval route, and ``M >= sup |h - h(theta0)|``."""

    factor: sympy.Expr
    signal: sympy.Expr
    bound: float


@dataclass(frozen=True)
class AdaptiveThreshold:
    """The adaptive threshold ``a(t)`` of one ARR.

    Attributes
    ----------
    detector : str
        The ARR's detector.
    method : {"exact", "interval", "none"}
        How ``a`` bounds the deviation (see the module's description); ``exact`` also when
        the ARR reads no uncertain parameter (``a = 0``).
    parameters : tuple of UncertainParameter
        The uncertain parameters the ARR reads.
    coefficients : tuple of sympy.Expr
        Exact route: ``c_i = dr/dtheta_i`` per parameter (empty otherwise).
    terms : tuple of IntervalTerm
        Interval route: the separated terms.
    threshold : sympy.Expr or None
        ``a(t)`` in the ARR's signals and its exactly known parameters; None for ``none``.
    sensitivities : tuple of (str, int, sympy.Expr)
        ``(output, order, dr/dy^(order))`` for each measured output's sample or derivative
        the ARR reads (parameters symbolic); empty without a declared noise margin.
    reason : str
        Why there is no bound (``none``), else empty.
    """

    detector: str
    method: str
    parameters: tuple[UncertainParameter, ...]
    coefficients: tuple[sympy.Expr, ...]
    terms: tuple[IntervalTerm, ...]
    threshold: sympy.Expr | None
    sensitivities: tuple[tuple[str, int, sympy.Expr], ...]
    reason: str = ""


def adaptive_thresholds(
    model: Model, arrs: Sequence[ARR], outputs: Sequence[str]
) -> tuple[AdaptiveThreshold, ...]:
    """The adaptive threshold of every ARR (see the module's description).

    Parameters
    ----------
    model : Model
        For the parameters' values and declared uncertainty.
    arrs : sequence of ARR
    outputs : sequence of str
        The measured outputs (signal names): the noisy samples of the noise margin (whose
        sensitivities are derived when the model declares ``detection.noise_k`` and a
        ``sigma_y``).

    Examples
    --------
    >>> from bgc.bondgraph.loader import load_model_text
    >>> m = load_model_text('''
    ... bgc: 1
    ... name: rc
    ... parameters: {R: {value: 1000, uncertainty: [900, 1200]}, C: 1.0e-6}
    ... inputs: [i]
    ... elements:
    ...   src: {type: Sf, flow: i}
    ...   n: {type: "0"}
    ...   c: {type: C, capacitance: C}
    ...   r: {type: R, resistance: R}
    ...   v: {type: De, measures: effort, signal: y}
    ... bonds: [src -> n, n -> c, n -> r, n -> v]
    ... ''')
    >>> from bgc.bondgraph.arr import derive_arrs
    >>> (a,) = adaptive_thresholds(m, derive_arrs(m).arrs, ["v"])
    >>> a.method, [p.name for p in a.parameters], a.threshold
    ('interval', ['R'], 0.000166666666666833*Abs(v(t)))
    """
    uncertain = {
        model.symbols[p.name]: UncertainParameter(p.name, p.value, *p.uncertainty)
        for p in model.parameters
        if p.uncertainty is not None and p.uncertainty[0] < p.uncertainty[1]
    }
    # the sensitivities only for a declared noise margin (a large model pays nothing)
    detection = model.sections.detection
    noisy = detection is not None and detection.noise_k > 0 and any(detection.sigma_y.values())
    measured = tuple(outputs) if noisy else ()
    return tuple(_threshold(model, a, uncertain, measured) for a in arrs)


def _threshold(
    model: Model,
    arr: ARR,
    uncertain: Mapping[sympy.Symbol, UncertainParameter],
    outputs: tuple[str, ...],
) -> AdaptiveThreshold:
    r = arr.expression
    read = sorted((s for s in r.free_symbols if s in uncertain), key=lambda s: s.name)
    parameters = tuple(uncertain[s] for s in read)
    sensitivities = _sensitivities(r, outputs)
    affine = all(
        sympy.expand(sympy.diff(r, a, b)) == 0 for i, a in enumerate(read) for b in read[i:]
    )
    if affine:
        coefficients = tuple(sympy.diff(r, s) for s in read)
        offset = sum(
            (
                c * sympy.Float(p.centre - p.value)
                for c, p in zip(coefficients, parameters, strict=True)
            ),
            sympy.S.Zero,
        )
        spread = sum(
            (
                sympy.Abs(c) * sympy.Float(p.half_width)
                for c, p in zip(coefficients, parameters, strict=True)
            ),
            sympy.S.Zero,
        )
        return AdaptiveThreshold(
            arr.detector,
            "exact",
            parameters,
            coefficients,
            (),
            sympy.Abs(offset) + spread,
            sensitivities,
        )
    terms, reason = _separated(model, r, read, uncertain)
    if terms is None:
        return AdaptiveThreshold(
            arr.detector, "none", parameters, (), (), None, sensitivities, reason
        )
    threshold = sum(
        (sympy.Float(term.bound) * sympy.Abs(term.signal) for term in terms), sympy.S.Zero
    )
    return AdaptiveThreshold(
        arr.detector, "interval", parameters, (), terms, threshold, sensitivities
    )


def _separated(
    model: Model,
    r: sympy.Expr,
    read: Sequence[sympy.Symbol],
    uncertain: Mapping[sympy.Symbol, UncertainParameter],
) -> tuple[tuple[IntervalTerm, ...] | None, str]:
    """``r`` as ``sum_k h_k(theta) g_k(y, u)`` over the terms that read an uncertain
    parameter, each with its bound; (None, reason) when a term does not separate."""
    signals = [*r.atoms(AppliedUndef), TIME]
    groups: dict[sympy.Expr, sympy.Expr] = {}
    for term in sympy.Add.make_args(sympy.expand(r, deep=False)):
        factor, signal = term.as_independent(*signals, as_Add=False)
        if any(s in signal.free_symbols for s in read):
            return None, (
                f"the term {term} mixes uncertain parameters with the signals inside a "
                "function: no guaranteed bound"
            )
        if not any(s in factor.free_symbols for s in read):
            continue  # the same in r(theta) and r(theta0)
        number, rest = factor.as_coeff_Mul()
        groups[rest] = groups.get(rest, sympy.S.Zero) + number * signal
    box = {s: Interval(uncertain[s].lo, uncertain[s].hi) for s in read}
    values = {
        model.symbols[p.name]: p.value for p in model.parameters if model.symbols[p.name] not in box
    }
    nominal = {s: uncertain[s].value for s in read}
    terms = []
    for factor in sorted(groups, key=sympy.default_sort_key):
        h = factor.xreplace({s: sympy.Float(v) for s, v in values.items()})
        enclosure = bound(h, box)
        centre = float(h.xreplace({s: sympy.Float(v) for s, v in nominal.items()}))
        M = max(enclosure.hi - centre, centre - enclosure.lo) * (1 + ROUNDING)
        if not math.isfinite(M):
            return None, f"the factor {factor} is unbounded over the box: no guaranteed bound"
        terms.append(IntervalTerm(factor, sympy.expand(groups[factor]), M))
    return tuple(terms), ""


def _sensitivities(
    r: sympy.Expr, outputs: tuple[str, ...]
) -> tuple[tuple[str, int, sympy.Expr], ...]:
    """dr/dy^(k) for each measured output's sample and derivative that r reads."""
    found: dict[tuple[str, int], sympy.Expr] = {}
    for d in r.atoms(sympy.Derivative):
        if isinstance(d.expr, AppliedUndef) and d.expr.func.__name__ in outputs:
            found[d.expr.func.__name__, int(d.derivative_count)] = d
    for f in r.atoms(AppliedUndef):
        if f.func.__name__ in outputs and f.args == (TIME,):
            found.setdefault((f.func.__name__, 0), f)
    # every atom at once: xreplace matches a derivative before the sample inside it
    dummies = {key: sympy.Dummy(f"{key[0]}_{key[1]}") for key in found}
    flat = r.xreplace({found[key]: dummy for key, dummy in dummies.items()})
    back = {dummy: found[key] for key, dummy in dummies.items()}
    result = []
    for key in sorted(found):
        derivative = sympy.diff(flat, dummies[key]).xreplace(back)
        if derivative != 0:
            result.append((*key, derivative))
    return tuple(result)
