"""The operating region of the observer: a box and linear inequalities in the states.

A nonlinear term that is not globally Lipschitz (a Torricelli valve, ``sqrt|h1 - h3|``) can
still be Lipschitz over the states the plant visits. The model declares that set:

- ``observer.ranges``: ``name: [lo, hi]`` for states and inputs (a box);
- ``observer.region``: constraints ``"<expression> >= <expression>"`` (or ``<=``) over the
  states, the outputs (which are linear in the states) and the parameters, such as
  ``"h1 - h3 >= 0.01"``. Each must be linear in the states once the parameters have their
  values: the region is then a convex polyhedron, onto which the Euclidean projection is
  exact (a small quadratic programme solved by a finite active-set method,
  :func:`bgc.codegen.runtime.project_polyhedron`).

:func:`operating_region` resolves the constraints against the plant and returns a frozen
:class:`Region`, or the problems (every one, with its line). :meth:`Region.enclosure` gives
the interval enclosure that :func:`bgc.bondgraph.intervals.lipschitz_bound` and the residual
forms' Upsilon use: every subexpression that is affine in the states and inputs is enclosed
by its exact range over the region (a linear programme, whose bound is made rigorous from
its dual multipliers, Neumaier and Shcherbina 2004), and the rest by interval arithmetic.
So ``sqrt|h1 - h3|`` under ``h1 - h3 >= 0.01`` is bounded although no box would bound it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from .errors import Problem
from .expr import ExpressionError, parse_expression
from .intervals import INF, Interval
from .model import ObserverSpec

#: Containment tolerance of a sample, relative to the row's scale.
CONTAINMENT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Region:
    """A convex polyhedron of states (with a box of inputs): ``G x >= h`` row by row.

    ``lower``/``upper`` bound the states (``-inf``/``inf`` where no range is declared),
    ``input_lower``/``input_upper`` the inputs; ``normals``/``offsets`` hold the declared
    constraints ``normals[k] . x >= offsets[k]`` (as written in ``texts``).

    Examples
    --------
    >>> r = Region(("x1", "x2"), (), (0.0, 0.0), (1.0, 1.0), (), (), ((1.0, -1.0),), (0.1,),
    ...            ("x1 - x2 >= 0.1",))
    >>> r.contains([0.5, 0.2]), r.contains([0.2, 0.5])
    (True, False)
    >>> r.linear_range([1.0, -1.0])
    Interval(lo=0.1, hi=1.0)
    """

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    input_lower: tuple[float, ...]
    input_upper: tuple[float, ...]
    normals: tuple[tuple[float, ...], ...]
    offsets: tuple[float, ...]
    texts: tuple[str, ...]

    @property
    def restricts_states(self) -> bool:
        """Whether the region is smaller than all of state space (projection needed)."""
        return bool(self.normals) or any(map(math.isfinite, (*self.lower, *self.upper)))

    def rows(self) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """Every finite constraint on the states as ``G x >= h``: the box's bounds (in
        state order, lower then upper), then the declared constraints; with their texts."""
        n = len(self.states)
        G, h, names = [], [], []
        for i, name in enumerate(self.states):
            if math.isfinite(self.lower[i]):
                G.append(np.eye(n)[i])
                h.append(self.lower[i])
                names.append(f"{name} >= {self.lower[i]!r}")
            if math.isfinite(self.upper[i]):
                G.append(-np.eye(n)[i])
                h.append(-self.upper[i])
                names.append(f"{name} <= {self.upper[i]!r}")
        G += [np.array(a) for a in self.normals]
        h += list(self.offsets)
        names += list(self.texts)
        return (
            np.array(G, dtype=float).reshape(len(h), n) + 0.0,
            np.array(h, dtype=float),
            tuple(names),
        )

    def contains(self, x: Sequence[float], tolerance: float = CONTAINMENT_TOLERANCE) -> bool:
        """Whether ``x`` satisfies every row up to ``tolerance`` times the row's scale."""
        G, h, _ = self.rows()
        point = np.asarray(x, dtype=float)
        slack = G @ point - h
        scale = np.abs(h) + np.abs(G) @ np.abs(point) + 1e-300
        return bool(np.all(slack >= -tolerance * scale))

    def linear_range(
        self, coefficients: Sequence[float], input_coefficients: Sequence[float] = ()
    ) -> Interval:
        """A rigorous enclosure of ``c . x + d . u`` over the region.

        A linear programme (HiGHS) gives the multipliers ``y >= 0`` of the constraints;
        then ``c . x >= y . h + min over the box of (c - G' y) . x``, which holds for any
        ``y >= 0`` (so the solver's tolerances cannot make the bound unsound). A variable
        without a finite bound whose reduced coefficient is round-off is bounded through the
        programme's value instead, widened by 1e-7 of its scale. ``-inf``/``inf`` where the
        region does not bound the form.
        """
        c = np.asarray(coefficients, dtype=float)
        d = (
            np.asarray(input_coefficients, dtype=float)
            if len(input_coefficients)
            else np.zeros(len(self.inputs))
        )
        return Interval(-float(self._side(-c, -d)), float(self._side(c, d)))

    def _side(self, c: np.ndarray, d: np.ndarray) -> float:
        """An upper bound of ``max c . x + d . u`` over the region."""
        # the inputs range over their box independently of the states
        total = 0.0
        for dj, a, b in zip(d, self.input_lower, self.input_upper, strict=True):
            if dj > 0:
                total += dj * b
            elif dj < 0:
                total += dj * a
        if not np.any(c):
            return total
        return total + self._state_max(c)

    def _state_max(self, c: np.ndarray) -> float:
        from scipy.optimize import linprog

        n = len(self.states)
        lower = np.array(self.lower, dtype=float)
        upper = np.array(self.upper, dtype=float)
        normals = np.array(self.normals, dtype=float).reshape(len(self.offsets), n)
        offsets = np.array(self.offsets, dtype=float)
        bounds = [
            (None if not math.isfinite(a) else a, None if not math.isfinite(b) else b)
            for a, b in zip(lower, upper, strict=True)
        ]
        if not len(offsets):
            return _box_max(c, lower, upper)
        result = linprog(-c, A_ub=-normals, b_ub=-offsets, bounds=bounds, method="highs")
        if result.status == 3:  # unbounded
            return INF
        if result.status != 0:  # infeasible or failed: no finite bound to trust
            return INF
        y = np.maximum(-np.asarray(result.ineqlin.marginals, dtype=float), 0.0)
        # for max: c.x = (c + N' y).x - y.(N x) <= max_box (c + N' y).x - y.b
        reduced = c + normals.T @ y
        scale = float(np.abs(c).sum()) + 1e-300
        value = -float(result.fun)
        bound = -float(y @ offsets)
        fallback = False
        for j in range(n):
            r = reduced[j]
            if r == 0:
                continue
            end = upper[j] if r > 0 else lower[j]
            if math.isfinite(end):
                bound += r * end
            elif abs(r) <= 1e-9 * scale:
                fallback = True
            else:
                return INF
        if fallback:
            return max(bound, value + 1e-7 * (1.0 + abs(value)))
        return bound

    def enclosure(
        self, forms: Mapping[sympy.Symbol, sympy.Expr] | None = None
    ) -> Callable[[sympy.Expr], Interval | None]:
        """The hook of :func:`~bgc.bondgraph.intervals.bound` for this region.

        ``forms`` maps other symbols (the outputs of the residual forms) to affine
        expressions in the states and inputs. A subexpression that is affine in the states
        and inputs (after ``forms``) with at least one of them gets its exact range over the
        region (:meth:`linear_range`); other subexpressions return None (interval
        arithmetic goes on into their arguments).
        """
        states = {sympy.Symbol(s, real=True): i for i, s in enumerate(self.states)}
        inputs = {sympy.Symbol(u, real=True): i for i, u in enumerate(self.inputs)}
        forms = dict(forms or {})
        affine_forms = {s: _affine(e, states, inputs) for s, e in forms.items()}
        cache: dict[tuple, Interval] = {}

        def enclose(expression: sympy.Expr) -> Interval | None:
            if expression.is_Number:
                return None
            found = _affine(expression, states, inputs, affine_forms)
            if found is None:
                return None
            c, d, constant = found
            if not any(c) and not any(d):
                return None
            key = (tuple(c), tuple(d))
            if key not in cache:
                cache[key] = self.linear_range(c, d)
            lo, hi = cache[key].lo, cache[key].hi
            return Interval(lo + constant, hi + constant)

        return enclose

    def describe(self) -> list[str]:
        """The region in words: the box, then the declared constraints."""
        lines = []
        for name, lo, hi in zip(
            (*self.states, *self.inputs),
            (*self.lower, *self.input_lower),
            (*self.upper, *self.input_upper),
            strict=True,
        ):
            if math.isfinite(lo) or math.isfinite(hi):
                lines.append(f"{lo:g} <= {name} <= {hi:g}")
        lines += list(self.texts)
        return lines

    def measured_rows(
        self, C: np.ndarray, tolerance: float = 1e-10
    ) -> tuple[tuple[int, tuple[float, ...]], ...]:
        """Rows of :meth:`rows` that the outputs decide: ``g = w' C`` exactly (to round-off),
        as (row, w); ``w . (y - D u) >= h`` then checks the measured state."""
        G, _, _ = self.rows()
        found = []
        for k, g in enumerate(G):
            w, *_ = np.linalg.lstsq(C.T, g, rcond=None)
            if np.abs(C.T @ w - g).max(initial=0.0) <= tolerance * (1.0 + np.abs(g).max()):
                found.append((k, tuple(float(v) for v in w)))
        return tuple(found)


def _box_max(c: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    total = 0.0
    for cj, a, b in zip(c, lower, upper, strict=True):
        if cj == 0:
            continue
        end = b if cj > 0 else a
        if not math.isfinite(end):
            return INF
        total += cj * end
    return total


def _affine(
    expression: sympy.Expr,
    states: Mapping[sympy.Symbol, int],
    inputs: Mapping[sympy.Symbol, int],
    forms: Mapping[sympy.Symbol, tuple | None] | None = None,
) -> tuple[list[float], list[float], float] | None:
    """``(c, d, constant)`` with ``expression = c . x + d . u + constant``, or None when it
    is not affine in the states and inputs with numeric coefficients."""
    n, m = len(states), len(inputs)
    if expression.is_Number:
        return [0.0] * n, [0.0] * m, float(expression)
    if expression in states:
        c = [0.0] * n
        c[states[expression]] = 1.0
        return c, [0.0] * m, 0.0
    if expression in inputs:
        d = [0.0] * m
        d[inputs[expression]] = 1.0
        return [0.0] * n, d, 0.0
    if forms is not None and expression in forms:
        return forms[expression]
    if expression.is_Add:
        c, d, constant = [0.0] * n, [0.0] * m, 0.0
        for argument in expression.args:
            part = _affine(argument, states, inputs, forms)
            if part is None:
                return None
            c = [a + b for a, b in zip(c, part[0], strict=True)]
            d = [a + b for a, b in zip(d, part[1], strict=True)]
            constant += part[2]
        return c, d, constant
    if expression.is_Mul:
        numbers = [a for a in expression.args if a.is_Number]
        rest = [a for a in expression.args if not a.is_Number]
        if len(rest) != 1:
            return None
        part = _affine(rest[0], states, inputs, forms)
        if part is None:
            return None
        k = float(sympy.Mul(*numbers))
        return [k * v for v in part[0]], [k * v for v in part[1]], k * part[2]
    return None


def operating_region(
    plant_states: Sequence[sympy.Symbol],
    plant_inputs: Sequence[sympy.Symbol],
    outputs: Mapping[str, sympy.Expr],
    spec: ObserverSpec | None,
    values: Mapping[sympy.Symbol, float],
    file: str,
) -> tuple[Region | None, list[Problem]]:
    """The region declared by ``observer.ranges`` and ``observer.region``, or its problems.

    Parameters
    ----------
    plant_states, plant_inputs : sequences of sympy.Symbol
        The compiled states and plant inputs.
    outputs : mapping of str to sympy.Expr
        The outputs by name, as expressions of the states (and inputs).
    spec : ObserverSpec or None
    values : mapping of sympy.Symbol to float
        The parameters' values.
    file : str
        The model file, for the problems.

    Returns
    -------
    region : Region or None
        None when nothing is declared or when there are problems.
    problems : list of Problem
        Every constraint that is not linear in the states, names an input or an unknown
        name, and an empty region; each with its line.
    """
    problems: list[Problem] = []
    if spec is None or (not spec.ranges and not spec.region):
        return None, problems
    states = [str(s) for s in plant_states]
    inputs = [str(u) for u in plant_inputs]
    lower = [spec.ranges.get(s, (-INF, INF))[0] for s in states]
    upper = [spec.ranges.get(s, (-INF, INF))[1] for s in states]
    input_lower = [spec.ranges.get(u, (-INF, INF))[0] for u in inputs]
    input_upper = [spec.ranges.get(u, (-INF, INF))[1] for u in inputs]
    state_index = {s: i for i, s in enumerate(plant_states)}
    input_index = {u: i for i, u in enumerate(plant_inputs)}
    placeholders = {name: sympy.Symbol(f"__output_{name}", real=True) for name in outputs}
    names: dict[str, sympy.Symbol] = {}
    names.update({str(p): p for p in values})
    names.update({name: placeholders[name] for name in outputs})
    names.update({str(u): u for u in plant_inputs})
    names.update({str(s): s for s in plant_states})
    numbers = {p: sympy.Float(v) for p, v in values.items()}
    expansion = {
        placeholders[name]: sympy.sympify(e).xreplace(numbers) for name, e in outputs.items()
    }
    normals, offsets, texts = [], [], []
    for inequality in spec.region:
        where = f"observer.region[{inequality.index}]"

        def add(message: str, where: str = where, line: int | None = inequality.line) -> None:
            problems.append(Problem(file, line, where, message))

        try:
            left = parse_expression(inequality.left, names)
            right = parse_expression(inequality.right, names)
        except ExpressionError as exc:
            add(
                f"{exc} (known names: the states {', '.join(states)}, the outputs "
                f"{', '.join(outputs)} and the parameters)"
            )
            continue
        difference = (left - right) if inequality.sense == ">=" else (right - left)
        difference = sympy.expand(difference.xreplace(numbers).xreplace(expansion))
        used_inputs = sorted(str(u) for u in difference.free_symbols if u in input_index)
        if used_inputs:
            add(
                f"the region constrains the states only, but {inequality.text!r} reads the "
                f"input{'s' if len(used_inputs) > 1 else ''} {', '.join(used_inputs)} "
                f"(directly or through an output with feedthrough); give inputs a box in "
                f"observer.ranges"
            )
            continue
        found = _affine(difference, state_index, {})
        if found is None:
            add(
                f"expected a constraint linear in the states, found {inequality.text!r} "
                f"(= {difference} >= 0); bgc projects onto and bounds over a polyhedron only"
            )
            continue
        c, _, constant = found
        if not any(c):
            if constant < 0:
                add(f"{inequality.text!r} holds for no state (it reads no state and is false)")
            else:
                add(f"{inequality.text!r} reads no state: it constrains nothing")
            continue
        normals.append(tuple(c))
        offsets.append(-constant)
        texts.append(inequality.text)
    if problems:
        return None, problems
    region = Region(
        tuple(states),
        tuple(inputs),
        tuple(lower),
        tuple(upper),
        tuple(input_lower),
        tuple(input_upper),
        tuple(normals),
        tuple(offsets),
        tuple(texts),
    )
    if normals and not _feasible(region):
        line = spec.lines.get("region") or spec.line
        problems.append(
            Problem(
                file,
                line,
                "observer.region",
                "the region is empty: no state satisfies " + " and ".join(region.describe()),
            )
        )
        return None, problems
    return region, problems


def _feasible(region: Region) -> bool:
    from scipy.optimize import linprog

    n = len(region.states)
    normals = np.array(region.normals, dtype=float).reshape(len(region.offsets), n)
    bounds = [
        (None if not math.isfinite(a) else a, None if not math.isfinite(b) else b)
        for a, b in zip(region.lower, region.upper, strict=True)
    ]
    result = linprog(
        np.zeros(n), A_ub=-normals, b_ub=-np.array(region.offsets), bounds=bounds, method="highs"
    )
    return bool(result.status == 0)
