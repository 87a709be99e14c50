"""Numeric helpers over sampled signals, numpy only.

This file is used by bgc's in-process residuals (:mod:`bgc.codegen.lambdified`) and copied
verbatim into every generated ``<name>_residuals.py``, so that both evaluate derivatives,
integrals and the evaluation function J_L the same way. It must import nothing but numpy and
the standard library.

Derivatives of sampled signals use one causal estimator (:func:`causal_derivative`): the
backward finite difference on the last ``order + 2`` samples, exact for polynomials of degree
``order + 1`` (error O(dt^2)); the first ``order + 1`` samples have no estimate (NaN).
Integrals are cumulative trapezoids from the first sample; sliding-window integrals are
trapezoid-weighted convolutions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def backward_weights(order: int) -> np.ndarray:
    """Weights w_i (i = 0 for the newest sample) with x^(order)(t_k) ≈ sum_i w_i x_{k-i} / dt^order.

    Fornberg's recurrence on the nodes 0, -1, ..., -(order + 1).

    Examples
    --------
    >>> backward_weights(1)
    array([ 1.5, -2. ,  0.5])
    """
    nodes = -np.arange(order + 2, dtype=float)
    n = len(nodes)
    c = np.zeros((n, order + 1))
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


def causal_derivative(x: np.ndarray, dt: float, order: int) -> np.ndarray:
    """The ``order``-th derivative of samples ``x`` (axis 0), from past samples only."""
    x = np.asarray(x, dtype=float)
    if order == 0:  # the samples themselves, read-only (no copy)
        view = x.view()
        view.flags.writeable = False
        return view
    weights = backward_weights(order)
    span = len(weights)
    out = np.empty_like(x)
    if len(x) < span:
        out[:] = np.nan
        return out
    out[: span - 1] = np.nan
    x = np.ascontiguousarray(x)  # a column of an (n, k) array: one copy, then fast slices
    n = len(x)
    # summed in place in the order of the weights (the round-off of a sum from zero), with one
    # buffer for the terms instead of a temporary per weight
    acc = out[span - 1 :]
    np.multiply(x[span - 1 :], weights[0], out=acc)
    term = np.empty_like(acc)
    for i in range(1, span):
        np.multiply(x[span - 1 - i : n - i], weights[i], out=term)
        acc += term
    acc /= dt**order
    return out


def cumulative_integral(x: np.ndarray, dt: float) -> np.ndarray:
    """∫ from the first sample, by trapezoids (axis 0)."""
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    out[1:] = np.cumsum((x[1:] + x[:-1]) * (dt / 2), axis=0)
    return out


def window_integral(x: np.ndarray, weight: np.ndarray, dt: float) -> np.ndarray:
    """∫_{t-T}^t w(s - t + T) x(s) ds, trapezoids; ``weight`` holds w at sigma = 0, dt, .., T.

    The window spans ``len(weight) - 1`` steps; the first ones are NaN until it is full.
    """
    window = len(weight) - 1
    taps = np.asarray(weight, dtype=float) * dt
    taps[0] *= 0.5
    taps[-1] *= 0.5
    out = np.full(len(x), np.nan)
    if len(x) > window:
        out[window:] = np.convolve(x, taps[::-1], mode="valid")
    return out


def evaluation_function(r: np.ndarray, dt: float, samples: int, t0: int = 0) -> np.ndarray:
    """J_L (52) per residual column: sqrt(sum over the last L_w samples of r² · dt).

    NaN before the settling sample ``t0`` and until a full window has been seen since t0;
    NaN residual samples count as missing: every window that holds one is NaN (later windows
    are not affected).
    """
    r = np.atleast_2d(np.asarray(r, dtype=float).T).T
    squared = r**2 * dt
    out = np.full_like(squared, np.nan)
    start = t0 + samples - 1
    if len(r) > start:
        missing = np.isnan(squared[t0:])
        values = np.sqrt(_window_sums(np.where(missing, 0.0, squared[t0:]), samples))
        values[_window_sums(missing.astype(float), samples) > 0] = np.nan
        out[start:] = values
    return out


def _window_sums(x: np.ndarray, width: int) -> np.ndarray:
    """Sums of ``width`` consecutive rows of nonnegative ``x`` (one per window end).

    Each window is a suffix of one block of ``width`` rows plus a prefix of the next, both
    summed within their block, so the error stays that of a sum of ``width`` terms however
    long the run (a running total minus a lagged one would lose digits after a large
    transient).
    """
    n, k = x.shape
    blocks = -(-n // width)
    padded = np.zeros((blocks * width, k))
    padded[:n] = x
    shaped = padded.reshape(blocks, width, k)
    prefix = np.cumsum(shaped, axis=1).reshape(-1, k)
    suffix = np.cumsum(shaped[:, ::-1], axis=1)[:, ::-1].reshape(-1, k)
    ends = np.arange(width - 1, n)
    sums = prefix[ends].copy()
    inner = ends % width != width - 1
    starts = ends[inner] - width + 1
    sums[inner] += suffix[starts]
    return sums


def threshold(fault_free: Sequence[np.ndarray], margin: float = 1.0) -> np.ndarray:
    """Threshold per residual: margin × sup of J_L over fault-free runs (ERRATA 10).

    ``fault_free`` is a list of J_L arrays (n_samples, n_residuals); NaNs are ignored.
    """
    stacked = np.vstack([np.atleast_2d(j) for j in fault_free])
    return margin * np.nanmax(stacked, axis=0)


def sample_step(t: np.ndarray) -> float:
    """The constant sample step of ``t`` (1-D, at least two samples, equally spaced)."""
    if t.ndim != 1 or len(t) < 2:
        raise ValueError("t must be a 1-D array of at least two samples")
    steps = np.diff(t)
    dt = float(steps.mean())
    tolerance = 1e-6 * abs(dt)  # every step within 1e-6 of the mean (two reductions, no copy)
    if not (float(steps.max()) - dt <= tolerance and dt - float(steps.min()) <= tolerance):
        raise ValueError("samples must be equally spaced in t")
    return dt


def expm(a: np.ndarray) -> np.ndarray:
    """The matrix exponential by scaling and squaring with a degree-13 Pade approximant.

    Higham's 2005 algorithm with its fixed choice for the largest scaling (numpy only; the
    tests compare it with scipy.linalg.expm).
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    if n == 0:
        return np.zeros((0, 0))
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
    norm = float(np.abs(a).sum(axis=0).max())
    squarings = max(0, int(np.ceil(np.log2(norm / 5.371920351148152)))) if norm > 0 else 0
    a = a / 2.0**squarings
    eye = np.eye(n)
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (
        a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye
    )
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    result = np.linalg.solve(v - u, v + u)
    for _ in range(squarings):
        result = result @ result
    return result


def discretise(m: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi = exp(M dt)`` and ``Gamma = integral_0^dt exp(M s) ds`` (zero-order hold).

    Exact for x' = M x + w with w constant over the step: x(t + dt) = Phi x(t) + Gamma w.
    Computed from the exponential of the block matrix [[M, I], [0, 0]] dt.
    """
    n = m.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = m * dt
    block[:n, n:] = np.eye(n) * dt
    e = expm(block)
    return e[:n, :n], e[:n, n:]


#: Largest q of the power test: Phi^(2^q) for q = 0 .. POWER_STEPS.
POWER_STEPS = 62


def decay_certified(
    a_cl: np.ndarray, gamma: np.ndarray, p: np.ndarray, beta: float, dt: float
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
    d = np.expm1(-2.0 * beta * dt) * p - (pe + pe.T + e.T @ pe)
    d = (d + d.T) / 2
    diagonal = np.diag(d).copy()
    if n == 0:
        return True
    if not np.all(np.isfinite(d)) or not np.all(diagonal > 0):
        return False
    scale = 1.0 / np.sqrt(diagonal)
    return cholesky_positive(d * np.outer(scale, scale))


def cholesky_positive(m: np.ndarray) -> bool:
    """Whether the symmetric matrix ``m`` is positive definite: a Cholesky factorisation that
    meets no pivot <= 0 (written out, the same loop as the C runtime's)."""
    n = m.shape[0]
    lower = np.zeros((n, n))
    for j in range(n):
        pivot = m[j, j] - float(lower[j, :j] @ lower[j, :j])
        if not pivot > 0:  # NaN included
            return False
        lower[j, j] = np.sqrt(pivot)
        for i in range(j + 1, n):
            lower[i, j] = (m[i, j] - float(lower[i, :j] @ lower[j, :j])) / lower[j, j]
    return True


def power_stable(phi: np.ndarray) -> bool:
    """Whether the spectral radius of ``phi`` is below 1, shown by a power ``phi^(2^q)``
    (q <= :data:`POWER_STEPS`) of infinity norm below 1 (rho^N <= ||phi^N||): a proof when True;
    False also when the powers overflow before their norm falls below 1."""
    power = np.array(phi, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is a False
        for _ in range(POWER_STEPS + 1):
            norm = float(np.abs(power).sum(axis=1).max()) if power.size else 0.0
            if not np.isfinite(norm):
                return False
            if norm < 1.0:
                return True
            power = power @ power
    return False


def stability_problem(
    a_cl: np.ndarray, dt: float, p: np.ndarray | None = None, beta: float | None = None
) -> tuple[np.ndarray, np.ndarray, str | None]:
    """``Phi, Gamma`` of :func:`discretise` for ``a_cl = A - L C`` and why the sampled observer
    cannot be accepted (None when it can): accepted when the certified decay holds at this dt
    (:func:`decay_certified`, when ``p`` and ``beta`` are given), else when :func:`power_stable`
    proves the spectral radius below 1. The generated C ``detector_init`` makes the same two
    tests in the same order."""
    phi, gamma = discretise(a_cl, dt)
    if p is not None and beta is not None and decay_certified(a_cl, gamma, p, beta, dt):
        return phi, gamma, None
    if power_stable(phi):
        return phi, gamma, None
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
    return phi, gamma, said


def project_polyhedron(
    z: Sequence[float], G: np.ndarray, h: np.ndarray, tolerance: float = 1e-12
) -> np.ndarray:
    """The Euclidean projection of ``z`` onto the polyhedron ``{x : G x >= h}``.

    Goldfarb and Idnani's dual active-set method for min ||x - z||^2 / 2 (Hessian I): start
    at z, add the most violated row, step along the direction that keeps the active rows
    satisfied, drop an active row when its multiplier reaches zero. The active rows stay
    linearly independent and the dual objective grows at every added row, so no active set
    repeats and the method ends after finitely many steps, at the exact projection (up to
    round-off). Raises ValueError for an empty polyhedron.

    Examples
    --------
    >>> project_polyhedron([0.0, 1.0], np.array([[1.0, -1.0]]), np.array([0.0]))
    array([0.5, 0.5])
    """
    x = np.array(z, dtype=float)
    G = np.asarray(G, dtype=float)
    h = np.asarray(h, dtype=float)
    rows = len(h)
    active: list[int] = []
    multipliers: list[float] = []
    norms = np.abs(G).sum(axis=1)
    for _ in range(4 * (rows + 1) ** 2 + 8):  # a guard; the method ends long before
        slack = G @ x - h
        scale = tolerance * (np.abs(h) + norms * float(np.abs(x).max(initial=0.0)) + 1.0)
        violated = slack + scale < 0
        if not violated.any():
            return x
        p = int(np.argmin(np.where(violated, slack / (norms + 1e-300), np.inf)))
        added = 0.0
        while True:
            normal = G[p]
            if active:
                N = G[active]
                r = np.linalg.solve(N @ N.T, N @ normal)
                direction = normal - N.T @ r
            else:
                r = np.zeros(0)
                direction = normal
            partial, drop = np.inf, -1
            for i, ri in enumerate(r):
                if ri > 0 and multipliers[i] / ri < partial:
                    partial, drop = multipliers[i] / ri, i
            length = float(direction @ direction)
            full = (
                -(float(normal @ x) - h[p]) / length
                if length > 1e-14 * float(normal @ normal)
                else np.inf
            )
            if not np.isfinite(partial) and not np.isfinite(full):
                raise ValueError("the region is empty")
            step = min(partial, full)
            if np.isfinite(full):
                x = x + step * direction
            multipliers = [u - step * ri for u, ri in zip(multipliers, r, strict=False)]
            added += step
            if full <= partial:
                active.append(p)
                multipliers.append(added)
                break
            del active[drop], multipliers[drop]
    raise ValueError("the projection did not converge")
