"""The sampled observer against the continuous one: second order in the sample step.

The streaming detector advances x_hat' = A x_hat + B u + phi(x_hat, u) + L (y - C x_hat - D
u) from sample to sample with the linear part exact, the forcing taken linear over the period
(the trapezoid rule on y) and Heun's predictor-corrector on phi; u is linear between samples
(``detection.input_hold: foh``) or held (``zoh``). The reference is the continuous observer
integrated by scipy beside the plant, fed the same y(t) and u(t), without disturbances or
noise: the detectors' output errors e = y - C x_hat - D u, Python's and C's, must approach its
own as dt^2 (a slope of 1.9 or more on a log-log plot over dt = 1e-2 .. 1e-3). On the example
(phi reads a state: the predictor-corrector) with both holds, and on the zoo's motor (phi
reads none: no predictor).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bgc.codegen import load_c
from bgc.pipeline import COMPILE, generated_module, render, run_text, write_outputs

from .conftest import MODELS

STEPS = (1e-2, 5e-3, 2e-3, 1e-3)
DURATION = 1.0
X_HAT0 = np.array([0.01, 0.0, 0.0, 0.1])


def _u(t):
    """A smooth input with content at the observer's time scales."""
    return 2.0 * np.sin(3.0 * t) + np.cos(7.0 * t)


def _model(name: str, hold: str) -> str:
    """A zoo model's text with the detection section of the test."""
    text = (MODELS / f"{name}.yaml").read_text(encoding="utf-8")
    (line,) = [line for line in text.splitlines() if line.startswith("detection:")]
    return text.replace(line, f"detection: {{dt: 1.0e-4, L_w: 100, input_hold: {hold}}}")


#: The example (phi reads the link angle: the predictor-corrector) with both holds, and the
#: zoo's motor (phi reads no state: the forcing is known before the estimate is).
CASES = [
    ("single_link_manipulator", "foh"),
    ("single_link_manipulator", "zoh"),
    ("dc_motor_flexible_shaft", "foh"),
]


@pytest.fixture(scope="module", params=CASES, ids=["-".join(c) for c in CASES])
def example(request, tmp_path_factory):
    name, hold = request.param
    compiled = run_text(_model(name, hold), f"{name}.yaml", (*COMPILE, "ir"))
    module = generated_module(compiled)
    reads_state = name == "single_link_manipulator"
    assert module.PHI_READS_STATE is reads_state
    c = None
    if shutil.which("cc") or shutil.which("gcc"):
        out = tmp_path_factory.mktemp(f"order_{name}_{hold}")
        write_outputs(render(compiled), out)
        c = load_c(out)
    return hold, module, c


def _continuous(module, t, hold: str):
    """The plant and the continuous observer together at the samples t: y and e there."""
    A, C, D = module.linear_part()
    L = np.asarray(module.OBSERVER_GAIN)
    n = len(A)

    def joint(s, z, u_of):
        u = np.atleast_1d(u_of(s))
        x, xh = z[:n], z[n:]
        fx = module.state_derivative(x[None], u[None], t=[[s]])[0]
        fh = module.state_derivative(xh[None], u[None], t=[[s]])[0]
        y = module.outputs(x[None], u[None], t=[[s]])[0]
        return np.r_[fx, fh + L @ (y - C @ xh - D @ u)]

    options = {"method": "DOP853", "rtol": 1e-12, "atol": 1e-14}
    z0 = np.r_[np.zeros(n), X_HAT0]
    if hold == "foh":  # u is smooth: one integration, read at the samples
        states = solve_ivp(joint, (0, t[-1]), z0, t_eval=t, args=(_u,), **options).y.T
    else:  # u held at each sample's value: one integration per period
        states = [z0]
        for k in range(len(t) - 1):
            held = _u(t[k])
            piece = solve_ivp(
                joint, (t[k], t[k + 1]), states[-1], args=(lambda s, held=held: held,), **options
            )
            states.append(piece.y[:, -1])
        states = np.array(states)
    u = _u(t)[:, None]
    x, xh = states[:, :n], states[:, n:]
    y = module.outputs(x, u, t=t[:, None])
    return y, u, y - xh @ C.T - u @ D.T


def _slope(errors):
    return np.polyfit(np.log(STEPS), np.log(errors), 1)[0]


def test_the_sampled_observer_is_second_order_in_dt(example):
    hold, module, c = example
    errors: dict[str, list[float]] = {"python": [], "c": []}
    for dt in STEPS:
        t = np.arange(round(DURATION / dt) + 1) * dt
        y, u, e = _continuous(module, t, hold)
        scale = np.abs(e).max(axis=0)
        detectors = {"python": module.Detector(dt, x_hat0=X_HAT0)}
        if c is not None:
            detectors["c"] = c.detector(dt, module.OBSERVER_GAIN, x_hat0=X_HAT0, samples=100)
        for language, detector in detectors.items():
            found = np.asarray(detector.run(y, u)["e"])
            errors[language].append(float((np.abs(found - e) / scale).max()))
    print(f"{hold}: slopes {', '.join(f'{k} {_slope(v):.3f}' for k, v in errors.items() if v)}")
    assert _slope(errors["python"]) >= 1.9, (hold, errors["python"])
    if c is not None:
        assert _slope(errors["c"]) >= 1.9, (hold, errors["c"])
        np.testing.assert_allclose(errors["c"], errors["python"], rtol=1e-3)
