"""Frequency sweeps as test references, written with numpy and scipy's scalar search (not
:mod:`bgc.synthesis.lti`).

One batched solve and one batched SVD give the singular values of
``G(j w) = C (j w I - A)^-1 B + D`` at every frequency of a grid at once, so that a dense grid
(tens of thousands of points) costs milliseconds rather than a Python loop of SVDs.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize


def responses(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, omegas: np.ndarray
) -> np.ndarray:
    """``G(j w)`` at each frequency, stacked: shape ``(len(omegas), p, m)``.

    Parameters
    ----------
    a, b, c, d : numpy.ndarray
        The realisation, ``n x n``, ``n x m``, ``p x n``, ``p x m``.
    omegas : numpy.ndarray
        The frequencies (rad/s).

    Returns
    -------
    numpy.ndarray
        Complex, one ``p x m`` matrix per frequency.
    """
    omegas = np.asarray(omegas, dtype=float)
    n = a.shape[0]
    shifted = 1j * omegas[:, None, None] * np.eye(n) - a
    right = np.broadcast_to(b.astype(complex), (len(omegas), *b.shape))
    return c @ np.linalg.solve(shifted, right) + d


def singular_values(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, omegas: np.ndarray
) -> np.ndarray:
    """The singular values of ``G(j w)`` at each frequency, largest first in each row.

    Parameters
    ----------
    a, b, c, d : numpy.ndarray
        The realisation.
    omegas : numpy.ndarray
        The frequencies (rad/s).

    Returns
    -------
    numpy.ndarray
        Shape ``(len(omegas), min(p, m))``.
    """
    return np.linalg.svd(responses(a, b, c, d, omegas), compute_uv=False)


def sigma_max(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, omega: float) -> float:
    """The largest singular value of ``G(j omega)`` at one frequency.

    Parameters
    ----------
    a, b, c, d : numpy.ndarray
        The realisation.
    omega : float
        The frequency (rad/s).

    Returns
    -------
    float
        ``sigma_max(G(j omega))``.
    """
    return float(singular_values(a, b, c, d, np.array([omega]))[0, 0])


def sweep_peak(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, points: int = 4000
) -> float:
    """The largest singular value over 0 and a log grid from 1e-3 below the slowest pole to
    1e3 above the fastest, each of the five best grid points refined by a bounded scalar
    search between its neighbours (a lower bound of the norm: values actually attained)."""
    magnitudes = np.abs(np.linalg.eigvals(a))
    grid = np.concatenate(
        [
            [0.0],
            np.logspace(np.log10(magnitudes.min() / 1e3), np.log10(magnitudes.max() * 1e3), points),
        ]
    )

    values = singular_values(a, b, c, d, grid)[:, 0]
    best = float(values.max())
    for k in np.argsort(values)[-5:]:
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        found = scipy.optimize.minimize_scalar(
            lambda w: -sigma_max(a, b, c, d, w),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12 * max(hi, 1.0)},
        )
        best = max(best, -float(found.fun))
    return best
