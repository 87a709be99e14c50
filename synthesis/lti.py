"""Checks on linear time-invariant systems, independent of any LMI solver.

The observer synthesis does not trust its solver: the design it returns is checked here with
plain numpy/scipy linear algebra. :func:`hinf_norm` computes the H-infinity norm of
``G(s) = C (sI - A)^-1 B + D`` from the imaginary-axis eigenvalues of a Hamiltonian matrix
(the quadratically convergent iteration of Boyd & Balakrishnan and Bruinsma & Steinbuch),
:func:`sigma_min_band` the H-minus index (the smallest singular value over a frequency band) by
a frequency sweep refined around its minimum, and :func:`unobservable_modes` the PBH test of
detectability.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Relative accuracy of :func:`hinf_norm`.
HINF_RTOL = 1e-9
#: An eigenvalue of the Hamiltonian counts as imaginary when its real part is below this
#: times (1 + its magnitude).
IMAGINARY_TOL = 1e-8
#: Points per decade of the frequency sweeps.
SWEEP_DENSITY = 40


def frequency_response(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, omega: float
) -> np.ndarray:
    """``G(j omega) = C (j omega I - A)^-1 B + D``."""
    n = a.shape[0]
    return c @ np.linalg.solve(1j * omega * np.eye(n) - a, b.astype(complex)) + d


def frequency_responses(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, omegas: np.ndarray
) -> np.ndarray:
    """``G(j omega)`` at each of ``omegas`` (stacked: ``len(omegas) x p x m``), by one batched
    solve per :data:`BATCH` frequencies."""
    n = a.shape[0]
    omegas = np.asarray(omegas, dtype=float)
    out = np.empty((omegas.size, c.shape[0], b.shape[1]), dtype=complex)
    rhs = b.astype(complex)
    for start in range(0, omegas.size, BATCH):
        w = omegas[start : start + BATCH]
        pencil = 1j * w[:, None, None] * np.eye(n) - a
        out[start : start + w.size] = (
            c @ np.linalg.solve(pencil, np.broadcast_to(rhs, (w.size, *rhs.shape))) + d
        )
    return out


#: Frequencies per batched solve of :func:`frequency_responses`.
BATCH = 64


def _sigmas(a, b, c, d, omegas: np.ndarray, smallest: bool = False) -> np.ndarray:
    """The largest (``smallest``: the least) singular value of ``G(j omega)`` at each omega."""
    values = np.linalg.svd(frequency_responses(a, b, c, d, omegas), compute_uv=False)
    return values[:, -1] if smallest else values[:, 0]


def _sweep_grid(a: np.ndarray, upper: float | None = None) -> np.ndarray:
    """Frequencies 0 and a log grid spanning the system's modes (and up to ``upper``)."""
    magnitudes = np.abs(np.linalg.eigvals(a)) if a.size else np.array([1.0])
    magnitudes = magnitudes[magnitudes > 0]
    low = magnitudes.min() / 100 if magnitudes.size else 1e-3
    high = magnitudes.max() * 100 if magnitudes.size else 1e3
    if upper is not None:
        high = upper
        low = min(low, upper / 1e4)
    decades = max(np.log10(high / low), 1.0)
    return np.concatenate(
        ([0.0], np.logspace(np.log10(low), np.log10(high), int(decades * SWEEP_DENSITY) + 1))
    )


def _sigma(a, b, c, d, omega: float, smallest: bool = False) -> float:
    values = np.linalg.svd(frequency_response(a, b, c, d, omega), compute_uv=False)
    return float(values[-1] if smallest else values[0])


def hinf_norm(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float:
    """The H-infinity norm of a stable system, by the Bruinsma-Steinbuch iteration.

    Parameters
    ----------
    a, b, c, d : numpy.ndarray
        The realisation; ``a`` must be Hurwitz.

    Returns
    -------
    float
        ``sup_omega sigma_max(G(j omega))``, to relative accuracy :data:`HINF_RTOL`;
        ``inf`` if ``a`` is not Hurwitz, 0 for a system with no input or output.

    Notes
    -----
    For ``g > sigma_max(D)`` the norm is below ``g`` exactly when the Hamiltonian matrix
    ``[[A + B R^-1 D^T C, B R^-1 B^T], [-C^T (I + D R^-1 D^T) C, -(A + B R^-1 D^T C)^T]]``,
    ``R = g^2 I - D^T D``, has no eigenvalue on the imaginary axis (Boyd, Balakrishnan &
    Kabamba 1989). The iteration (Boyd & Balakrishnan 1990, Bruinsma & Steinbuch 1990) keeps a
    lower bound ``g_lb``, a singular value attained at a frequency, and tests
    ``g = (1 + 2 HINF_RTOL) g_lb``: the imaginary eigenvalues ``j w_i`` of that Hamiltonian
    are the frequencies where some singular value crosses ``g``, so the largest singular value
    at the midpoints of consecutive ``w_i`` is a better lower bound; without imaginary
    eigenvalues ``g`` is an upper bound and is returned. The iteration converges
    quadratically (1-6 Hamiltonian eigenproblems, against 30 or more for a bisection to the
    same accuracy). It starts from the frequency response at 0, at the magnitudes of A's
    poles and at infinity. Near a narrow peak the eigenvalues that the test counts as
    imaginary (real part below :data:`IMAGINARY_TOL` relative) may not be: when the midpoints
    bring no progress, a bisection from the lower bound finds the least ``g`` the test calls
    free of imaginary eigenvalues, which over-estimates the norm (by about 5e-8 relative for a
    damping ratio of 1e-4) rather than under-estimating it.

    Examples
    --------
    >>> a, b, c, d = np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1))
    >>> value = hinf_norm(a, b, c, d)   # 1/(s+1) peaks at omega = 0, where it is 1
    >>> 1.0 <= value <= 1.0 + 2 * HINF_RTOL   # an upper bound, within HINF_RTOL
    True
    """
    if b.shape[1] == 0 or c.shape[0] == 0:
        return 0.0
    if a.size == 0:
        return float(np.linalg.norm(d, 2))
    poles = np.linalg.eigvals(a)
    if poles.real.max() >= 0:
        return float("inf")
    lower = max(
        float(np.linalg.norm(d, 2)), float(_sigmas(a, b, c, d, _pole_frequencies(poles)).max())
    )
    if lower == 0:
        return 0.0
    for _ in range(HINF_ITERATIONS):
        g = (1 + 2 * HINF_RTOL) * lower
        omegas = _imaginary_eigenvalues(a, b, c, d, g)
        if omegas.size == 0:
            return g
        middles = (
            np.unique(np.abs((omegas[:-1] + omegas[1:]) / 2)) if omegas.size > 1 else np.abs(omegas)
        )
        best = float(_sigmas(a, b, c, d, middles).max())
        if best <= lower:  # no progress: round-off in the eigenvalues near a narrow peak
            break
        lower = best
    return _bisection(a, b, c, d, lower, 1e-6)


#: Most Hamiltonian eigenproblems of the iteration of :func:`hinf_norm` before the bisection
#: takes over (quadratic convergence needs far fewer).
HINF_ITERATIONS = 30


def _pole_frequencies(poles: np.ndarray) -> np.ndarray:
    """0 and the magnitudes of the poles: where a resonance peak may sit."""
    return np.unique(np.concatenate(([0.0], np.abs(poles))))


def _bisection(a, b, c, d, lower: float, step: float = 1.0) -> float:
    """Hamiltonian bisection from a lower bound, the first upper bound tried at
    ``(1 + step) lower`` (the step grows tenfold until it is one)."""
    upper = (1 + step) * lower
    while _imaginary_eigenvalues(a, b, c, d, upper).size:
        step *= 10
        lower, upper = upper, (1 + step) * upper
    while upper - lower > HINF_RTOL * upper:
        middle = (lower + upper) / 2
        if _imaginary_eigenvalues(a, b, c, d, middle).size:
            lower = middle
        else:
            upper = middle
    return upper


def hinf_norm_bisection(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float:
    """The H-infinity norm by plain Hamiltonian bisection from a frequency sweep.

    The slower, simpler reference for :func:`hinf_norm` (same arguments and result).

    Examples
    --------
    >>> a, b, c, d = np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1))
    >>> 1.0 <= hinf_norm_bisection(a, b, c, d) <= 1.0 + 2 * HINF_RTOL
    True
    """
    if b.shape[1] == 0 or c.shape[0] == 0:
        return 0.0
    if a.size and np.linalg.eigvals(a).real.max() >= 0:
        return float("inf")
    if a.size == 0:
        return float(np.linalg.norm(d, 2))
    lower = max(float(np.linalg.norm(d, 2)), float(_sigmas(a, b, c, d, _sweep_grid(a)).max()))
    return 0.0 if lower == 0 else _bisection(a, b, c, d, lower, 1.0)


def _imaginary_eigenvalues(a, b, c, d, g: float) -> np.ndarray:
    """The imaginary parts, sorted, of the Hamiltonian's eigenvalues on the imaginary axis."""
    r = g * g * np.eye(d.shape[1]) - d.T @ d
    r_inv = np.linalg.inv(r)
    a_g = a + b @ r_inv @ d.T @ c
    hamiltonian = np.block(
        [
            [a_g, b @ r_inv @ b.T],
            [-c.T @ (np.eye(d.shape[0]) + d @ r_inv @ d.T) @ c, -a_g.T],
        ]
    )
    import scipy.linalg  # here, not at the top: bgc compile without an observer skips it

    eigenvalues = scipy.linalg.eigvals(hamiltonian, overwrite_a=True, check_finite=False)
    on_axis = np.abs(eigenvalues.real) < IMAGINARY_TOL * (1 + np.abs(eigenvalues))
    return np.sort(eigenvalues.imag[on_axis])


def sigma_min_band(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, band: float
) -> tuple[float, float]:
    """The H-minus index over ``[0, band]``: the least smallest singular value of G(j omega).

    Parameters
    ----------
    a, b, c, d : numpy.ndarray
        The realisation (``a`` Hurwitz).
    band : float
        Upper end of the frequency band in rad/s.

    Returns
    -------
    (float, float)
        The index and the frequency where it is attained (0 for an empty system).
        The smallest singular value is the ``min(rows, columns)``-th one.

    Examples
    --------
    >>> a, b, c, d = np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1))
    >>> value, where = sigma_min_band(a, b, c, d, 1.0)   # |1/(j+1)| = 1/sqrt(2)
    >>> round(value, 6), round(where, 6)
    (0.707107, 1.0)
    """
    if b.shape[1] == 0 or c.shape[0] == 0:
        return 0.0, 0.0
    grid = _sweep_grid(a, band)
    grid = grid[grid <= band]
    values = _sigmas(a, b, c, d, grid, smallest=True)
    k = int(values.argmin())
    best, where = float(values[k]), float(grid[k])
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    if hi > lo:
        import scipy.optimize

        found = scipy.optimize.minimize_scalar(
            lambda w: _sigma(a, b, c, d, w, smallest=True),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-10 * max(hi, 1.0)},
        )
        if found.fun < best:
            best, where = float(found.fun), float(found.x)
    return best, where


@dataclass(frozen=True)
class Mode:
    """An eigenvalue of A whose eigenvector C does not see (PBH test)."""

    eigenvalue: complex
    #: The smallest singular value of ``[lambda I - A; C]`` divided by its largest.
    margin: float


def unobservable_modes(a: np.ndarray, c: np.ndarray, rtol: float = 1e-9) -> tuple[Mode, ...]:
    """The modes of ``(A, C)`` that fail the PBH rank test.

    Parameters
    ----------
    a, c : numpy.ndarray
    rtol : float
        ``[lambda I - A; C]`` counts as rank deficient when its smallest singular value is
        below ``rtol`` times its largest.

    Returns
    -------
    tuple of Mode
        Sorted by real part, largest first; ``(A, C)`` is detectable when none has a
        nonnegative real part.

    Examples
    --------
    >>> a = np.diag([1.0, -2.0]); c = np.array([[0.0, 1.0]])
    >>> [complex(m.eigenvalue) for m in unobservable_modes(a, c)]
    [(1+0j)]
    """
    n = a.shape[0]
    eigenvalues = np.linalg.eigvals(a)
    if not eigenvalues.size:
        return ()
    # [lambda I - A; C] for every eigenvalue, stacked: one batched SVD
    stacked = np.empty((eigenvalues.size, n + c.shape[0], n), dtype=complex)
    stacked[:, :n] = eigenvalues[:, None, None] * np.eye(n) - a
    stacked[:, n:] = c
    values = np.linalg.svd(stacked, compute_uv=False)
    margins = values[:, -1] / np.maximum(values[:, 0], 1e-300)
    found = [
        Mode(complex(eigenvalue), float(margin))
        for eigenvalue, margin in zip(eigenvalues, margins, strict=True)
        if margin < rtol
    ]
    return tuple(sorted(found, key=lambda m: (-m.eigenvalue.real, m.eigenvalue.imag)))
