"""The runtime of every generated ``<name>_residuals.py``: numeric helpers, argument checks,
the public functions and the streaming :class:`Detector`, numpy only.

This file is copied verbatim into every generated module (after the model's constants,
before its kernels), and bgc's in-process residuals (:mod:`bgc.codegen.lambdified`) use its
helpers, so that both evaluate derivatives, integrals and the evaluation function J_L the
same way. It imports nothing but numpy and the standard library. Nothing here depends on the
model: the model's part of a generated module defines the names of :mod:`._model` (its
constants, ``FEATURES``, the kernels and their slot tables), which the functions read when
called. Imported as ``bgc.codegen.runtime``, the helpers work; the functions that read the
model's names need a generated module.

Derivatives of sampled signals use one causal estimator (:func:`causal_derivative`), the
model's ``detection.derivative`` (``DETECTION["derivative"]``): by default the backward
finite difference on the last ``order + 2`` samples, exact for polynomials of degree
``order + 1`` (error O(dt^2)), the first ``order + 1`` samples without an estimate (NaN); or
the causal Savitzky-Golay estimator: the least-squares polynomial of degree d through the last
W samples, differentiated at the newest, exact for polynomials of degree d, the first W - 1
samples without an estimate (:func:`savitzky_golay_weights`).
Integrals are cumulative trapezoids from the first sample; sliding-window integrals are
trapezoid-weighted convolutions.
"""

import math as _math
import warnings as _warnings
from collections import deque as _deque
from collections.abc import Sequence
from operator import add as _add
from operator import gt as _gt
from operator import mul as _mul
from operator import sub as _sub
from typing import TYPE_CHECKING, Any

import numpy

if TYPE_CHECKING:  # the model's part of a generated module defines these
    from ._model import (
        _ABSOLUTE_TERMS,
        _ARR_THRESHOLDS_INTEGRANDS,
        _ARR_THRESHOLDS_SLOTS,
        _ARRS_INTEGRANDS,
        _ARRS_SLOTS,
        _EARR_EXACT_INTEGRANDS,
        _EARR_EXACT_SLOTS,
        _EARR_LINEAR_INTEGRANDS,
        _EARR_LINEAR_SLOTS,
        _LINEAR_INDEX,
        _PSI_DIFFERENCE_INTEGRANDS,
        _PSI_DIFFERENCE_SLOTS,
        ARR_ROWS,
        DETECTION,
        DIGEST,
        EXACT_WINDOW_DEGREE,
        FEATURES,
        GAIN_PARAMETERS,
        INPUTS,
        MODEL,
        OBSERVER_BETA,
        OBSERVER_GAIN,
        OBSERVER_P,
        OUTPUTS,
        PARAMETERS,
        PHI_READS_STATE,
        REGION,
        ROWS,
        SIGNAL_INPUTS,
        STATES,
        WINDOW_DEGREE,
        Slots,
        _absolute_coefficients,
        _arr_thresholds,
        _arr_thresholds_point,
        _arrs,
        _arrs_point,
        _earr_exact,
        _earr_exact_point,
        _earr_linear,
        _earr_linear_point,
        _exact_window_boundary,
        _exact_window_poly,
        _exact_window_weights,
        _linear_part,
        _nonlinear_kernels,
        _outputs,
        _psi_difference,
        _psi_difference_point,
        _state_derivative,
        _state_derivative_point,
        _window_boundary,
        _window_poly,
        _window_weights,
    )


def backward_weights(order: int) -> numpy.ndarray:
    """Weights w_i (i = 0 for the newest sample) with x^(order)(t_k) ≈ sum_i w_i x_{k-i} / dt^order.

    Fornberg's recurrence on the nodes 0, -1, ..., -(order + 1).

    Examples
    --------
    >>> backward_weights(1)
    array([ 1.5, -2. ,  0.5])
    """
    nodes = -numpy.arange(order + 2, dtype=float)
    n = len(nodes)
    c = numpy.zeros((n, order + 1))
    c[0, 0] = 1.0
    c1, c4 = 1.0, nodes[0]
    for i in range(1, n):
        mn = min(i, order)
        c2, c5, c4 = 1.0, c4, nodes[i]
        for j in range(i):
            c3 = nodes[i] - nodes[j]
            c2 *= c3
            if j == i - 1:
                for k in range(mn, 0, -1):
                    c[i, k] = c1 * (k * c[i - 1, k - 1] - c5 * c[i - 1, k]) / c2
                c[i, 0] = -c1 * c5 * c[i - 1, 0] / c2
            for k in range(mn, 0, -1):
                c[j, k] = (c4 * c[j, k] - k * c[j, k - 1]) / c3
            c[j, 0] = c4 * c[j, 0] / c3
        c1 = c2
    return c[:, order]


def savitzky_golay_weights(order: int, window: int, degree: int) -> numpy.ndarray:
    """Weights w_i (i = 0 for the newest sample) with x^(order)(t_k) ≈ sum_i w_i x_{k-i} / dt^order:
    the ``order``-th derivative at the newest sample of the least-squares polynomial of degree
    ``degree`` through the last ``window`` samples (a causal Savitzky-Golay filter).

    Exact for polynomials of degree <= ``degree``; needs ``window >= degree + 1`` (equality
    interpolates: with ``degree = order + 1`` the backward stencil of :func:`backward_weights`)
    and ``order <= degree``. The fit is solved on the nodes scaled to [-1, 0] (an orthogonal
    factorisation of the scaled Vandermonde matrix), which keeps it well conditioned.

    Examples
    --------
    >>> savitzky_golay_weights(1, 3, 2)  # = backward_weights(1)
    array([ 1.5, -2. ,  0.5])
    """
    if not 0 <= order <= degree < window:
        raise ValueError(
            f"the Savitzky-Golay estimator needs order <= degree < window, found order "
            f"{order}, degree {degree}, window {window}"
        )
    scale = max(window - 1, 1)
    nodes = -numpy.arange(window, dtype=float) / scale
    vandermonde = nodes[:, None] ** numpy.arange(degree + 1)
    q, r = numpy.linalg.qr(vandermonde)
    coefficients = numpy.linalg.solve(r, q.T)  # the fit's coefficients from the samples
    return coefficients[order] * float(_math.factorial(order)) / scale**order


def derivative_weights(order: int, estimator: dict | None = None) -> numpy.ndarray:
    """The weights of the estimator (a ``detection.derivative`` mapping; None or method
    ``backward``: the backward difference) for the ``order``-th derivative (order >= 1)."""
    if estimator is None or estimator.get("method", "backward") == "backward":
        return backward_weights(order)
    return savitzky_golay_weights(order, int(estimator["window"]), int(estimator["degree"]))


def causal_derivative(
    x: numpy.ndarray, dt: float, order: int, estimator: dict | None = None
) -> numpy.ndarray:
    """The ``order``-th derivative of samples ``x`` (axis 0), from past samples only, by the
    estimator (see :func:`derivative_weights`); NaN where it has too few samples."""
    x = numpy.asarray(x, dtype=float)
    if order == 0:  # the samples themselves, read-only (no copy)
        view = x.view()
        view.flags.writeable = False
        return view
    weights = derivative_weights(order, estimator)
    span = len(weights)
    out = numpy.empty_like(x)
    if len(x) < span:
        out[:] = numpy.nan
        return out
    out[: span - 1] = numpy.nan
    x = numpy.ascontiguousarray(x)  # a column of an (n, k) array: one copy, then fast slices
    n = len(x)
    # summed in place in the order of the weights (the round-off of a sum from zero), with one
    # buffer for the terms instead of a temporary per weight
    acc = out[span - 1 :]
    numpy.multiply(x[span - 1 :], weights[0], out=acc)
    term = numpy.empty_like(acc)
    for i in range(1, span):
        numpy.multiply(x[span - 1 - i : n - i], weights[i], out=term)
        acc += term
    acc /= dt**order
    return out


def cumulative_integral(x: numpy.ndarray, dt: float) -> numpy.ndarray:
    """∫ from the first sample, by trapezoids (axis 0)."""
    x = numpy.asarray(x, dtype=float)
    out = numpy.zeros_like(x)
    out[1:] = numpy.cumsum((x[1:] + x[:-1]) * (dt / 2), axis=0)
    return out


def window_integral(x: numpy.ndarray, weight: numpy.ndarray, dt: float) -> numpy.ndarray:
    """∫_{t-T}^t w(s - t + T) x(s) ds, trapezoids; ``weight`` holds w at sigma = 0, dt, .., T.

    The window spans ``len(weight) - 1`` steps; the first ones are NaN until it is full.
    """
    window = len(weight) - 1
    taps = numpy.asarray(weight, dtype=float) * dt
    taps[0] *= 0.5
    taps[-1] *= 0.5
    out = numpy.full(len(x), numpy.nan)
    if len(x) > window:
        out[window:] = numpy.convolve(x, taps[::-1], mode="valid")
    return out


def evaluation_function(r: numpy.ndarray, dt: float, samples: int, t0: int = 0) -> numpy.ndarray:
    """J_L (52) per residual column: sqrt(sum over the last L_w samples of r² · dt).

    NaN before the settling sample ``t0`` and until a full window has been seen since t0;
    NaN residual samples count as missing: every window that holds one is NaN (later windows
    are not affected).
    """
    r = numpy.atleast_2d(numpy.asarray(r, dtype=float).T).T
    squared = r**2 * dt
    out = numpy.full_like(squared, numpy.nan)
    start = t0 + samples - 1
    if len(r) > start:
        missing = numpy.isnan(squared[t0:])
        values = numpy.sqrt(_window_sums(numpy.where(missing, 0.0, squared[t0:]), samples))
        values[_window_sums(missing.astype(float), samples) > 0] = numpy.nan
        out[start:] = values
    return out


def _window_sums(x: numpy.ndarray, width: int) -> numpy.ndarray:
    """Sums of ``width`` consecutive rows of nonnegative ``x`` (one per window end).

    Each window is a suffix of one block of ``width`` rows plus a prefix of the next, both
    summed within their block, so the error stays that of a sum of ``width`` terms however
    long the run (a running total minus a lagged one would lose digits after a large
    transient).
    """
    n, k = x.shape
    blocks = _blocks(x, width)
    prefix = numpy.cumsum(blocks, axis=1).reshape(-1, k)
    suffix = _suffix_sums(blocks, 1)[:, :width].reshape(-1, k)
    ends = numpy.arange(width - 1, n)
    sums = prefix[ends].copy()
    inner = ends % width != width - 1
    starts = ends[inner] - width + 1
    sums[inner] += suffix[starts]
    return sums


def threshold(fault_free: Sequence[numpy.ndarray], margin: float = 1.0) -> numpy.ndarray:
    """Threshold per residual: margin × sup of J_L over fault-free runs (ERRATA 10).

    ``fault_free`` is a list of J_L arrays (n_samples, n_residuals); NaNs are ignored.
    """
    stacked = numpy.vstack([numpy.atleast_2d(j) for j in fault_free])
    return margin * numpy.nanmax(stacked, axis=0)


def sample_step(t: numpy.ndarray) -> float:
    """The constant sample step of ``t`` (1-D, at least two samples, equally spaced)."""
    if t.ndim != 1 or len(t) < 2:
        raise ValueError("t must be a 1-D array of at least two samples")
    steps = numpy.diff(t)
    dt = float(steps.mean())
    tolerance = 1e-6 * abs(dt)  # every step within 1e-6 of the mean (two reductions, no copy)
    if not (float(steps.max()) - dt <= tolerance and dt - float(steps.min()) <= tolerance):
        raise ValueError("samples must be equally spaced in t")
    return dt


#: The most sweeps of :func:`balance` (a safeguard: it settles in a few).
BALANCE_SWEEPS = 64


def balance(a: numpy.ndarray) -> tuple[numpy.ndarray, numpy.ndarray]:
    """``D^-1 a D`` and the diagonal ``d`` of ``D``, powers of two that bring each row's and
    column's off-diagonal 1-norms within a factor 2 of each other (Parlett & Reinsch 1969, as
    LAPACK's dgebal without permutations). The similarity is exact (powers of two), and the
    balanced matrix of a plant in SI units (entries from 1e-4 to 3e10 in one A - L C) has a
    norm of the size of its eigenvalues. The C runtime's ``balance`` is the same loop.

    Parameters
    ----------
    a : numpy.ndarray
        A square matrix.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The balanced matrix and ``d``.

    Examples
    --------
    >>> b, d = balance(numpy.array([[-1.0, 1e6], [1e-6, -2.0]]))
    >>> b.tolist(), d.tolist()
    ([[-1.0, 0.95367431640625], [1.048576, -2.0]], [1048576.0, 1.0])
    """
    n = a.shape[0]
    rows = numpy.array(a, dtype=float).tolist()
    d = [1.0] * n
    for _ in range(BALANCE_SWEEPS):
        converged = True
        for i in range(n):
            c = r = 0.0
            for j in range(n):
                if j != i:
                    c += abs(rows[j][i])
                    r += abs(rows[i][j])
            if c == 0.0 or r == 0.0:
                continue
            f, s = 1.0, c + r
            while c < r / 2.0 and f < 1e150:
                f *= 2.0
                c *= 4.0
            while c >= r * 2.0 and f > 1e-150:
                f /= 2.0
                c /= 4.0
            if (c + r) / f < 0.95 * s:
                converged = False
                d[i] *= f
                for j in range(n):
                    rows[i][j] /= f
                    rows[j][i] *= f
        if converged:
            break
    return numpy.array(rows, dtype=float).reshape(n, n), numpy.array(d)


def expm(a: numpy.ndarray) -> numpy.ndarray:
    """The matrix exponential by scaling and squaring with a degree-13 Pade approximant, of
    the balanced matrix (:func:`balance`; ``exp(a) = D exp(D^-1 a D) D^-1``).

    Higham's 2005 algorithm with its fixed choice for the largest scaling (numpy only; the
    tests compare it with scipy.linalg.expm). Its scaling follows the 1-norm, which on a
    badly scaled matrix is far above the eigenvalues: 20 squarings instead of none, and
    2e-4 of relative error, before the matrix is balanced.
    """
    a = numpy.asarray(a, dtype=float)
    n = a.shape[0]
    if n == 0:
        return numpy.zeros((0, 0))
    a, d = balance(a)
    b = (
        64764752532480000.0,
        32382376266240000.0,
        7771770303897600.0,
        1187353796428800.0,
        129060195264000.0,
        10559470521600.0,
        670442572800.0,
        33522128640.0,
        1323241920.0,
        40840800.0,
        960960.0,
        16380.0,
        182.0,
        1.0,
    )
    norm = float(numpy.abs(a).sum(axis=0).max())
    squarings = max(0, int(numpy.ceil(numpy.log2(norm / 5.371920351148152)))) if norm > 0 else 0
    a = a / 2.0**squarings
    eye = numpy.eye(n)
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (
        a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye
    )
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    result = numpy.linalg.solve(v - u, v + u)
    for _ in range(squarings):
        result = result @ result
    return result * d[:, None] / d[None, :]


def discretise(m: numpy.ndarray, dt: float) -> tuple[numpy.ndarray, numpy.ndarray, numpy.ndarray]:
    """``Phi = exp(M dt)``, ``Gamma = integral_0^dt exp(M s) ds`` and ``Gamma1 = integral_0^dt
    exp(M s) (dt - s) / dt ds``.

    Exact for x' = M x + w with w constant over the step (zero-order hold): x(t + dt) = Phi
    x(t) + Gamma w; and with w linear over the step, from w0 to w1 (first-order hold): x(t +
    dt) = Phi x(t) + Gamma w0 + Gamma1 (w1 - w0). Computed from the exponential of the block
    matrix [[M dt, I dt, 0], [0, 0, I], [0, 0, 0]] (Van Loan), whose first block row is
    [Phi, Gamma, Gamma1].
    """
    n = m.shape[0]
    block = numpy.zeros((3 * n, 3 * n))
    block[:n, :n] = m * dt
    block[:n, n : 2 * n] = numpy.eye(n) * dt
    block[n : 2 * n, 2 * n :] = numpy.eye(n)
    e = expm(block)
    return e[:n, :n], e[:n, n : 2 * n], e[:n, 2 * n :]


#: Largest q of the power test: Phi^(2^q) for q = 0 .. POWER_STEPS.
POWER_STEPS = 62


def decay_certified(
    a_cl: numpy.ndarray, gamma: numpy.ndarray, p: numpy.ndarray, beta: float, dt: float
) -> bool:
    """Whether ``Phi' P Phi < exp(-2 beta dt) P`` for ``Phi = exp(a_cl dt)``, by a Cholesky
    factorisation (no eigensolver), given ``gamma`` = the integral of exp(a_cl s) over the step.

    With ``E = Phi - I = a_cl gamma`` the difference is ``expm1(-2 beta dt) P - (E' P + P E +
    E' P E)``, free of the cancellation of two nearly equal matrices at small dt; it is
    factored after a symmetric diagonal scaling by its diagonal (a congruence: definiteness is
    unchanged). True proves the sampled error decays at rate beta in the norm of P.
    """
    n = a_cl.shape[0]
    e = a_cl @ gamma
    pe = p @ e
    d = numpy.expm1(-2.0 * beta * dt) * p - (pe + pe.T + e.T @ pe)
    d = (d + d.T) / 2
    diagonal = numpy.diag(d).copy()
    if n == 0:
        return True
    if not numpy.all(numpy.isfinite(d)) or not numpy.all(diagonal > 0):
        return False
    scale = 1.0 / numpy.sqrt(diagonal)
    return cholesky_positive(d * numpy.outer(scale, scale))


def cholesky_positive(m: numpy.ndarray) -> bool:
    """Whether the symmetric matrix ``m`` is positive definite: a Cholesky factorisation that
    meets no pivot <= 0 (written out, the same loop as the C runtime's)."""
    n = m.shape[0]
    lower = numpy.zeros((n, n))
    for j in range(n):
        pivot = m[j, j] - float(lower[j, :j] @ lower[j, :j])
        if not pivot > 0:  # NaN included
            return False
        lower[j, j] = numpy.sqrt(pivot)
        for i in range(j + 1, n):
            lower[i, j] = (m[i, j] - float(lower[i, :j] @ lower[j, :j])) / lower[j, j]
    return True


def power_stable(phi: numpy.ndarray) -> bool:
    """Whether the spectral radius of ``phi`` is below 1, shown by a power ``phi^(2^q)``
    (q <= :data:`POWER_STEPS`) of infinity norm below 1 (rho^N <= ||phi^N||): a proof when True;
    False also when the powers overflow before their norm falls below 1."""
    power = numpy.array(phi, dtype=float)
    with numpy.errstate(over="ignore", invalid="ignore"):  # an overflow is a False
        for _ in range(POWER_STEPS + 1):
            norm = float(numpy.abs(power).sum(axis=1).max()) if power.size else 0.0
            if not numpy.isfinite(norm):
                return False
            if norm < 1.0:
                return True
            power = power @ power
    return False


def stability_problem(
    a_cl: numpy.ndarray, dt: float, p: numpy.ndarray | None = None, beta: float | None = None
) -> tuple[numpy.ndarray, numpy.ndarray, numpy.ndarray, str | None]:
    """``Phi, Gamma, Gamma1`` of :func:`discretise` for ``a_cl = A - L C`` and why the sampled
    observer cannot be accepted (None when it can): accepted when the certified decay holds at
    this dt (:func:`decay_certified`, when ``p`` and ``beta`` are given), else when
    :func:`power_stable` proves the spectral radius below 1. The generated C
    ``detector_init`` makes the same two tests in the same order."""
    phi, gamma, ramp = discretise(a_cl, dt)
    if p is not None and beta is not None and decay_certified(a_cl, gamma, p, beta, dt):
        return phi, gamma, ramp, None
    if power_stable(phi):
        return phi, gamma, ramp, None
    said = (
        f"the observer is not stable at dt = {dt:g}: no power exp((A - L C) dt)^(2^q), "
        f"q <= {POWER_STEPS}, has infinity norm below 1 (spectral radius >= 1, or too "
        f"close to 1 to show)"
    )
    if p is not None and beta is not None:
        said += (
            f", and exp(-2 beta dt) P - Phi' P Phi is not positive definite for the "
            f"certified P and beta = {beta:g} (a gain or parameters other than those the "
            f"observer was certified for?)"
        )
    return phi, gamma, ramp, said


def project_polyhedron(
    z: Sequence[float], G: numpy.ndarray, h: numpy.ndarray, tolerance: float = 1e-12
) -> numpy.ndarray:
    """The Euclidean projection of ``z`` onto the polyhedron ``{x : G x >= h}``.

    Goldfarb and Idnani's dual active-set method for min ||x - z||^2 / 2 (Hessian I): start
    at z, add the most violated row, step along the direction that keeps the active rows
    satisfied, drop an active row when its multiplier reaches zero. The active rows stay
    linearly independent and the dual objective grows at every added row, so no active set
    repeats and the method ends after finitely many steps, at the exact projection (up to
    round-off). Raises ValueError for an empty polyhedron.

    Examples
    --------
    >>> project_polyhedron([0.0, 1.0], numpy.array([[1.0, -1.0]]), numpy.array([0.0]))
    array([0.5, 0.5])
    """
    x = numpy.array(z, dtype=float)
    G = numpy.asarray(G, dtype=float)
    h = numpy.asarray(h, dtype=float)
    rows = len(h)
    active: list[int] = []
    multipliers: list[float] = []
    norms = numpy.abs(G).sum(axis=1)
    for _ in range(4 * (rows + 1) ** 2 + 8):  # a guard; the method ends long before
        slack = G @ x - h
        scale = tolerance * (numpy.abs(h) + norms * float(numpy.abs(x).max(initial=0.0)) + 1.0)
        violated = slack + scale < 0
        if not violated.any():
            return x
        p = int(numpy.argmin(numpy.where(violated, slack / (norms + 1e-300), numpy.inf)))
        added = 0.0
        while True:
            normal = G[p]
            if active:
                N = G[active]
                r = numpy.linalg.solve(N @ N.T, N @ normal)
                direction = normal - N.T @ r
            else:
                r = numpy.zeros(0)
                direction = normal
            partial, drop = numpy.inf, -1
            for i, ri in enumerate(r):
                if ri > 0 and multipliers[i] / ri < partial:
                    partial, drop = multipliers[i] / ri, i
            length = float(direction @ direction)
            full = (
                -(float(normal @ x) - h[p]) / length
                if length > 1e-14 * float(normal @ normal)
                else numpy.inf
            )
            if not numpy.isfinite(partial) and not numpy.isfinite(full):
                raise ValueError("the region is empty")
            step = min(partial, full)
            if numpy.isfinite(full):
                x = x + step * direction
            multipliers = [u - step * ri for u, ri in zip(multipliers, r, strict=False)]
            added += step
            if full <= partial:
                active.append(p)
                multipliers.append(added)
                break
            del active[drop], multipliers[drop]
    raise ValueError("the projection did not converge")


def _params(params):
    values = dict(PARAMETERS)
    for name, value in (params or {}).items():
        if name not in PARAMETERS:
            raise ValueError(f"unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
        value = float(value)
        if not numpy.isfinite(value):
            raise ValueError(f"parameter {name!r} must be finite, found {value}")
        if GAIN_PARAMETERS and name in GAIN_PARAMETERS and value != GAIN_PARAMETERS[name]:
            _warnings.warn(
                f"parameter {name!r} differs from the value the observer gain was "
                f"synthesised for ({GAIN_PARAMETERS[name]})",
                stacklevel=3,
            )
        values[name] = value
    return values


def _columns(a, width, what, names, n=None):
    a = numpy.asarray(a, dtype=float)
    if a.ndim == 1 and width == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(
            f"{what} needs shape (n, {width}) with columns {', '.join(names)}, found {a.shape}"
        )
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{what} needs {n} rows like the other arguments, found {a.shape[0]}")
    if a.shape[0] == 0:
        raise ValueError(f"{what} has no samples")
    if not numpy.all(numpy.isfinite(a)):
        raise ValueError(f"{what} contains NaN or infinity")
    return a


def _inputs(u, names, n):
    """The input columns ``names`` of u (n rows), (n, 0) without inputs."""
    if not names:
        return numpy.zeros((n, 0))
    if u is None:
        raise ValueError(f"u needs columns {', '.join(names)}")
    return _columns(u, len(names), "u", names, n)


def _plant_slots(x, u, t):
    x = _columns(x, len(STATES), "x", STATES)
    n = x.shape[0]
    columns = [x, _inputs(u, INPUTS, n)]
    if t is not None:
        columns.append(_columns(t, 1, "t", ("t",), n))
    return numpy.hstack(columns)


def state_derivative(x, u=None, params=None, t=None):
    """dx/dt at n samples: x (n, len(STATES)), u (n, len(INPUTS)) -> (n, len(STATES))."""
    return _state_derivative(_plant_slots(x, u, t), _params(params))


def outputs(x, u=None, params=None, t=None):
    """y at n samples: x (n, len(STATES)), u (n, len(INPUTS)) -> (n, len(OUTPUTS))."""
    return _outputs(_plant_slots(x, u, t), _params(params))


def _signals(y, u, e=None):
    y = _columns(y, len(OUTPUTS), "y", OUTPUTS)
    signals = {name: y[:, j] for j, name in enumerate(OUTPUTS)}
    u = _inputs(u, SIGNAL_INPUTS, len(y))
    signals.update({name: u[:, j] for j, name in enumerate(SIGNAL_INPUTS)})
    if e is not None:
        e = _columns(e, len(OUTPUTS), "e", OUTPUTS, len(y))
        signals.update({f"e_{name}": e[:, j] for j, name in enumerate(OUTPUTS)})
    return signals


def _evaluate(kernel, slots, integrands, t, signals, dt, params, estimator=None):
    cache = {}

    def value(source):
        kind, name, order = source
        if kind == "time":
            return t
        if kind == "step":
            return numpy.full(len(t), dt)
        if kind == "integral":
            integrand, inner = integrands[int(name)]
            return cumulative_integral(
                _evaluate(integrand, inner, (), t, signals, dt, params, estimator)[:, 0], dt
            )
        if (name, order) not in cache:
            if name not in signals:
                raise ValueError(f"signal {name!r} is needed but was not given")
            if (name, 0) not in cache:  # one contiguous copy of the column per signal
                cache[name, 0] = causal_derivative(numpy.ascontiguousarray(signals[name]), dt, 0)
            cache[name, order] = causal_derivative(cache[name, 0], dt, order, estimator)
        return cache[name, order]

    columns = [value(s) for s in slots]
    return kernel(columns if columns else numpy.zeros((len(t), 0)), params)


def _derivative_estimator():
    """The model's derivative estimator (``detection.derivative``), None for the default."""
    return DETECTION.get("derivative")


def _time(t):
    t = numpy.asarray(t, dtype=float)
    if t.ndim != 1 or not numpy.all(numpy.isfinite(t)):
        raise ValueError("t must be a 1-D array of finite sample times")
    return t, sample_step(t)


def arrs(t, y, u=None, params=None):
    """ARR residuals (n, len(ARR_ROWS)) from sampled outputs y (n, len(OUTPUTS)) and inputs
    u (n, len(SIGNAL_INPUTS)); the first samples are NaN until the derivative estimator has seen
    enough of them."""
    if "arrs" not in FEATURES:
        raise ValueError(f"model {MODEL!r} has no ARRs")
    t, dt = _time(t)
    return _evaluate(
        _arrs,
        _ARRS_SLOTS,
        _ARRS_INTEGRANDS,
        t,
        _signals(y, u),
        dt,
        _params(params),
        _derivative_estimator(),
    )


def _arr_threshold_columns(t, y, u, params):
    """a(t) then m(t) per ARR (n, 2 len(ARR_ROWS)): the adaptive thresholds' table."""
    if "arr_thresholds" not in FEATURES:
        raise ValueError(
            f"model {MODEL!r} has no adaptive ARR thresholds (no parameter uncertainty "
            "that an ARR reads, and no detection.noise_k with sigma_y)"
        )
    t, dt = _time(t)
    return _evaluate(
        _arr_thresholds,
        _ARR_THRESHOLDS_SLOTS,
        _ARR_THRESHOLDS_INTEGRANDS,
        t,
        _signals(y, u),
        dt,
        _params(params),
        _derivative_estimator(),
    )


def arr_thresholds(t, y, u=None, params=None):
    """The ARRs' adaptive thresholds a(t) (n, len(ARR_ROWS)) from the same samples as `arrs`:
    a(t) >= |r(theta) - r(theta0)| for every parameter theta in the declared uncertainty box
    (exact or interval bound per ARR: ARR_METHODS; inf for an ARR without a bound). The
    declared values and boxes are those of the model; `params` sets the other parameters."""
    return _arr_threshold_columns(t, y, u, params)[:, : len(ARR_ROWS)]


def arr_noise_margins(t, y, u=None, params=None):
    """The ARRs' declared noise margins m(t) (n, len(ARR_ROWS)): detection.noise_k times the
    norm of each ARR's weights on the noisy samples (scaled by detection.sigma_y); the adaptive
    alarm is |r| > a(t) + m(t)."""
    return _arr_threshold_columns(t, y, u, params)[:, len(ARR_ROWS) :]


def earrs(t, e, y, u=None, form="linear", params=None):
    """EARR residuals (n, len(ROWS)) from the output estimation error e = y - y_hat
    (n, len(OUTPUTS)), y and u: form "linear" (18) or "exact" (16)."""
    if form not in ("linear", "exact"):
        raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
    if "earrs" not in FEATURES:
        raise ValueError(f"model {MODEL!r} has no {form} EARRs")
    t, dt = _time(t)
    kernel, slots, integrands = _earr_table(form)
    signals = _signals(y, u, e)
    return _evaluate(
        kernel, slots, integrands, t, signals, dt, _params(params), _derivative_estimator()
    )


def _earr_table(form):
    """The EARR kernel of a form ("linear" or "exact"), its slots and its integrands."""
    if form == "linear":
        return _earr_linear, _EARR_LINEAR_SLOTS, _EARR_LINEAR_INTEGRANDS
    return _earr_exact, _EARR_EXACT_SLOTS, _EARR_EXACT_INTEGRANDS


def iearrs_window(t, e, window, params=None, y=None, u=None, form="linear"):
    """Sliding-window IEARRs over `window` samples (T = window * dt), from e
    (n, len(OUTPUTS)) -> (n, len(ROWS)); NaN until the window is full. form "linear" uses
    M3n (the linear EARR); "exact" uses M[0] and adds the window integral of the nonlinear
    term Psi(y) - Psi(y - e), so it needs y (and u)."""
    if "iearrs_window" not in FEATURES:
        raise ValueError(f"model {MODEL!r} has no IEARRs")
    if form not in ("linear", "exact"):
        raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
    t, dt = _time(t)
    e = _columns(e, len(OUTPUTS), "e", OUTPUTS, len(t))
    window = int(window)
    if window < 1:
        raise ValueError(f"window must be at least 1 sample, found {window}")
    P = _params(params)
    if form == "linear":
        return _window_iearr(e, window, dt, _window_weights, _window_boundary, P, len(ROWS))
    if "iearrs_window_exact" not in FEATURES:
        raise ValueError(f"model {MODEL!r} has no exact IEARRs")
    if y is None:
        raise ValueError("the exact IEARR needs y")
    signals = _signals(y, u, e)
    difference = _evaluate(
        _psi_difference,
        _PSI_DIFFERENCE_SLOTS,
        _PSI_DIFFERENCE_INTEGRANDS,
        t,
        signals,
        dt,
        P,
        _derivative_estimator(),
    )
    kernels = (_nonlinear_kernels, difference)
    return _window_iearr(
        e, window, dt, _exact_window_weights, _exact_window_boundary, P, len(ROWS), kernels
    )


def _window_iearr(e, window, dt, weight_kernel, boundary_kernel, params, rows, nonlinear=None):
    """The sliding-window IEARR over `window` samples from its kernels: the weights in
    (sigma, T) and the boundary coefficients in T (rows x outputs, flattened) applied to e
    (n, outputs), plus, with `nonlinear` = (kernels in (sigma, T), terms (n, rows)), the
    window integral of each row's nonlinear term; NaN until the window is full."""
    T = window * dt
    sigma = numpy.arange(window + 1) * dt
    grid = numpy.column_stack([sigma, numpy.full_like(sigma, T)])
    weights = weight_kernel(grid, params)
    boundary = boundary_kernel(numpy.array([[T]]), params)[0]
    outputs = e.shape[1]
    out = numpy.zeros((len(e), rows))
    for i in range(rows):
        for j in range(outputs):
            k = i * outputs + j
            out[:, i] += window_integral(e[:, j], weights[:, k], dt) + boundary[k] * e[:, j]
    if nonlinear is not None:
        kernels = nonlinear[0](grid, params)
        for i in range(rows):
            out[:, i] += window_integral(nonlinear[1][:, i], kernels[:, i], dt)
    out[:window] = numpy.nan
    return out


def linear_part(params=None):
    """A (n, n), C (p, n), D (p, m) of the plant at the parameters."""
    values = _linear_part(numpy.zeros((1, 0)), _params(params))[0]
    n, p, m = len(STATES), len(OUTPUTS), len(INPUTS)
    matrices = {"A": numpy.zeros((n, n)), "C": numpy.zeros((p, n)), "D": numpy.zeros((p, m))}
    for (label, i, j), value in zip(_LINEAR_INDEX, values, strict=False):
        matrices[label][i, j] = value
    return matrices["A"], matrices["C"], matrices["D"]


_NAN = float("nan")
_FLOAT = numpy.dtype(float)


def _blocks(x, width):
    """x (n, ...) cut into blocks of `width` rows, the last one padded with zeros:
    (blocks, width, ...)."""
    blocks = -(-len(x) // width)
    padded = numpy.zeros((blocks * width, *x.shape[1:]))
    padded[: len(x)] = x
    return padded.reshape((blocks, width, *x.shape[1:]))


def _suffix_sums(blocks, axis):
    """Sums within each block from position s to the block's end along `axis`, added from
    the end, for s = 0 .. width - 1, and a last position of zeros (s = width)."""
    suffix = numpy.flip(numpy.cumsum(numpy.flip(blocks, axis), axis=axis), axis)
    shape = list(suffix.shape)
    shape[axis] = 1
    return numpy.concatenate([suffix, numpy.zeros(shape)], axis=axis)


def _dots(a, b, acc=0.0):
    """acc + sum_f a[f] b[f] over the first axis, added in order (as sum(map(mul, a, b))
    adds floats from zero in CPython 3.11; later versions compensate the round-off of
    sum(), which then differs from this in the last digits)."""
    for f in range(len(b)):
        acc = acc + a[f] * b[f]
    return acc


def _floats(values, shape):
    """A sample as a list of floats (a 1-D float array of the expected shape directly)."""
    if values.__class__ is numpy.ndarray and values.shape == shape and values.dtype is _FLOAT:
        return values.tolist()
    return numpy.asarray(values, dtype=float).reshape(-1).tolist()


def _point_or_array(point, kernel, values, params):
    """A kernel at one sample: floats first; a division by zero, an overflow or a domain error
    of the floats is evaluated again by the array kernel, with numpy's rules (inf, NaN and a
    warning)."""
    try:
        return point(*values)
    except (ZeroDivisionError, OverflowError, ValueError):
        return tuple(kernel(numpy.array([values], dtype=float).reshape(1, -1), params)[0])


def _region_rows():
    """REGION's rows as tuples of floats, with the containment tolerance of each."""
    if REGION is None:
        return None
    rows = [
        (tuple(g), b, 1e-9 * (abs(b) + sum(map(abs, g)) + 1e-300))
        for g, b in zip(REGION["G"], REGION["h"], strict=False)
    ]
    measured = [(tuple(w), rows[k][1], rows[k][2]) for k, w in REGION["measured"]]
    return rows, measured, numpy.array(REGION["G"]), numpy.array(REGION["h"])


def _in_region(x, yd, rows):
    """Whether the estimate x lies in the region (the projection then leaves it) and whether
    the measured outputs y - D u satisfy the rows they decide."""
    state_rows, measured, _, _ = rows
    scale = max(map(abs, x), default=0.0)
    inside = all(sum(map(_mul, g, x)) - b >= -t * (1.0 + scale) for g, b, t in state_rows)
    seen = all(
        sum(map(_mul, w, yd)) - b >= -t * (1.0 + max(map(abs, yd), default=0.0))
        for w, b, t in measured
    )
    return inside, seen


def _projected(x, rows):
    """x projected onto the region (the Euclidean projection: a clamp for a box)."""
    return project_polyhedron(x, rows[2], rows[3]).tolist()


#: The residual families of the streaming detector's alarms, in the order of ``fired``.
ALARM_FAMILIES = ("earrs", "iearrs", "arrs")


def _family_thresholds(given):
    """The thresholds of each family of ALARM_FAMILIES (an array over its rows: ROWS, or
    ARR_ROWS for the ARRs; or None): from a mapping kind -> (a mapping row -> threshold, or a
    sequence over the rows), where a row without a value never alarms, or from a sequence
    over ROWS, the EARRs' thresholds."""
    found: dict[str, Any] = dict.fromkeys(ALARM_FAMILIES)
    if given is None:
        return found
    if not hasattr(given, "items"):
        given = {"earrs": given}
    unknown = [kind for kind in given if kind not in ALARM_FAMILIES]
    if unknown:
        raise ValueError(
            f"thresholds: unknown residual kind {unknown[0]!r}; expected "
            f"{', '.join(ALARM_FAMILIES)}"
        )
    for kind in ALARM_FAMILIES:
        values = given.get(kind)
        rows = ARR_ROWS if kind == "arrs" else ROWS
        if values is None or (hasattr(values, "items") and not values):
            continue
        if hasattr(values, "items"):
            strangers = [row for row in values if row not in rows]
            if strangers:
                raise ValueError(
                    f"thresholds.{kind}: unknown row {strangers[0]!r}; the rows are "
                    f"{', '.join(rows)}"
                )
            values = [values.get(row, numpy.inf) for row in rows]
        array = numpy.asarray(values, dtype=float).reshape(-1)
        if array.shape != (len(rows),) or numpy.isnan(array).any():
            raise ValueError(
                f"thresholds.{kind}: expected {len(rows)} numbers (rows "
                f"{', '.join(rows)}), found {values!r}"
            )
        found[kind] = array
    return found


class _EvaluationWindow:
    """J_L (52) of one family's residuals (``rows`` of them) sample by sample or by blocks:
    over the last ``samples`` samples from sample ``t0``, in blocks of ``samples`` squares
    (values and NaN flags per row), each window the end of one block plus the start of the
    next (the scheme of :func:`evaluation_function`)."""

    def __init__(self, rows, samples, t0, dt):
        self.rows, self.samples, self.t0, self.dt = rows, samples, t0, dt
        self._block = []  # this block's rows: squares (NaN as 0), then NaN flags (0 or 1)
        self._prefix = [0.0] * (2 * rows)
        self._suffix = [(0.0,) * (2 * rows)] * (samples + 1)  # of the previous block
        self._previous: Any = None  # the previous block's rows (an array), None before one
        self._clean = [0.0] * rows  # the flags of a row without NaN

    def step(self, k, r):
        """J_L of this sample: this block's sum so far plus the previous block's from the
        window's start."""
        L, rows = self.samples, self.rows
        if k < self.t0:
            return [_NAN] * rows
        j = (k - self.t0) % L
        squares = [v * v * self.dt for v in r]
        total = sum(squares)
        if total == total:  # no NaN
            values = squares + self._clean
        else:
            values = [0.0 if s != s else s for s in squares] + [float(s != s) for s in squares]
        self._prefix = values if j == 0 else list(map(_add, self._prefix, values))
        self._block.append(values)
        J = [_NAN] * rows
        if k - self.t0 + 1 >= L:
            whole = list(map(_add, self._prefix, self._suffix[j + 1]))
            if any(whole[rows:]):
                J = [
                    _math.sqrt(s) if m == 0 else _NAN
                    for s, m in zip(whole, whole[rows:], strict=False)
                ]
            else:
                J = list(map(_math.sqrt, whole[:rows]))
        if j == L - 1:  # the block is complete: its suffix sums serve the next block
            self._previous = numpy.array(self._block)
            self._suffix = _suffix_sums(self._previous[None], 1)[0].tolist()
            self._block = []
        return J

    def block(self, K, r):
        """J_L of a block (as `step` sample by sample), and the state after it."""
        n, L, rows = len(r), self.samples, self.rows
        J = numpy.full((n, rows), numpy.nan)
        first = max(self.t0 - K, 0)  # the block's first row from t0 on
        if first >= n:
            return J
        squares = r[first:] * r[first:] * self.dt
        missing = numpy.isnan(squares)
        values = numpy.hstack([numpy.where(missing, 0.0, squares), missing.astype(float)])
        past = [] if self._previous is None else [self._previous]
        past.append(numpy.array(self._block, dtype=float).reshape(-1, 2 * rows))
        stored = numpy.concatenate([*past, values])  # from the start of a block
        before = len(stored) - len(values)
        blocks = _blocks(stored, L)
        prefix, suffix = numpy.cumsum(blocks, axis=1), _suffix_sums(blocks, 1)
        previous = numpy.concatenate([numpy.zeros_like(suffix[:1]), suffix[:-1]])
        b, j = numpy.divmod(before + numpy.arange(len(values)), L)
        whole = prefix[b, j] + previous[b, j + 1]
        full = (K + first + numpy.arange(len(values)) - self.t0 + 1 >= L)[:, None]
        with numpy.errstate(invalid="ignore"):
            J[first:] = numpy.where(
                full & (whole[:, rows:] == 0), numpy.sqrt(whole[:, :rows]), numpy.nan
            )
        complete, rest = divmod(len(stored), L)
        self._block = stored[complete * L :].tolist()
        if rest:
            self._prefix = prefix[complete, rest - 1].tolist()
        if complete:
            self._previous = stored[(complete - 1) * L : complete * L]
            self._suffix = suffix[complete - 1].tolist()
        return J


class Detector:
    """A streaming fault detector: feed one sample (y, u) at a time with `step`, or a block of
    recorded samples with `run` (the same numbers; the two may be mixed).

    The observer x_hat' = A x_hat + B u + phi(x_hat, u) + L (y - C x_hat - D u) advances to
    each sample from the last by the exact discretisation of its linear part A - L C, the
    rest taken linear over the period (the trapezoid rule on y, Heun's predictor-corrector on
    phi, u held or linear as detection.input_hold says: see `_observer_setup`), second order
    in dt and stable for any dt when A - L C is (the constructor checks it: see
    `stability_problem`). Each step returns the output error e = y - C x_hat - D u of the
    sample (x_hat at the sample, from y and u up to it), the EARRs (same derivative estimator
    as the batch `earrs`), J_L of the EARRs over the last `samples` samples (from sample t0),
    the sliding-window IEARRs over `window` samples in the detector's form (the exact form
    adds the window integral of Psi(y) - Psi(y - e)), J_L of the IEARRs, and each family's
    alarms J_L > its thresholds (`thresholds`, `iearr_thresholds`) and which fired. J_L and
    the IEARR cost constant work per sample: each window is the end of one block of samples
    plus the start of the next, both summed within their block (the scheme of the batch
    `evaluation_function`), so nothing drifts however long the run. Per sample the detector
    computes with Python floats (numpy's per-call overhead dominates on a few values). With
    ARR thresholds or adaptive ARR thresholds (see `_arr_setup`, argument `arrs`) it also
    streams the ARRs (key arr), their J_L (J_arr) and alarms (alarm_arr, the third family of
    `fired`), and with adaptive thresholds the adaptive alarm |r| > a(t) + m(t) (arr_bound,
    alarm_arr_adaptive, fired_arr_adaptive).
    """

    _chunk = 1 << 15  # samples `run` takes at a time (bounded memory; each continues the state)

    def __init__(
        self,
        dt=None,
        gain=None,
        params=None,
        x_hat0=None,
        samples=None,
        t0=None,
        window=None,
        thresholds=None,
        form=None,
        calibration=None,
        arrs=None,
    ):
        if "detector" not in FEATURES:
            raise ValueError(f"model {MODEL!r} has no EARRs")
        if form not in (None, "linear", "exact"):
            raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
        # defaults: the arguments, then a calibration file, then the model's detection section
        settings: dict[str, Any] = dict(DETECTION, form="linear")
        if calibration is not None:
            record = load_calibration(calibration)
            settings.update(
                {
                    k: v
                    for k, v in record.items()
                    if k in ("dt", "t0", "L_w", "T", "thresholds", "form")
                }
            )
            if form is not None and form != settings["form"] and thresholds is None:
                raise ValueError(
                    f"{calibration}: thresholds for the {settings['form']} form, "
                    f"not the {form} form (calibrate with --form {form})"
                )
        form = settings["form"] if form is None else form
        dt = settings["dt"] if dt is None else dt
        if dt is None:
            raise ValueError("dt is needed (argument, calibration or detection.dt)")
        samples = settings["L_w"] or 1000 if samples is None else samples
        t0 = settings["t0"] if t0 is None else t0
        if window is None and settings["T"]:
            window = round(settings["T"] / float(dt))
        if x_hat0 is None:
            x_hat0 = settings.get("x_hat0")
        families = _family_thresholds(settings["thresholds"] if thresholds is None else thresholds)
        dt = float(dt)
        if not (dt > 0 and numpy.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, found {dt}")
        self.params = _params(params)
        n, p = len(STATES), len(OUTPUTS)
        gain = OBSERVER_GAIN if gain is None else gain
        if gain is None:
            raise ValueError("no observer gain: give gain= or compile with an observer section")
        self.L = numpy.asarray(gain, dtype=float).reshape(n, p)
        self.A, self.C, self.D = linear_part(params)
        lyapunov = None if OBSERVER_P is None else numpy.array(OBSERVER_P, dtype=float)
        self.Phi, self.Gamma, self.Gamma1, unstable = stability_problem(
            self.A - self.L @ self.C, dt, lyapunov, OBSERVER_BETA
        )
        if unstable is not None:
            raise ValueError(unstable)
        self.dt, self.samples, self.t0, self.form = dt, int(samples), int(t0), form
        #: How u varies over a sample period: "zoh" (held) or "foh" (linear).
        self.input_hold = settings.get("input_hold") or "foh"
        self.k = 0  # samples taken
        self._outputs = self.C.tolist()
        self._feedthrough = self.D.tolist() if self.D.any() else None  # None: D u = 0
        self._f = _state_derivative_point(self.params)
        self._observer_setup()
        self.x_hat = numpy.zeros(n) if x_hat0 is None else x_hat0
        self._y_shape, self._u_shape = (p,), (len(INPUTS),)
        self._kernel, self._slots, _ = _earr_table(form)
        point = _earr_linear_point if form == "linear" else _earr_exact_point
        self._point = point(self.params)
        #: the alarm thresholds of the EARRs', the IEARRs' and the ARRs' J_L (one per row),
        #: or None
        self.thresholds, self.iearr_thresholds = families["earrs"], families["iearrs"]
        self.arr_thresholds = families["arrs"]
        self.window: Any = None if window is None else int(window)
        if self.iearr_thresholds is not None and self.window is None:
            raise ValueError("IEARR thresholds need an IEARR window (window= or detection.T)")
        self._psi_slots: Slots = ()
        self._psi_point: Any = None
        if self.window is not None:
            self._window_setup(form, dt, p)
        self._arr_setup(arrs)
        self._limits: Any = None  # the thresholds of the families as floats, for `step`
        limits = (self.thresholds, self.iearr_thresholds, self.arr_thresholds)
        if any(a is not None for a in limits):
            self._limits = [None if a is None else a.tolist() for a in limits]
        slots = self._slots + self._psi_slots + self._arr_slots
        if any(kind == "integral" for kind, _, _ in slots):
            raise ValueError(
                f"model {MODEL!r}: the detector cannot stream an EARR that holds an integral"
            )
        # the derivative estimator: the last `depth` samples of each signal, newest first
        self._estimator = _derivative_estimator()
        spans = [len(derivative_weights(o, self._estimator)) for _, _, o in slots if o > 0]
        self._depth = max([*spans, 2])
        sources = {
            **{name: (0, j) for j, name in enumerate(OUTPUTS)},
            **{"e_" + name: (1, j) for j, name in enumerate(OUTPUTS)},
            **{name: (2, j) for j, name in enumerate(SIGNAL_INPUTS)},
        }
        used = sorted({name for kind, name, _ in slots if kind == "signal"})
        unknown = [name for name in used if name not in sources]
        if unknown:
            raise ValueError(f"signal {unknown[0]!r} is needed but was not given")
        self._history: dict[str, _deque[float]] = {
            name: _deque(maxlen=self._depth) for name in used
        }
        self._sources = [(name, self._history[name]) + sources[name] for name in used]
        self._clock = _deque([0.0], maxlen=1)  # the time slot: t = k dt, as the observer's
        self._plans = [self._plan(self._slots), self._plan(self._psi_slots)]
        self._plans.append(self._plan(self._arr_slots))
        # J_L of each family's residuals, from sample t0 over `samples` samples
        self._jl = _EvaluationWindow(len(ROWS), self.samples, self.t0, dt)
        self._jl_iearr: Any = None
        if self.window is not None:
            self._jl_iearr = _EvaluationWindow(len(ROWS), self.samples, self.t0, dt)

    def _arr_setup(self, arrs):
        """The streamed ARR family: the ARRs r and their J_L (from sample t0 over `samples`,
        alarmed against `arr_thresholds`), and with adaptive thresholds a(t) and noise margins
        m(t) the adaptive alarm |r| > a(t) + m(t) (no calibration: the bound comes from the
        declared uncertainty and noise). ``arrs``: None streams them when the module has
        adaptive thresholds or ARR thresholds are given, True requires them, False leaves
        them out."""
        self._arr_slots: Slots = ()
        self._arr_point: Any = None
        self._jl_arr: Any = None
        adaptive = "arr_thresholds" in FEATURES
        given = self.arr_thresholds is not None
        if arrs is False or (arrs is None and not (adaptive or given)):
            self.arr_thresholds = None  # not streamed: no ARR alarms
            return
        if not ARR_ROWS or _ARRS_INTEGRANDS or (adaptive and _ARR_THRESHOLDS_INTEGRANDS):
            if arrs is None:  # thresholds of a calibration, say, for ARRs it cannot stream
                self.arr_thresholds = None
                return
            raise ValueError(
                f"model {MODEL!r}: the detector cannot stream its ARRs (none, or one holds "
                "an integral)"
            )
        self._arr_slots = _ARRS_SLOTS + (_ARR_THRESHOLDS_SLOTS if adaptive else ())
        self._arr_split = len(_ARRS_SLOTS)
        bounds = _arr_thresholds_point(self.params) if adaptive else None
        self._arr_point = (_arrs_point(self.params), bounds)
        self._jl_arr = _EvaluationWindow(len(ARR_ROWS), self.samples, self.t0, self.dt)

    def _arr_sample(self):
        """The ARR family at this sample (floats; NaN raises no alarm)."""
        values = self._values(self._plans[2])
        split, rows = self._arr_split, len(ARR_ROWS)
        r_point, a_point = self._arr_point
        r = _point_or_array(r_point, _arrs, values[:split], self.params)
        result: dict[str, Any] = {"arr": numpy.array(r, dtype=float)}
        result["J_arr"] = numpy.array(self._jl_arr.step(self.k, r))
        if a_point is not None:
            am = _point_or_array(a_point, _arr_thresholds, values[split:], self.params)
            bound = [a + m for a, m in zip(am[:rows], am[rows:], strict=True)]
            alarm = [abs(v) > b for v, b in zip(r, bound, strict=True)]
            result["arr_bound"] = numpy.array(bound, dtype=float)
            result["alarm_arr_adaptive"] = numpy.array(alarm)
            result["fired_arr_adaptive"] = any(alarm)
        return result

    def _arr_block(self, signals, t, n):
        """The ARR family over a block (as `_arr_sample` sample by sample)."""
        slots, split, rows = self._arr_slots, self._arr_split, len(ARR_ROWS)
        r = _arrs(self._block_columns(slots[:split], signals, t, n), self.params)
        result = {"arr": r, "J_arr": self._jl_arr.block(self.k, r)}
        if self._arr_point[1] is not None:
            am = _arr_thresholds(self._block_columns(slots[split:], signals, t, n), self.params)
            bound = am[:, :rows] + am[:, rows:]
            with numpy.errstate(invalid="ignore"):
                alarm = numpy.abs(r) > bound
            result["arr_bound"] = bound
            result["alarm_arr_adaptive"] = alarm
            result["fired_arr_adaptive"] = alarm.any(axis=1)
        return result

    def _observer_setup(self):
        """The observer's update in floats. Over the period from the last sample to this one
        the forcing w = f(P x_hat, u, t) - A P x_hat + L (y - D u) of x_hat' = (A - L C) x_hat
        + w goes linearly from w0 to w1 (P the projection into the operating region REGION,
        the identity without one): x_hat1 = Phi x_hat0 + Gamma w0 + Gamma1 (w1 - w0),
        exact for the linear part and for y linear over the period (the trapezoid rule on
        y). w1 reads x_hat1 through phi: a predictor x_p = Phi x_hat0 + Gamma w0 + Gamma1 L
        (yd1 - yd0), phi held, gives w1 at P x_p (Heun's predictor-corrector: both steps
        second order). u over the period is held at the last sample's value (input_hold
        zoh: u and D u in w1 are u0) or linear to this sample's (foh). One row per state
        over (x_hat0, w0, yd1 - yd0) for x_p, over (x_hat0, w0, f(P x_p, u1), P x_p, yd1)
        for x_hat1, and over (f, P x_hat, yd) for w; `outside` counts the samples whose
        estimate, or the measured outputs, left the region. When phi reads no state
        (PHI_READS_STATE), w = f(0, u, t) + L (y - D u) does not depend on x_hat: no predictor,
        and the update, over (x_hat0, w0, f(0, u1, t1), yd1), is exact for w linear over the
        period (with foh the same f serves as the next period's w0)."""
        n, ramp = len(STATES), self.Gamma1
        self._affine = not PHI_READS_STATE
        self._zero = [0.0] * n
        if self._affine:  # over (x_hat0, w0, f(0, u1, t1), yd1); w = f + L yd
            self._correct = numpy.hstack(
                [self.Phi, self.Gamma - ramp, ramp, ramp @ self.L]
            ).tolist()
            self._forcing = self.L.tolist()
        else:
            self._predict = numpy.hstack([self.Phi, self.Gamma, ramp @ self.L]).tolist()
            self._correct = numpy.hstack(
                [self.Phi, self.Gamma - ramp, ramp, -ramp @ self.A, ramp @ self.L]
            ).tolist()
            self._forcing = numpy.hstack([numpy.eye(n), -self.A, self.L]).tolist()
        self._x: list[float] = []  # x_hat at the last sample (set with x_hat)
        self._w: Any = None  # the forcing at the last sample; None before the first
        self._last: Any = None  # its y - D u, u and t
        self._region = _region_rows()
        self.outside = 0

    def _measured(self, y, u):
        """y - D u of one sample (floats)."""
        if self._feedthrough is None:
            return y
        return [v - sum(map(_mul, row, u)) for v, row in zip(y, self._feedthrough, strict=True)]

    def _derivative(self, x, u, t):
        try:
            return self._f(*x, *u, t)
        except (ZeroDivisionError, OverflowError):  # this sample with numpy's rules
            return _point_or_array(self._f, _state_derivative, (*x, *u, t), self.params)

    def _observe(self, y, u, t):
        """Take one sample into the observer: x_hat advanced to it (the first sample keeps
        x_hat0), then the forcing at it kept for the next period. Returns y - D u of the
        sample and whether it left the operating region."""
        x = self._x
        if self._w is not None:
            yd0, u0, _ = self._last
            ur = u0 if self.input_hold == "zoh" else u
            ydr = self._measured(y, ur)
            if self._affine:  # the forcing does not read the estimate: f(0, u, t)
                f1 = self._derivative(self._zero, ur, t)
                state = (*x, *self._w, *f1, *ydr)
                reuse = f1 if ur is u else None  # foh: the same f(0, u1, t1)
            else:
                known = (*x, *self._w, *map(_sub, ydr, yd0))
                xp = [sum(map(_mul, row, known)) for row in self._predict]
                if self._region is not None and not _in_region(xp, ydr, self._region)[0]:
                    xp = _projected(xp, self._region)
                state = (*x, *self._w, *self._derivative(xp, ur, t), *xp, *ydr)
            x = self._x = [sum(map(_mul, row, state)) for row in self._correct]
        else:
            reuse = None
        yd = self._measured(y, u)
        outside = self._keep_forcing(yd, u, t, reuse if self._affine else None)
        return yd, outside

    def _keep_forcing(self, yd, u, t, f=None):
        """w = f(P x_hat, u, t) - A P x_hat + L yd at x_hat, kept with (yd, u, t) for the next
        period (`f`: f(0, u, t) when the caller has it and the forcing reads no state);
        whether x_hat or yd left the region."""
        x, outside = self._x, False
        if self._region is not None:
            inside, seen = _in_region(x, yd, self._region)
            outside = not (inside and seen)
            x = x if inside or self._affine else _projected(x, self._region)
        if self._affine:  # w = f(0, u, t) + L yd
            f = self._derivative(self._zero, u, t) if f is None else f
            self._w = [sum(map(_mul, row, yd), a) for a, row in zip(f, self._forcing, strict=True)]
        else:
            state = (*self._derivative(x, u, t), *x, *yd)
            self._w = [sum(map(_mul, row, state)) for row in self._forcing]
        self._last = (yd, u, t)
        return outside

    def _window_setup(self, form, dt, p):
        """The sliding IEARR's tables: the weights w(q) = sum_m c[i, j, m] q^m (q = sigma / dt)
        of each window column, rewritten for the two parts of a window that starts in one
        block of W + 1 samples and ends in the next."""
        rows = len(ROWS)
        if self.window < 1 or "iearrs_window" not in FEATURES:
            raise ValueError("window needs at least 1 sample and a model with IEARRs")
        T = numpy.array([[self.window * dt]])
        if form == "exact":  # columns z = (e, Psi(y) - Psi(y - e) per row)
            if "detector_window_exact" not in FEATURES:
                raise ValueError(
                    f"model {MODEL!r}: the exact sliding IEARR cannot be "
                    "streamed (a weight is not a polynomial in sigma or the "
                    "nonlinear term holds an integral); use form='linear'"
                )
            degree, width = EXACT_WINDOW_DEGREE, p + rows
            c = _exact_window_poly(T, self.params)[0].reshape(rows, width, degree + 1)
            bound = _exact_window_boundary(T, self.params)[0].reshape(rows, p)
            self._psi_slots = _PSI_DIFFERENCE_SLOTS
            self._psi_point = _psi_difference_point(self.params)
            constant = (
                ()
                if self._psi_slots
                else _point_or_array(self._psi_point, _psi_difference, (), self.params)
            )
            if constant and all(v == 0 for v in constant):  # a linear plant: Psi = 0
                width, c, self._psi_point = p, c[:, :p], None  # columns of zeros dropped
        else:  # columns z = e
            degree, width = WINDOW_DEGREE, p
            c = _window_poly(T, self.params)[0].reshape(rows, p, degree + 1)
            bound = _window_boundary(T, self.params)[0].reshape(rows, p)
        W = self.window
        powers = numpy.arange(degree + 1)
        c = c * (dt**powers)  # in powers of q
        local = numpy.arange(W + 1, dtype=float)
        # the window ending at local index j of a block: local 0 .. j of this block, at
        # q = l + W - j, and l = j + 1 .. W of the previous one, at q = (W - j - 1) - (W - l)
        ahead, behind = W - local, W - local - 1
        binomial = [[float(_math.comb(m, i)) for i in range(degree + 1)] for m in range(degree + 1)]
        prefix = numpy.zeros((W + 1, degree + 1, degree + 1))
        suffix = numpy.zeros((W + 1, degree + 1, degree + 1))
        for m in range(degree + 1):
            for i in range(m + 1):
                prefix[:, m, i] = binomial[m][i] * ahead ** (m - i)
                suffix[:W, m, i] = binomial[m][i] * behind[:W] ** (m - i) * (-1.0) ** i
        # w(q) = sum_i H[j, row, i, column] l^i over each part; moments are flattened as
        # (i, column), index f = i * width + column
        Hp = numpy.einsum("rcm,jmi->jric", c, prefix).reshape(W + 1, rows, -1)
        Hs = numpy.einsum("rcm,jmi->jric", c, suffix).reshape(W + 1, rows, -1)
        self._Hp = numpy.ascontiguousarray(Hp.transpose(2, 1, 0))  # (f, row, j)
        self._Hs = numpy.ascontiguousarray(Hs.transpose(2, 1, 0))
        # the trapezoid's ends: -w(0) z[k - W] / 2 and -w(W) z[k] / 2, per row over
        # (z[k - W], z[k]); with dt and the boundary terms in e (the first p columns of z[k])
        last = 0.0
        for m in range(degree + 1):
            last = last + c[:, :, m] * float(W) ** m
        ends = numpy.hstack([-0.5 * c[:, :, 0], -0.5 * last])
        self._ends = dt * ends
        self._ends[:, width : width + p] += bound
        # per position j and row: the weights of (prefix moments, z[k - W], z[k])
        self._coefficients = numpy.concatenate(
            [dt * Hp, numpy.broadcast_to(self._ends, (W + 1, rows, 2 * width))], axis=2
        ).tolist()
        # l^i for the prefix moments and (W - l)^i for the suffix ones, per (f, l)
        self._powers = numpy.repeat(local[None, :] ** powers[:, None], width, axis=0)
        self._reversed = numpy.repeat(ahead[None, :] ** powers[:, None], width, axis=0)
        self._power_rows = self._powers.T.tolist()
        # row i reads every output's error and its own nonlinear term
        self._reads = [tuple(range(p)) + ((p + i,) if width > p else ()) for i in range(rows)]
        self._width, self._degree1 = width, degree + 1
        self._z_block: list[Any] = [None] * (W + 1)  # raw columns z of this block
        self._z_flags = [False] * (W + 1)  # whether each holds a NaN
        self._z_previous: Any = None  # of the previous block
        self._z_previous_flags: Any = None
        self._z_prefix = [0.0] * (width * (degree + 1))
        self._z_behind = [[0.0] * rows] * (W + 1)  # the previous block's part, by position
        self._dt_Hp, self._dt_Hs = dt * self._Hp, dt * self._Hs
        self._z_nans = [0] * width  # NaN samples per column in the last W + 1
        self._z_holds = False  # any of them

    @property
    def x_hat(self):
        """The observer's state estimate at the last sample taken (before the first, the
        initial estimate)."""
        return numpy.array(self._x)

    @x_hat.setter
    def x_hat(self, value):
        self._x = numpy.asarray(value, dtype=float).reshape(len(STATES)).tolist()
        if self._w is not None:  # the forcing at the last sample, at the new estimate
            self._keep_forcing(*self._last)

    def _plan(self, slots):
        """Per slot: (history, weights or None for the sample itself, the samples the
        estimate needs, dt^order)."""
        plan: list[tuple[Any, ...]] = []
        for kind, name, order in slots:
            if kind == "time":
                plan.append((self._clock, None, 1, 1.0))
            elif kind == "step":
                plan.append(((self.dt,), None, 1, 1.0))
            else:
                weights = (
                    tuple(derivative_weights(order, self._estimator).tolist())
                    if order > 0
                    else None
                )
                span = 1 if weights is None else len(weights)
                plan.append((self._history[name], weights, span, self.dt**order))
        return plan

    def _values(self, plan):
        """The slot values of this sample (the batch estimator's sums, in the order of the
        weights)."""
        if self.k + 1 >= self._depth:  # every estimate has its samples
            return [
                history[0] if weights is None else sum(map(_mul, history, weights)) / scale
                for history, weights, _, scale in plan
            ]
        k = self.k
        return [
            history[0]
            if weights is None
            else _NAN
            if k + 1 < span
            else sum(map(_mul, history, weights)) / scale
            for history, weights, span, scale in plan
        ]

    def step(self, y, u=None):
        """Take one sample: y (len(OUTPUTS),), u (len(INPUTS),) -> a dict with e, r, J,
        (with a window) iearr and J_iearr, and (with thresholds) alarm, alarm_iearr and
        fired (per family of ALARM_FAMILIES)."""
        y = _floats(y, self._y_shape)
        u = [] if u is None else _floats(u, self._u_shape)
        if len(y) != len(OUTPUTS):
            raise ValueError(f"y needs {len(OUTPUTS)} values ({', '.join(OUTPUTS)})")
        if len(u) != len(INPUTS):
            raise ValueError(f"u needs {len(INPUTS)} values ({', '.join(INPUTS)})")
        if not all(map(_math.isfinite, y + u)):
            raise ValueError("y and u must be finite")
        t = self.k * self.dt
        yd, outside = self._observe(y, u, t)
        x = self._x
        e = [v - sum(map(_mul, row, x)) for v, row in zip(yd, self._outputs, strict=False)]
        signals = (y, e, u)
        for _, history, source, j in self._sources:
            history.appendleft(signals[source][j])
        self._clock.append(t)
        values = self._values(self._plans[0])
        try:
            r = self._point(*values)
        except (ZeroDivisionError, OverflowError):
            r = _point_or_array(self._point, self._kernel, values, self.params)
        J, J_iearr = self._jl.step(self.k, r), None
        result: dict[str, Any] = {
            "e": numpy.array(e),
            "r": numpy.array(r, dtype=float),
            "J": numpy.array(J),
        }
        if self.window is not None:
            z = e
            if self._psi_point is not None:
                z = e + list(
                    _point_or_array(
                        self._psi_point, _psi_difference, self._values(self._plans[1]), self.params
                    )
                )
            iearr = self._iearr(z)
            J_iearr = self._jl_iearr.step(self.k, iearr)
            result["iearr"] = numpy.array(iearr)
            result["J_iearr"] = numpy.array(J_iearr)
        if self._arr_point is not None:
            result.update(self._arr_sample())
        if self._limits is not None:  # the alarms in floats (as `_alarms` on arrays)
            fired = [False, False, False]
            J_arr = result["J_arr"].tolist() if "J_arr" in result else None
            for family, (values, limits) in enumerate(
                zip((J, J_iearr, J_arr), self._limits, strict=True)
            ):
                if limits is not None:
                    flags = list(map(_gt, values or (), limits))
                    result[("alarm", "alarm_iearr", "alarm_arr")[family]] = numpy.array(flags)
                    fired[family] = any(flags)
            result["fired"] = numpy.array(fired)
        if self._region is not None:
            result["outside"] = outside
            self.outside += outside
        self.k += 1
        return result

    def _alarms(self, result):
        """The alarms of each family with thresholds (J_L above them; NaN raises none) and
        which families fired, in the order of ALARM_FAMILIES (a sample, or rows of a block)."""
        fired = []
        for family, J, limits in (
            ("alarm", "J", self.thresholds),
            ("alarm_iearr", "J_iearr", self.iearr_thresholds),
            ("alarm_arr", "J_arr", self.arr_thresholds),
        ):
            if limits is None:
                fired.append(numpy.zeros(result["J"].shape[:-1], dtype=bool))
            else:
                result[family] = result[J] > limits
                fired.append(result[family].any(axis=-1))
        result["fired"] = numpy.stack(fired, axis=-1)

    def _iearr(self, z):
        """The sliding IEARR from the window's columns z (e, then the nonlinear terms of the
        exact form): moments sum_l l^i z[l] of this block so far and sum_l (W - l)^i z[l] of
        the previous block from the window's start, weighted; NaN samples are counted (a
        row is NaN while its window holds one) and summed as zeros."""
        W, k, rows = self.window, self.k, len(ROWS)
        j = k % (W + 1)
        total = sum(z)
        nan = total != total and any(v != v for v in z)
        leaving = self._z_previous is not None and self._z_previous_flags[j]
        if nan or leaving:
            nans = self._z_nans
            for column, v in enumerate(z):
                nans[column] += v != v
            for column, v in enumerate(self._z_previous[j] if leaving else ()):
                nans[column] -= v != v
            self._z_holds = any(nans)
        self._z_block[j], self._z_flags[j] = z, nan
        z0 = [0.0 if v != v else v for v in z] if nan else z
        terms = map(_mul, self._power_rows[j], z0 * self._degree1)
        self._z_prefix = list(terms) if j == 0 else list(map(_add, self._z_prefix, terms))
        out = [_NAN] * rows
        if k >= W:
            first = self._z_block[0] if j == W else self._z_previous[j + 1]  # z[k - W]
            if self._z_holds:
                first = [0.0 if v != v else v for v in first]
            vector = self._z_prefix + first + z0
            for i, (weights, behind) in enumerate(
                zip(self._coefficients[j], self._z_behind[j], strict=False)
            ):
                if self._z_holds and any(self._z_nans[c] for c in self._reads[i]):
                    continue
                out[i] = sum(map(_mul, weights, vector)) + behind
        if j == W:  # the block is complete: its suffix moments serve the next block
            self._z_previous, self._z_block = self._z_block, [None] * (W + 1)
            self._z_previous_flags, self._z_flags = self._z_flags, [False] * (W + 1)
            block = numpy.nan_to_num(numpy.array(self._z_previous, dtype=float), nan=0.0)
            self._z_behind = self._behind(self._suffix_moments(block.T[:, None, :])[:, 0])
        return out

    def _suffix_moments(self, blocks):
        """sum over l >= s of (W - l)^i z[l], s = 0 .. W + 1, for blocks (column, block, l)
        of the window columns (NaN as zero) -> (f, block, s)."""
        repeated = numpy.tile(blocks, (self._degree1, 1, 1))
        return _suffix_sums(repeated * self._reversed[:, None, :], 2)

    def _behind(self, suffix):
        """The previous block's part of each row's window integral at each position j of
        this block, from its suffix moments (f, s): dt sum_f Hs[f, row, j] suffix[f, j + 1]."""
        return [
            list(v)
            for v in zip(
                *(_dots(self._dt_Hs[:, i], suffix[:, 1:]).tolist() for i in range(len(ROWS))),
                strict=False,
            )
        ]

    def run(self, y, u=None):
        """Take a block of recorded samples: y (n, len(OUTPUTS)), u (n, len(INPUTS)) -> a dict
        of arrays with one row per sample: e, r, J, (with a window) iearr and J_iearr,
        (with thresholds) alarm, alarm_iearr and fired, the
        numbers `step` gives sample by sample. Only the observer runs sample by sample; the
        rest is vectorised over the block. The detector continues from its state and keeps
        it: run(block1) then run(block2) is stepping through both."""
        y = _columns(y, len(OUTPUTS), "y", OUTPUTS)
        u = _inputs(u, INPUTS, len(y))
        chunk = self._chunk
        parts = [self._run(y[s : s + chunk], u[s : s + chunk]) for s in range(0, len(y), chunk)]
        return {key: numpy.concatenate([part[key] for part in parts]) for key in parts[0]}

    def _run(self, y, u):
        n, K = len(y), self.k
        t = (K + numpy.arange(n)) * self.dt
        # what does not depend on x_hat first, over the block; then the observer, sample by
        # sample, keeping x_hat before each sample
        states = self._trajectory(y.tolist(), u.tolist(), t.tolist())
        states = numpy.array(states).reshape(n, len(STATES)).T
        e = numpy.column_stack(
            [y[:, j] - _dots(row, states) for j, row in enumerate(self._outputs)]
        )
        if self._feedthrough is not None:
            e = e - numpy.column_stack([_dots(row, u.T) for row in self._feedthrough])
        # each signal with the samples before the block that the estimator needs
        signals = {}
        for name, history, source, j in self._sources:
            past = list(history)[::-1]
            signals[name] = (len(past), numpy.concatenate([past, (y, e, u)[source][:, j]]))
        r = self._kernel(self._block_columns(self._slots, signals, t, n), self.params)
        result: dict[str, Any] = {"e": e, "r": r, "J": self._jl.block(self.k, r)}
        if self.window is not None:
            z = e
            if self._psi_point is not None:
                z = numpy.hstack(
                    [
                        e,
                        _psi_difference(
                            self._block_columns(self._psi_slots, signals, t, n), self.params
                        ),
                    ]
                )
            result["iearr"] = self._iearr_block(z)
            result["J_iearr"] = self._jl_iearr.block(self.k, result["iearr"])
        if self._arr_point is not None:
            result.update(self._arr_block(signals, t, n))
        if self._limits is not None:
            self._alarms(result)
        if self._region is not None:
            result["outside"] = numpy.array(self._flags, dtype=bool)
        for name, history, _, _ in self._sources:
            history.extendleft(signals[name][1][-self._depth :].tolist())
        self.k += n
        return result

    def _trajectory(self, y, u, t):
        """x_hat at each sample of a block (flat), from y, u and t as lists of floats; the
        flags of the samples that left the region go to self._flags."""
        states: list[float] = []
        flags: list[bool] = []
        observe, keep, flag = self._observe, states.extend, flags.append
        for yk, uk, tk in zip(y, u, t, strict=True):
            flag(observe(yk, uk, tk)[1])
            keep(self._x)
        if self._region is not None:
            self._flags = flags
            self.outside += sum(flags)
        return states

    def _block_columns(self, slots, signals, t, n):
        columns = []
        for kind, name, order in slots:
            if kind == "time":
                columns.append(t)
            elif kind == "step":
                columns.append(numpy.full(n, self.dt))
            else:
                before, values = signals[name]
                columns.append(causal_derivative(values, self.dt, order, self._estimator)[before:])
        return columns if columns else numpy.zeros((n, 0))

    def _iearr_block(self, z):
        """The sliding IEARR of a block (as `_iearr` sample by sample), and the state after."""
        n, K, W, rows = len(z), self.k, self.window, len(ROWS)
        B, width = W + 1, self._width
        past = [] if self._z_previous is None else list(self._z_previous)
        past += self._z_block[: K % B]
        raw = numpy.concatenate([numpy.array(past, dtype=float).reshape(-1, width), z])
        before = len(past)  # raw starts at the start of a block
        zeros = numpy.nan_to_num(raw, nan=0.0)
        blocks = numpy.ascontiguousarray(_blocks(zeros, B).transpose(2, 0, 1))  # (col, b, l)
        prefix = numpy.cumsum(
            numpy.tile(blocks, (self._degree1, 1, 1)) * self._powers[:, None, :], axis=2
        )  # (f, b, l)
        suffix = self._suffix_moments(blocks)  # (f, b, s)
        behind = numpy.zeros_like(prefix)  # at l: the previous block's from s = l + 1
        behind[:, 1:] = suffix[:, :-1, 1:]
        span = slice(before, before + n)
        first = numpy.concatenate([numpy.zeros((W, width)), zeros])[span].T  # z[k - W]
        last = zeros[span].T
        nans = numpy.concatenate(
            [numpy.zeros((W + 1, width)), numpy.cumsum(numpy.isnan(raw), axis=0)]
        )
        holds = nans[before + W + 1 : before + W + 1 + n] - nans[span] > 0  # in the window
        ends = numpy.vstack([first, last])
        out = numpy.full((n, rows), numpy.nan)
        for i in range(rows):  # the sums of `_iearr`, in its order
            inside = _dots(self._dt_Hp[:, i], prefix).reshape(-1)[span]
            value = (
                _dots(self._ends[i], ends, inside)
                + _dots(self._dt_Hs[:, i], behind).reshape(-1)[span]
            )
            valid = (K + numpy.arange(n) >= W) & ~holds[:, list(self._reads[i])].any(axis=1)
            out[valid, i] = value[valid]
        complete, rest = divmod(len(raw), B)
        flags = numpy.isnan(raw).any(axis=1).tolist()
        self._z_block = raw[complete * B :].tolist() + [None] * (B - rest)
        self._z_flags = flags[complete * B :] + [False] * (B - rest)
        if rest:
            self._z_prefix = prefix[:, complete, rest - 1].tolist()
        if complete:
            self._z_previous = raw[(complete - 1) * B : complete * B].tolist()
            self._z_previous_flags = flags[(complete - 1) * B : complete * B]
            self._z_behind = self._behind(suffix[:, complete - 1])
        self._z_nans = numpy.isnan(raw[-B:]).sum(axis=0).tolist()
        self._z_holds = any(self._z_nans)
        return out


def load_calibration(path):
    """Read a calibration file written by `bgc calibrate` for this model (same DIGEST)."""
    import json

    with open(path, encoding="utf-8") as handle:
        calibration = json.load(handle)
    if calibration.get("format") != "bgc-calibration/1":
        raise ValueError(f"{path}: not a bgc calibration file")
    if calibration.get("digest") != DIGEST:
        raise ValueError(
            f"{path}: calibrated for another model or version (digest "
            f"{calibration.get('digest')}, this module {DIGEST})"
        )
    return calibration


def iearrs_absolute(t, e, params=None):
    """The paper's IEARRs (47) in time from the first sample (linear form): e (n,
    len(OUTPUTS)) -> (n, len(ROWS)); each term is a coefficient times a repeated cumulative
    trapezoid integral of (t - t[0])^m e_j."""
    if "iearrs_absolute" not in FEATURES:
        raise ValueError(f"model {MODEL!r} has no IEARRs")
    t, dt = _time(t)
    e = _columns(e, len(OUTPUTS), "e", OUTPUTS, len(t))
    coefficients = _absolute_coefficients(numpy.zeros((1, 0)), _params(params))[0]
    return _absolute_iearr(t, dt, e, _ABSOLUTE_TERMS, coefficients, len(ROWS))


def _absolute_iearr(t, dt, e, terms, coefficients, rows):
    """The absolute-time IEARR from its terms (row, output j, integrations p, power m) and
    their coefficients: per term, the coefficient times the p-fold cumulative trapezoid
    integral of (t - t[0])^m e_j, summed into its row -> (n, rows)."""
    local = t - t[0]
    out = numpy.zeros((len(t), rows))
    for (row, output, integrations, power), coefficient in zip(terms, coefficients, strict=True):
        values = local**power * e[:, output]
        for _ in range(integrations):
            values = cumulative_integral(values, dt)
        out[:, row] += coefficient * values
    return out


def alarms(J, thresholds):
    """Alarm flags: J_L (n, k) above the thresholds (k,); NaN samples raise no alarm."""
    J = numpy.asarray(J, dtype=float)
    thresholds = numpy.asarray(thresholds, dtype=float)
    if J.ndim != 2 or thresholds.shape != (J.shape[1],):
        raise ValueError(f"thresholds need shape ({J.shape[-1]},), found {thresholds.shape}")
    with numpy.errstate(invalid="ignore"):
        return numpy.nan_to_num(J, nan=-numpy.inf) > thresholds
