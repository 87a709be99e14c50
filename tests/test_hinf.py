"""The H-infinity norm of :mod:`bgc.synthesis.lti` against a dense frequency sweep and the
plain Hamiltonian bisection, on random stable systems: well and badly scaled, with D = 0 and
D != 0, with a lightly damped pole pair (a peak narrower than most sweeps' spacing)."""

from __future__ import annotations

import numpy as np
import pytest

from bgc.synthesis.lti import HINF_RTOL, hinf_norm, hinf_norm_bisection
from bgc.synthesis.threads import one_blas_thread

from .sweeps import sweep_peak


def _system(rng, kind: str):
    n = int(rng.integers(2, 10))
    m, p = (int(v) for v in rng.integers(1, 4, 2))
    M = rng.normal(size=(n, n))
    a = M - (np.linalg.eigvals(M).real.max() + rng.uniform(0.05, 1.0)) * np.eye(n)
    if kind == "light":  # a pole pair -1e-3 +- 10j, coupled to the rest by a similarity
        a = np.zeros((n + 2, n + 2))
        a[:n, :n] = M - (np.linalg.eigvals(M).real.max() + 0.5) * np.eye(n)
        a[n:, n:] = [[-1e-3, 10.0], [-10.0, -1e-3]]
        T = np.eye(n + 2) + 0.3 * rng.normal(size=(n + 2, n + 2))
        a = np.linalg.solve(T, a @ T)
        n += 2
    b, c = rng.normal(size=(n, m)), rng.normal(size=(p, n))
    d = rng.normal(size=(p, m)) if kind in ("feedthrough", "scaled") else np.zeros((p, m))
    if kind == "scaled":  # states in units 1e-4 .. 1e4 apart
        T = np.diag(10.0 ** rng.uniform(-4, 4, n))
        a, b, c = np.linalg.solve(T, a @ T), np.linalg.solve(T, b), c @ T
    return a, b, c, d


@pytest.mark.parametrize("kind", ["plain", "feedthrough", "scaled", "light"])
@one_blas_thread
def test_hinf_norm_against_a_sweep_and_the_bisection(kind):
    rng = np.random.default_rng(["plain", "feedthrough", "scaled", "light"].index(kind))
    for _ in range(6):
        a, b, c, d = _system(rng, kind)
        value = hinf_norm(a, b, c, d)
        peak = sweep_peak(a, b, c, d)
        # an upper bound of every sampled value, to the accuracy of the eigenvalue test
        assert value >= peak * (1 - 4 * HINF_RTOL)
        assert value == pytest.approx(peak, rel=1e-7 if kind == "light" else 1e-8)
        reference = hinf_norm_bisection(a, b, c, d)
        # near a narrow peak the bisection's imaginary-axis test is the weaker one (it may
        # stop below a value the frequency response attains); elsewhere they agree
        assert value == pytest.approx(reference, rel=1e-4 if kind == "light" else 4 * HINF_RTOL)


def test_lightly_damped_peak_is_found_between_sweep_points():
    # 1/(s^2 + 2 zeta s + 1) with zeta = 1e-4 peaks at 1/(2 zeta sqrt(1 - zeta^2)), width 2e-4
    zeta = 1e-4
    a = np.array([[0.0, 1.0], [-1.0, -2 * zeta]])
    b, c, d = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))
    exact = 1 / (2 * zeta * np.sqrt(1 - zeta**2))
    assert hinf_norm(a, b, c, d) == pytest.approx(exact, rel=1e-7)
    assert hinf_norm(a, b, c, d) >= exact * (1 - 1e-12)


def test_unstable_and_empty_systems():
    a = np.array([[0.5]])
    one = np.ones((1, 1))
    assert hinf_norm(a, one, one, one) == float("inf")
    assert hinf_norm(-a, np.zeros((1, 0)), one, np.zeros((1, 0))) == 0.0
    assert hinf_norm(-a, np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1))) == 0.0
    assert hinf_norm(
        np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), np.array([[3.0, 4.0]])
    ) == pytest.approx(5.0)


def test_batched_frequency_responses_match_the_pointwise_ones_and_a_hand_case():
    # across the batch boundary (150 frequencies, BATCH 64): the same values as the solve at
    # each frequency; and G(s) = [1/(s+1); 2/(s+2)] at omega = 1, 3 by hand
    from bgc.synthesis import lti

    rng = np.random.default_rng(7)
    a = rng.normal(size=(6, 6)) - 8 * np.eye(6)
    b, c, d = rng.normal(size=(6, 2)), rng.normal(size=(3, 6)), rng.normal(size=(3, 2))
    omegas = np.concatenate([[0.0], np.logspace(-2, 3, 149)])
    assert omegas.size > lti.BATCH
    batched = lti.frequency_responses(a, b, c, d, omegas)
    for k, omega in enumerate(omegas):
        assert np.allclose(batched[k], lti.frequency_response(a, b, c, d, omega), rtol=1e-13)
    a2 = np.diag([-1.0, -2.0])
    b2, c2, d2 = np.array([[1.0], [2.0]]), np.eye(2), np.zeros((2, 1))
    values = lti.frequency_responses(a2, b2, c2, d2, np.array([1.0, 3.0]))
    for k, omega in enumerate([1.0, 3.0]):
        s = 1j * omega
        assert np.allclose(values[k].ravel(), [1 / (s + 1), 2 / (s + 2)], rtol=1e-14)
