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
    if order == 0:
        return x.copy()
    weights = backward_weights(order)
    out = np.full_like(x, np.nan)
    span = len(weights)
    if len(x) >= span:
        acc = np.zeros_like(x[span - 1:])
        for i, w in enumerate(weights):
            acc += w * x[span - 1 - i: len(x) - i]
        out[span - 1:] = acc / dt**order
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
        zero = np.zeros((1, r.shape[1]))
        csum = np.cumsum(np.vstack([zero, np.where(missing, 0.0, squared[t0:])]), axis=0)
        count = np.cumsum(np.vstack([zero, missing]), axis=0)
        values = np.sqrt(csum[samples:] - csum[:-samples])
        values[count[samples:] - count[:-samples] > 0] = np.nan
        out[start:] = values
    return out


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
    if not np.allclose(steps, dt, rtol=1e-6, atol=0):
        raise ValueError("samples must be equally spaced in t")
    return dt
