"""Frequency sweeps as test references, written with numpy alone (not :mod:`bgc.synthesis.lti`).

One batched solve and one batched SVD give the singular values of
``G(j w) = C (j w I - A)^-1 B + D`` at every frequency of a grid at once, so that a dense grid
(tens of thousands of points) costs milliseconds rather than a Python loop of SVDs.
"""

from __future__ import annotations

import numpy as np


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
