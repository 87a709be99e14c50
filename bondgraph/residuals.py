"""Residual forms of the ARRs: (8), Upsilon and M3n (19), EARRs (16)/(18), IEARRs (43)-(47).

Each ARR that is linear, with parameter-only coefficients, in the outputs, the
inputs and their derivatives, plus a nonlinear part in outputs and inputs only,
is written as ``sum_k M[k] y^(k) + sum_k N[k] u^(k) + Psi(y, u)``. ``M[k]``
multiplies the k-th derivative (``M[0]`` is the paper's M3, ``M[2]`` its M1).

The integral forms are derived by the paper's procedure, symbolically: the EARR's
Laplace transform (with its initial conditions) is differentiated n times in s,
multiplied by s^-n and transformed back, term by term (``s^-p`` is p-fold
integration, ``d^m/ds^m`` is multiplication by ``(-t)^m``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from .arr import ARRSet, signal
from .errors import NotLipschitzError
from .intervals import Enclosure, bound
from .model import TIME

#: The local time of a window, 0 at its start, and the window length.
SIGMA = sympy.Symbol("sigma_window", real=True)
WINDOW = sympy.Symbol("T_window", positive=True)
#: The integration variable of integral forms.
TAU = sympy.Symbol("tau_integration", real=True)

UPSILON_MODES = ("per-output", "uniform", "gamma")


@dataclass(frozen=True)
class ResidualForm:
    """The ARRs of form (8), as matrices; rows are ARRs (by detector), columns outputs/inputs.

    ``order`` is the highest derivative of y in any row; ``row_orders`` per row.
    ``not_of_form`` maps detectors whose ARR is not of form (8) to the term that is not.
    ``known`` holds, per row, the terms that are known functions of time alone (a source
    such as ``sin(t)``): (8) plus ``k(t)``; like ``N u``, they cancel in the EARRs.
    """

    rows: tuple[str, ...]
    outputs: tuple[sympy.Expr, ...]
    inputs: tuple[sympy.Expr, ...]
    M: tuple[sympy.Matrix, ...]
    N: tuple[sympy.Matrix, ...]
    Psi: tuple[sympy.Expr, ...]
    row_orders: tuple[int, ...]
    not_of_form: Mapping[str, str]
    known: tuple[sympy.Expr, ...] = ()

    @property
    def order(self) -> int:
        return len(self.M) - 1


@dataclass(frozen=True)
class Upsilon:
    """The Lipschitz weights of Psi in y, as a matrix over (ARR row, output).

    ``mode``: ``"per-output"`` (default): entry (i, j) bounds |dPsi_i/dy_j| over all y
    and u (interval bounds), so row i's surrogate ``sum_j Upsilon[i, j] e_j`` uses each
    output's own bound; ``"uniform"``: (19)'s Upsilon·I, one bound (the 2-norm of the
    whole Jacobian bound) on the row's own output, for every row; ``"gamma"``: a given
    value (such as the observer's gamma) in place of every nonzero per-output entry: the
    paper's (64).
    """

    mode: str
    matrix: sympy.MatrixBase
    numeric: tuple[tuple[float, ...], ...]
    gamma: float | None = None


def _derivative_atom(
    term_factor: sympy.Expr, functions: Mapping[sympy.Expr, int]
) -> tuple[int, int] | None:
    """(function index, derivative order) if the factor is f(t) or a derivative of it."""
    if term_factor in functions:
        return functions[term_factor], 0
    if isinstance(term_factor, sympy.Derivative) and term_factor.expr in functions:
        return functions[term_factor.expr], int(term_factor.derivative_count)
    return None


def residual_form(arrs: ARRSet) -> ResidualForm:
    """Decompose every ARR as (8), generalised to any order.

    Parameters
    ----------
    arrs : ARRSet

    Returns
    -------
    ResidualForm
        Rows for the ARRs that are of the form; the others are in ``not_of_form``.
    """
    outputs = {y: j for j, y in enumerate(arrs.outputs)}
    inputs = {u: j for j, u in enumerate(arrs.inputs)}
    signals = {*outputs, *inputs}
    rows: list[str] = []
    m_terms: list[dict[tuple[int, int], sympy.Expr]] = []
    n_terms: list[dict[tuple[int, int], sympy.Expr]] = []
    psi: list[sympy.Expr] = []
    known: list[sympy.Expr] = []
    not_of_form: dict[str, str] = {}
    for arr in arrs.arrs:
        m_row: dict[tuple[int, int], sympy.Expr] = {}
        n_row: dict[tuple[int, int], sympy.Expr] = {}
        rest = []
        of_time = []
        problem = None
        for term in sympy.Add.make_args(arr.expression):
            factors = sympy.Mul.make_args(term)
            dependent = [f for f in factors if f.has(TIME)]
            coefficient = sympy.Mul(*(f for f in factors if not f.has(TIME)))
            atom = _derivative_atom(sympy.Mul(*dependent), outputs) if dependent else None
            if atom is not None:
                m_row[atom[1], atom[0]] = m_row.get((atom[1], atom[0]), 0) + coefficient
                continue
            atom = _derivative_atom(sympy.Mul(*dependent), inputs) if dependent else None
            if atom is not None:
                n_row[atom[1], atom[0]] = n_row.get((atom[1], atom[0]), 0) + coefficient
                continue
            if term.has(sympy.Derivative) or term.has(sympy.Integral):
                problem = (
                    f"the term {term} is not linear with constant coefficients in a derivative"
                    if term.has(sympy.Derivative)
                    else f"the term {term} keeps an integral"
                )
                break
            if term.has(TIME) and not any(term.has(s) for s in signals):
                of_time.append(term)  # a known function of time: cancels in the EARR
                continue
            rest.append(term)
        if problem is not None:
            not_of_form[arr.detector] = problem
            continue
        rows.append(arr.detector)
        m_terms.append(m_row)
        n_terms.append(n_row)
        psi.append(sympy.Add(*rest))
        known.append(sympy.Add(*of_time))
    order = max((k for row in m_terms for k, _ in row), default=0)
    input_order = max((k for row in n_terms for k, _ in row), default=0)

    def matrices(terms, width, count):
        out = []
        for k in range(count + 1):
            matrix = sympy.SparseMatrix(len(rows), width, {})
            for i, row in enumerate(terms):
                for (order_k, j), value in row.items():
                    if order_k == k:
                        matrix[i, j] = value
            out.append(matrix)
        return tuple(out)

    return ResidualForm(
        rows=tuple(rows),
        outputs=arrs.outputs,
        inputs=arrs.inputs,
        M=matrices(m_terms, len(outputs), order),
        N=matrices(n_terms, len(inputs), input_order),
        Psi=tuple(psi),
        row_orders=tuple(max((k for k, _ in row), default=0) for row in m_terms),
        not_of_form=not_of_form,
        known=tuple(known),
    )


def _as_symbols(
    expression: sympy.Expr, functions: Sequence[sympy.Expr]
) -> tuple[sympy.Expr, list[sympy.Symbol]]:
    symbols = [sympy.Symbol(f.func.__name__, real=True) for f in functions]
    return expression.xreplace(dict(zip(functions, symbols, strict=True))), symbols


def upsilon(
    form: ResidualForm,
    values: Mapping[sympy.Symbol, float],
    mode: str = "per-output",
    gamma: float | None = None,
    enclose: Enclosure | None = None,
) -> Upsilon:
    """The Lipschitz weights of Psi in y (see :class:`Upsilon`).

    Each Jacobian entry dPsi_i/dy_j is split into a parameter-only factor c and the
    rest g; the entry is bounded by |c|·sup|g| (interval bound over all y and u, the
    parameters at their values), which keeps the weights symbolic in the parameters.
    With ``enclose`` (an operating region's, over the outputs and inputs as symbols named
    like them) the sup is over the region's outputs and inputs only: the weights then hold
    while y and y - e stay in the image of the region.

    Raises
    ------
    ValueError
        For an unknown mode, or a gamma that is missing or not a positive finite number.
    NotLipschitzError
        If Psi is not globally Lipschitz in y.
    """
    if mode not in UPSILON_MODES:
        raise ValueError(f"upsilon mode must be one of {', '.join(UPSILON_MODES)}, found {mode!r}")
    if mode == "gamma" and (gamma is None or not math.isfinite(gamma) or gamma <= 0):
        raise ValueError(f"upsilon mode 'gamma' needs a positive finite gamma, found {gamma}")
    numbers = {s: sympy.Float(v) for s, v in values.items()}
    rows, width = len(form.rows), len(form.outputs)
    bounds = sympy.SparseMatrix(rows, width, {})
    magnitudes = [[0.0] * width for _ in range(rows)]
    for i, psi in enumerate(form.Psi):
        expression, ys = _as_symbols(psi, form.outputs)
        expression, _ = _as_symbols(expression, form.inputs)
        for j, y in enumerate(ys):
            entry = sympy.diff(expression, y)
            if entry == 0:
                continue
            factors = sympy.Mul.make_args(entry)
            coefficient = sympy.Mul(*(f for f in factors if _parameters_only(f, values)))
            rest = sympy.Mul(*(f for f in factors if not _parameters_only(f, values)))
            sup = bound(rest.xreplace(numbers), {}, enclose).magnitude
            if not math.isfinite(sup):
                scope = "over the operating region" if enclose is not None else "globally"
                raise NotLipschitzError(
                    f"Psi is not {scope} Lipschitz in {y}: d/d{y} of {psi} is unbounded"
                )
            sign = float(coefficient.xreplace(numbers))
            bounds[i, j] = (coefficient if sign >= 0 else -coefficient) * sympy.nsimplify(
                sup, rational=False
            )
            magnitudes[i][j] = float(bounds[i, j].xreplace(numbers))
    if mode == "per-output":
        matrix = bounds
    elif mode == "uniform":
        total = float(np.linalg.norm(np.array(magnitudes), 2)) if rows and width else 0.0
        matrix = sympy.SparseMatrix(rows, width, {})
        own = [y.func.__name__ for y in form.outputs]
        for i, row in enumerate(form.rows):
            matrix[i, own.index(row)] = sympy.Float(total) if total else 0
    else:
        assert gamma is not None
        matrix = sympy.SparseMatrix(
            rows,
            width,
            {
                (i, j): sympy.Float(gamma)
                for i in range(rows)
                for j in range(width)
                if magnitudes[i][j]
            },
        )
    dense = [[0.0] * width for _ in range(rows)]  # only the nonzero entries are evaluated
    for (i, j), value in sympy.SparseMatrix(matrix).todok().items():
        dense[i][j] = float(value.xreplace(numbers))
    numeric = tuple(tuple(row) for row in dense)
    return Upsilon(mode, matrix, numeric, gamma)


def _parameters_only(factor: sympy.Expr, values: Mapping[sympy.Symbol, float]) -> bool:
    """Whether every symbol of ``factor`` has a value (a parameter-only factor).

    Looks up the factor's own symbols, so the cost does not grow with the number of
    parameters.

    Examples
    --------
    >>> a, x = sympy.symbols("a x")
    >>> _parameters_only(2 * a, {a: 1.0}), _parameters_only(a * x, {a: 1.0})
    (True, False)
    """
    return all(s in values for s in factor.free_symbols)


def m3n(form: ResidualForm, weights: Upsilon) -> sympy.MatrixBase:
    """M3n = M3 + Upsilon (19), with Upsilon over (ARR row, output)."""
    return form.M[0] + weights.matrix


def error_signals(form: ResidualForm) -> tuple[sympy.Expr, ...]:
    """``e_<output>(t)``: the output estimation errors y - y_hat."""
    return tuple(signal(f"e_{y.func.__name__}") for y in form.outputs)


def _linear_rows(matrices: Sequence[sympy.Matrix], errors: Sequence[sympy.Expr]) -> list:
    rows = []
    for i in range(matrices[0].rows):
        total = sympy.Integer(0)
        for k, matrix in enumerate(matrices):
            for j, e in enumerate(errors):
                if matrix[i, j] != 0:
                    total += matrix[i, j] * (e if k == 0 else sympy.Derivative(e, (TIME, k)))
        rows.append(total)
    return rows


@dataclass(frozen=True)
class EARR:
    """Error-based ARRs: exact (16) and linear (18) forms, in e_y(t), y(t), u(t)."""

    errors: tuple[sympy.Expr, ...]
    exact: tuple[sympy.Expr, ...]
    linear: tuple[sympy.Expr, ...]
    psi_difference: tuple[sympy.Expr, ...]


def earr(form: ResidualForm, weights: Upsilon) -> EARR:
    """EARRs: ``sum_k M[k] e^(k) + Psi(y, u) - Psi(y - e, u)`` and its linear surrogate.

    The linear form (18) replaces the Psi difference by ``Upsilon · e``: a surrogate, not
    a bound (it can differ from the exact form by up to 2·Upsilon·|e| with either sign).
    """
    errors = error_signals(form)
    estimate = {y: y - e for y, e in zip(form.outputs, errors, strict=True)}
    differences = tuple(p - p.xreplace(estimate) for p in form.Psi)
    dynamic = _linear_rows(form.M, errors)
    linear_matrices = (m3n(form, weights), *form.M[1:])
    linear = _linear_rows(linear_matrices, errors)
    return EARR(
        errors,
        tuple(d + p for d, p in zip(dynamic, differences, strict=True)),
        tuple(linear),
        differences,
    )


@dataclass(frozen=True)
class IntegralTerm:
    """``coefficient · I^p[t^m e_j](t)``, I^p the p-fold integral from 0 to t."""

    output: int
    coefficient: sympy.Expr
    integrations: int
    t_power: int


def integral_terms(matrices: Sequence[sympy.Matrix], row: int, n: int) -> list[IntegralTerm]:
    """The procedure (43)-(45) for one row of order n, done symbolically.

    The Laplace transform of ``sum_k M[k] e^(k)``, with symbols for every initial
    condition, is differentiated n times in s; the initial conditions must vanish;
    then ``s^-n`` times each ``s^q d^m E/ds^m`` is ``I^(n-q)[(-t)^m e]``.

    Examples
    --------
    For n = 2 this gives Lemma 3, (47): M1 (t²e - 4∫te + 2∬e) + M2 (∫t²e - 2∬te) + M3 ∬t²e.
    """
    s = sympy.Symbol("s")
    width = matrices[0].cols
    transforms = [sympy.Function(f"E{j}")(s) for j in range(width)]
    initial: dict[tuple[int, int], sympy.Symbol] = {}
    laplace = sympy.Integer(0)
    for k, matrix in enumerate(matrices):
        for j in range(width):
            if matrix[row, j] == 0:
                continue
            conditions = sum(
                s ** (k - 1 - i) * initial.setdefault((j, i), sympy.Symbol(f"ic_{j}_{i}"))
                for i in range(k)
            )
            laplace += matrix[row, j] * (s**k * transforms[j] - conditions)
    transformed = sympy.expand(sympy.diff(laplace, s, n) * s ** (-n))
    if any(transformed.has(c) for c in initial.values()):
        raise AssertionError("initial conditions did not vanish")  # cannot happen for k <= n
    collected: dict[tuple[int, int, int], sympy.Expr] = {}
    for term in sympy.Add.make_args(transformed):
        if term == 0:
            continue
        (j,) = [j for j, f in enumerate(transforms) if term.has(f)]
        derivatives = [d for d in term.atoms(sympy.Derivative) if d.expr == transforms[j]]
        m = derivatives[0].derivative_count if derivatives else 0
        atom = derivatives[0] if derivatives else transforms[j]
        coefficient, power = (term / atom).as_coeff_exponent(s)
        key = (j, -int(power), int(m))
        collected[key] = collected.get(key, sympy.Integer(0)) + coefficient * (-1) ** m
    terms = [
        IntegralTerm(j, sympy.simplify(c), p, m)
        for (j, p, m), c in collected.items()
        if sympy.simplify(c) != 0
    ]
    terms.sort(key=lambda t: (t.output, -t.integrations, t.t_power))
    return terms


def repeated_integral(integrand: sympy.Expr, p: int) -> sympy.Expr:
    """I^p[f](t) = ∫_0^t (t - tau)^(p-1)/(p-1)! f(tau) dtau (Cauchy), f given in t."""
    if p == 0:
        return integrand
    return sympy.Integral(
        (TIME - TAU) ** (p - 1) / sympy.factorial(p - 1) * integrand.xreplace({TIME: TAU}),
        (TAU, 0, TIME),
    )


def window_kernel(n: int) -> sympy.Expr:
    """The sliding-window kernel K(sigma) of order n, sigma = s - t + T in [0, T].

    ``(-1)^n (T - sigma)^(n-1) sigma^n / (n-1)!``: for n = 2, (t - s)(s - t + T)^2.
    """
    if n == 0:
        return sympy.Integer(1)
    return (-1) ** n * (WINDOW - SIGMA) ** (n - 1) * SIGMA**n / sympy.factorial(n - 1)


@dataclass(frozen=True)
class WindowForm:
    """IEARR_T(t) = sum_j [boundary_j e_j(t) + ∫_{t-T}^t weight_j(s - t + T) e_j(s) ds].

    ``weights`` are polynomials in ``sigma`` and ``T``; obtained by parts from
    ``∫ K(sigma) EARR ds`` so that no derivative of e is needed.
    """

    order: int
    boundary: tuple[sympy.Expr, ...]
    weights: tuple[sympy.Expr, ...]


def window_form(matrices: Sequence[sympy.Matrix], row: int, n: int) -> WindowForm:
    """The sliding-window IEARR of one row, by integration by parts (symbolic)."""
    width = matrices[0].cols
    kernel = window_kernel(n)
    boundary = [sympy.Integer(0)] * width
    weights = [sympy.Integer(0)] * width
    for k, matrix in enumerate(matrices):
        for j in range(width):
            c = matrix[row, j]
            if c == 0:
                continue
            # ∫ K e^(k) = [sum_i (-1)^i K^(i) e^(k-1-i)] + (-1)^k ∫ K^(k) e
            for i in range(k):
                at_end = sympy.diff(kernel, SIGMA, i).subs(SIGMA, WINDOW)
                at_start = sympy.diff(kernel, SIGMA, i).subs(SIGMA, 0)
                if sympy.simplify(at_start) != 0 or (k - 1 - i > 0 and sympy.simplify(at_end) != 0):
                    raise AssertionError("a boundary term would need a derivative of e")
                if k - 1 - i == 0:
                    boundary[j] += c * (-1) ** i * at_end
            weights[j] += c * (-1) ** k * sympy.diff(kernel, SIGMA, k)
    return WindowForm(
        n, tuple(sympy.expand(b) for b in boundary), tuple(sympy.expand(w) for w in weights)
    )


@dataclass(frozen=True)
class IEARR:
    """Integral forms of the EARRs, per row: absolute time (paper) and sliding window."""

    orders: tuple[int, ...]
    absolute: tuple[tuple[IntegralTerm, ...], ...]
    absolute_expressions: tuple[sympy.Expr, ...]
    window: tuple[WindowForm, ...]
    kernels: tuple[sympy.Expr, ...]
    #: The exact form: the window form of sum_k M[k] e^(k) (M[0], not M3n) ...
    exact_window: tuple[WindowForm, ...]
    #: ... plus ∫_{t-T}^t K(s - t + T) (Psi(y(s)) - Psi(y(s) - e(s))) ds, integrand in t.
    exact_integrand: tuple[sympy.Expr, ...]


def iearr(form: ResidualForm, weights: Upsilon, earrs: EARR) -> IEARR:
    """IEARRs of the linear EARRs (18), and the exact form's nonlinear integral.

    Row i uses its own order n_i. The exact IEARR is the linear-part IEARR computed with
    M[0] (not M3n) plus the window integral of K(sigma)·(Psi(y) - Psi(y - e)).
    """
    linear_matrices = (m3n(form, weights), *form.M[1:])
    absolute, expressions, windows, kernels, exact, exact_windows = [], [], [], [], [], []
    for i, n in enumerate(form.row_orders):
        terms = integral_terms(linear_matrices, i, n)
        absolute.append(tuple(terms))
        expressions.append(
            sympy.Add(
                *(
                    t.coefficient
                    * repeated_integral(TIME**t.t_power * earrs.errors[t.output], t.integrations)
                    for t in terms
                )
            )
        )
        windows.append(window_form(linear_matrices, i, n))
        kernel = window_kernel(n)
        kernels.append(kernel)
        exact_windows.append(window_form(form.M, i, n))
        exact.append(kernel * earrs.psi_difference[i])
    return IEARR(
        tuple(form.row_orders),
        tuple(absolute),
        tuple(expressions),
        tuple(windows),
        tuple(kernels),
        tuple(exact_windows),
        tuple(exact),
    )
