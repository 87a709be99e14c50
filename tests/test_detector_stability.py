"""The generated detectors' acceptance test of a gain at a sample step dt.

A certified gain satisfies ``(A - L C)' P + P (A - L C) + 2 beta P < 0`` for the certified P,
hence ``Phi' P Phi < exp(-2 beta dt) P`` for Phi = exp((A - L C) dt) at every dt. The
runtime tests that by a Cholesky factorisation; the references here are eigensolvers (the
generalised eigenvalues of (Phi' P Phi, P), numpy's eigenvalues of Phi), which the generated
code does not use. The Python and C detectors make the same decisions.
"""

from __future__ import annotations

import subprocess

import mpmath
import numpy as np
import pytest
import scipy.linalg

from bgc.codegen import runtime
from bgc.codegen.c_interface import RUNTIME_FILES

from .conftest import build_c, needs_cc


def _stable(rng, n: int, spread: float = 1.0) -> np.ndarray:
    """A random stable, non-normal matrix; ``spread`` scales its states badly (by a diagonal
    similarity with entries from 1/spread to spread)."""
    return _stable_with_lyapunov(rng, n, spread)[0]


def _stable_with_lyapunov(rng, n: int, spread: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_stable` and a P with a' P + P a < 0, solved in the well-scaled coordinates and
    carried over by the same congruence (a float Lyapunov solve on the badly scaled matrix is
    not accurate enough to serve as a reference)."""
    q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    a = q @ (np.diag(-rng.uniform(0.5, 5.0, n)) + np.triu(rng.normal(size=(n, n)) * 3, 1)) @ q.T
    p = scipy.linalg.solve_continuous_lyapunov(a.T, -np.eye(n))
    t = np.geomspace(1 / spread, spread, n)
    # x = T z: a_z = T^-1 a T, P_z = T P T
    return a * np.outer(1 / t, t), p * np.outer(t, t)


def _rho(a: np.ndarray, p: np.ndarray, dt: float) -> float:
    """The largest generalised eigenvalue of (Phi' P Phi, P), Phi = exp(a dt), in 40-digit
    arithmetic (mpmath: expm, Cholesky of P, symmetric eigenvalues)."""
    with mpmath.workdps(40):
        phi = mpmath.expm(mpmath.matrix(a.tolist()) * dt)
        pm = mpmath.matrix(p.tolist())
        r = mpmath.cholesky(pm)  # P = r r^T
        ri = mpmath.inverse(r)
        s = ri * phi.T * pm * phi * ri.T
        s = (s + s.T) / 2
        return float(max(mpmath.eigsy(s, eigvals_only=True)))


@pytest.mark.parametrize("spread", [1.0, 1e4])
@pytest.mark.parametrize("dt", [1e-6, 1e-4, 1e-2, 0.5])
def test_decay_certified_agrees_with_the_generalised_eigenvalues(spread, dt):
    """P from the Lyapunov equation; beta at 0.9 and 1.1 times the largest rate that P
    certifies at this dt (from the generalised eigenvalues rho_max of (Phi' P Phi, P):
    decay holds iff rho_max < exp(-2 beta dt)): the Cholesky test says yes and no."""
    rng = np.random.default_rng(int(dt * 1e6) + int(spread))
    for _ in range(5):
        n = int(rng.integers(1, 6))
        a, p = _stable_with_lyapunov(rng, n, spread)
        _phi, gamma, _ = runtime.discretise(a, dt)
        rho = _rho(a, p, dt)
        best = -np.log(rho) / (2 * dt)  # the largest beta with rho <= exp(-2 beta dt)
        assert best > 0
        assert runtime.decay_certified(a, gamma, p, 0.9 * best, dt)
        assert not runtime.decay_certified(a, gamma, p, 1.1 * best, dt)


def test_decay_certified_without_cancellation_at_a_tiny_step():
    """At dt = 1e-17 the difference exp(-2 beta dt) P - Phi' P Phi, formed from the two
    rounded matrices, is not positive definite (it is rounding noise), yet the decay holds:
    the test forms it from E = Phi - I = (A - L C) Gamma and succeeds."""
    a = np.array([[-1.0, 5.0], [0.0, -2.0]])
    p = scipy.linalg.solve_continuous_lyapunov(a.T, -np.eye(2))
    beta = 0.5 / (2 * np.linalg.eigvalsh(p).max())  # half the rate P certifies
    for dt in (1e-17, 1e-12, 1e-6):
        phi, gamma, _ = runtime.discretise(a, dt)
        assert runtime.decay_certified(a, gamma, p, beta, dt)
        *_, problem = runtime.stability_problem(a, dt, p, beta)
        assert problem is None
    phi, gamma, _ = runtime.discretise(a, 1e-17)
    naive = np.exp(-2 * beta * 1e-17) * p - phi.T @ p @ phi
    assert not runtime.cholesky_positive((naive + naive.T) / 2)


def test_an_unstable_gain_is_refused_with_its_cause():
    a = np.array([[0.5, 1.0], [0.0, -2.0]])
    p = np.eye(2)
    *_, problem = runtime.stability_problem(a, 1e-3, p, 1.0)
    assert problem is not None and "not stable at dt = 0.001" in problem
    assert "certified P and beta = 1" in problem


def test_cholesky_positive_agrees_with_eigenvalues():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 7))
        m = rng.normal(size=(n, n))
        m = m @ m.T
        smallest = float(np.linalg.eigvalsh(m).min())
        shifted = m - (smallest + rng.choice([-1, 1]) * 1e-3 * np.abs(m).max()) * np.eye(n)
        assert runtime.cholesky_positive(shifted) == (np.linalg.eigvalsh(shifted).min() > 0)
    assert not runtime.cholesky_positive(np.array([[np.nan]]))


def test_power_stable_agrees_with_the_spectral_radius():
    """True only for a spectral radius below 1; True for every radius up to 0.999, even for
    badly scaled, non-normal matrices whose low powers have large entries."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        n = int(rng.integers(1, 6))
        a = _stable(rng, n, spread=float(rng.choice([1.0, 1e3])))
        phi = scipy.linalg.expm(a * float(rng.choice([1e-4, 1e-2, 1.0])))
        radius = float(np.abs(np.linalg.eigvals(phi)).max())
        for scale in (1.0, 0.999 / radius, 1.001 / radius):
            if scale * radius <= 0.999:
                assert runtime.power_stable(scale * phi)
            if scale * radius >= 1.0:
                assert not runtime.power_stable(scale * phi)


HARNESS = r"""
#include <stdio.h>
#define BGC_RT_WITH_STREAM
#include "bgc_runtime.c"
/* reads cases from stdin: n, beta, dt, then a_cl, gamma, P, phi (row-major); prints the two
   decisions of the C runtime per case */
int main(void)
{
    size_t n, i;
    double beta, dt, a[64], g[64], p[64], phi[64], work[3 * 64 + 8];
    while (scanf("%zu %lf %lf", &n, &beta, &dt) == 3) {
        for (i = 0; i < n * n; ++i) if (scanf("%lf", &a[i]) != 1) return 1;
        for (i = 0; i < n * n; ++i) if (scanf("%lf", &g[i]) != 1) return 1;
        for (i = 0; i < n * n; ++i) if (scanf("%lf", &p[i]) != 1) return 1;
        for (i = 0; i < n * n; ++i) if (scanf("%lf", &phi[i]) != 1) return 1;
        printf("%d %d\n", bgc_rt_decay_certified(n, a, g, p, beta, dt, work),
               bgc_rt_power_stable(n, phi, work));
    }
    return 0;
}
"""


@needs_cc
def test_c_runtime_makes_the_python_runtimes_decisions(tmp_path):
    """The C runtime's two tests (the static functions every generated source pastes in,
    called from a harness that includes the runtime) decide as the Python runtime on random
    cases around both boundaries: the decay test at beta = 0.9 and 1.1 times the largest
    certified rate, the power test at spectral radii 0.999 and 1.001."""
    (tmp_path / "harness.c").write_text(HARNESS)
    include = RUNTIME_FILES[0].parent
    exe = build_c(
        tmp_path / "harness", "-std=c99", "-O2", "-I", include, tmp_path / "harness.c", "-lm"
    )

    rng = np.random.default_rng(7)
    cases, expected = [], []
    for _ in range(60):
        n = int(rng.integers(1, 7))
        a, p = _stable_with_lyapunov(rng, n, float(rng.choice([1.0, 1e3])))
        dt = float(rng.choice([1e-5, 1e-3, 0.1]))
        phi, gamma, _ = runtime.discretise(a, dt)
        best = -np.log(_rho(a, p, dt)) / (2 * dt)
        radius = float(np.abs(np.linalg.eigvals(phi)).max())
        for beta, scale in ((0.9 * best, 0.999 / radius), (1.1 * best, 1.001 / radius)):
            cases.append(
                f"{n} "
                + " ".join(
                    repr(float(v))
                    for v in [
                        beta,
                        dt,
                        *a.ravel(),
                        *gamma.ravel(),
                        *p.ravel(),
                        *(scale * phi).ravel(),
                    ]
                )
            )
            expected.append(
                (
                    int(runtime.decay_certified(a, gamma, p, beta, dt)),
                    int(runtime.power_stable(scale * phi)),
                )
            )
    out = subprocess.run(
        [str(exe)], input="\n".join(cases), capture_output=True, text=True, check=True
    ).stdout.split("\n")
    got = [tuple(int(v) for v in line.split()) for line in out if line]
    assert got == expected
    assert {d for d, _ in expected} == {0, 1} and {s for _, s in expected} == {0, 1}
