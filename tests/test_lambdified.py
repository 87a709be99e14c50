"""Numeric residuals over sampled signals: estimator, ARRs, EARRs, IEARRs, J_L."""

from __future__ import annotations

import numpy as np
import pytest
import sympy

from bgc.bondgraph.diagnosis import diagnose
from bgc.bondgraph.loader import load_model
from bgc.bondgraph.model import TIME
from bgc.bondgraph.residuals import SIGMA, WINDOW, window_kernel
from bgc.codegen.lambdified import (
    backward_weights,
    causal_derivative,
    evaluation_function,
    numeric_residuals,
    threshold,
)

from .conftest import MODELS
from .simulation import simulate

t = TIME


@pytest.fixture(scope="module")
def manipulator():
    diagnosis = diagnose(load_model(MODELS / "single_link_manipulator.yaml"))
    return diagnosis, numeric_residuals(diagnosis)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_backward_difference_is_exact_for_polynomials_of_degree_order_plus_1(order):
    dt = 0.1
    times = np.arange(12) * dt
    for degree in range(order + 2):
        x = times**degree
        exact = (
            np.zeros_like(times)
            if degree < order
            else (np.prod(range(degree - order + 1, degree + 1)) * times ** (degree - order))
        )
        estimate = causal_derivative(x, dt, order)
        np.testing.assert_allclose(estimate[order + 1 :], exact[order + 1 :], atol=1e-8)
        assert np.all(np.isnan(estimate[: order + 1]))
    assert backward_weights(1).tolist() == [1.5, -2.0, 0.5]


def test_estimator_is_second_order_accurate():
    errors = []
    for dt in (1e-2, 5e-3):
        times = np.arange(0, 1, dt)
        estimate = causal_derivative(np.sin(times), dt, 2)
        errors.append(np.nanmax(np.abs(estimate + np.sin(times))))
    assert 3.5 < errors[0] / errors[1] < 4.5


def _sampled_run(plant, samples: int):
    u = sympy.sin(1.7 * t) + 0.5 * sympy.cos(0.6 * t)
    run = simulate(plant, {"u": u}, 2.0, order=0, samples=samples)
    y = run.sampled(["y1", "y2"])
    uu = sympy.lambdify(t, u, "numpy")(run.times)
    return run.times, y, uu


def test_numeric_arrs_vanish_to_the_estimator_error_on_a_simulated_run(zoo, manipulator):
    _, residuals = manipulator
    peaks = []
    for samples in (2001, 4001):
        times, y, u = _sampled_run(zoo["single_link_manipulator"].plant, samples)
        r = residuals.arrs(times, y, u[:, None])
        assert r.shape == (samples, 2) and np.all(np.isnan(r[:3]))
        peaks.append(np.nanmax(np.abs(r), axis=0))
    ratio = peaks[0] / peaks[1]
    assert np.all((ratio > 3.0) & (ratio < 5.0)), ratio  # O(dt^2): halving dt quarters it
    assert np.all(peaks[1] < 1e-3)


def test_window_iearr_equals_the_weighted_integral_of_the_earr_numerically(manipulator):
    diagnosis, residuals = manipulator
    dt, window = 1e-3, 400
    times = np.arange(0, 1.5, dt)
    e_exprs = [sympy.sin(3 * t) * sympy.exp(-t), t**2 / 4 + sympy.cos(5 * t) / 10]
    e = np.column_stack([sympy.lambdify(t, x, "numpy")(times) for x in e_exprs])
    values = {s: sympy.Float(v) for s, v in diagnosis.arrs.model.parameter_values.items()}
    errors = diagnosis.earr.errors
    iearr = residuals.iearrs_window(times, e, window)
    T = window * dt
    kernel = sympy.lambdify(SIGMA, window_kernel(2).subs(WINDOW, T), "numpy")
    taps = kernel(np.arange(window + 1) * dt) * dt
    taps[[0, -1]] *= 0.5
    for i, linear in enumerate(diagnosis.earr.linear):
        analytic = (
            linear.xreplace(values)
            .subs({err: x for err, x in zip(errors, e_exprs, strict=True)})
            .doit()
        )
        earr = sympy.lambdify(t, analytic, "numpy")(times)
        for k in (window, 700, len(times) - 1):
            reference = float(np.dot(taps, earr[k - window : k + 1]))
            assert abs(iearr[k, i] - reference) <= 1e-5 * max(1.0, abs(reference))
        assert np.all(np.isnan(iearr[:window, i]))


def test_absolute_iearr_matches_the_exact_value(manipulator):
    diagnosis, residuals = manipulator
    dt = 1e-3
    times = np.arange(0, 1.0 + dt / 2, dt)
    e_exprs = [sympy.sin(2 * t), t * sympy.exp(-t)]
    e = np.column_stack([sympy.lambdify(t, x, "numpy")(times) for x in e_exprs])
    values = {s: sympy.Float(v) for s, v in diagnosis.arrs.model.parameter_values.items()}
    exact = diagnosis.iearr.absolute_expressions[0].xreplace(values)
    for err, x in zip(diagnosis.earr.errors, e_exprs, strict=True):
        exact = exact.replace(err.func, sympy.Lambda(t, x))  # e(tau) inside the integrals
    exact = exact.doit()
    reference = float(exact.subs(t, 1.0).evalf())
    got = residuals.iearrs_absolute(times, e)[-1, 0]
    assert abs(got - reference) <= 1e-5 * max(1.0, abs(reference))


def test_exact_earr_numeric(manipulator):
    diagnosis, residuals = manipulator
    dt = 1e-3
    times = np.arange(0, 1.0, dt)
    y_exprs = [sympy.sin(t), sympy.cos(2 * t)]
    e_exprs = [t**2 / 10, 0.1 * sympy.sin(3 * t)]
    y = np.column_stack([sympy.lambdify(t, x, "numpy")(times) for x in y_exprs])
    e = np.column_stack([sympy.lambdify(t, x, "numpy")(times) for x in e_exprs])
    r = residuals.earrs(times, e, y, np.zeros((len(times), 1)), form="exact")
    values = {s: sympy.Float(v) for s, v in diagnosis.arrs.model.parameter_values.items()}
    subs = {
        **dict(zip(diagnosis.earr.errors, e_exprs, strict=True)),
        **dict(zip(diagnosis.arrs.outputs, y_exprs, strict=True)),
    }
    exact = sympy.lambdify(t, diagnosis.earr.exact[1].xreplace(values).subs(subs).doit(), "numpy")(
        times
    )
    np.testing.assert_allclose(r[10:, 1], exact[10:], rtol=1e-4, atol=1e-6)


def test_evaluation_function_and_threshold():
    dt, window = 0.01, 50
    r = np.full((200, 2), 2.0)
    r[:, 1] = 1.0
    J = evaluation_function(r, dt, window, t0=20)
    assert np.all(np.isnan(J[:69]))
    np.testing.assert_allclose(J[69:, 0], np.sqrt(window * 4.0 * dt))
    np.testing.assert_allclose(J[69:, 1], np.sqrt(window * 1.0 * dt))
    np.testing.assert_allclose(
        threshold([J, 0.5 * J], margin=1.2), 1.2 * np.sqrt(window * dt * np.array([4.0, 1.0]))
    )


def test_bad_arguments(manipulator):
    _, residuals = manipulator
    times = np.arange(10) * 0.1
    with pytest.raises(ValueError, match="y needs 2 columns"):
        residuals.arrs(times, np.zeros((10, 3)), np.zeros((10, 1)))
    with pytest.raises(ValueError, match="equally spaced"):
        residuals.arrs(times**2, np.zeros((10, 2)), np.zeros((10, 1)))
    with pytest.raises(ValueError, match="unknown parameter"):
        numeric_residuals(diagnose(load_model(MODELS / "series_rlc.yaml")), {"Q": 1.0})
