"""The causal Savitzky-Golay derivative estimator (``detection.derivative``): exact on
polynomials of its degree for every order up to it (against the derivatives of the
polynomial), the backward stencil at W = d + 1, less noise than the backward difference on
white noise, the same in the batch functions, the streaming detector and C, and the model
errors of bad keys."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from bgc.cli import main
from bgc.codegen import load_c, load_python
from bgc.codegen.ir import module_info
from bgc.codegen.lambdified import numeric_residuals
from bgc.codegen.runtime import backward_weights, causal_derivative, savitzky_golay_weights
from bgc.pipeline import run

from .conftest import MODELS, driven_rl

CC = shutil.which("cc") or shutil.which("gcc")
NAME = "single_link_manipulator"


def _sg(window: int, degree: int) -> dict:
    return {"method": "savitzky-golay", "window": window, "degree": degree}


@pytest.mark.parametrize(("window", "degree"), [(4, 3), (5, 2), (9, 3), (21, 4), (31, 2)])
def test_savitzky_golay_is_exact_on_polynomials(window, degree):
    """Every derivative of order k <= d of random polynomials of degree <= d, at the newest
    sample, to 1e-9 of the size of the sum's terms (rounding); NaN for the first W - 1."""
    rng = np.random.default_rng(window * 10 + degree)
    dt = 0.05
    t = 0.3 + dt * np.arange(3 * window)
    for q in range(degree + 1):
        p = Polynomial(rng.normal(size=q + 1))
        x = p(t)
        for k in range(1, degree + 1):
            estimate = causal_derivative(x, dt, k, _sg(window, degree))
            exact = p.deriv(k)(t)
            w = savitzky_golay_weights(k, window, degree)
            scale = float(np.abs(w).sum() * np.abs(x).max() / dt**k + np.abs(exact).max())
            assert len(w) == window and np.isnan(estimate[: window - 1]).all()
            np.testing.assert_allclose(
                estimate[window - 1 :], exact[window - 1 :], rtol=0, atol=1e-9 * scale
            )
    with pytest.raises(ValueError, match="order <= degree < window"):
        savitzky_golay_weights(3, 9, 2)
    with pytest.raises(ValueError, match="order <= degree < window"):
        savitzky_golay_weights(1, 3, 3)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_a_window_of_degree_plus_one_is_the_backward_stencil(order):
    """W = d + 1 interpolates: with d = order + 1 it is Fornberg's backward stencil."""
    weights = savitzky_golay_weights(order, order + 2, order + 1)
    reference = backward_weights(order)
    np.testing.assert_allclose(weights, reference, rtol=0, atol=1e-12 * np.abs(reference).max())


@pytest.mark.parametrize(("order", "window", "degree"), [(1, 21, 2), (2, 21, 3), (2, 41, 2)])
def test_savitzky_golay_has_less_noise_than_the_backward_difference(order, window, degree):
    """On seeded white noise the variance of each estimate is sigma^2 sum w^2 / dt^(2k) (an FIR
    filter's gain, within 10 %), and the Savitzky-Golay one is below a tenth of the backward
    difference's."""
    rng = np.random.default_rng(order + window)
    dt, sigma = 1e-4, 1e-2
    noise = sigma * rng.normal(size=40_000)
    variances = {}
    for label, estimator in (("backward", None), ("savitzky-golay", _sg(window, degree))):
        estimate = causal_derivative(noise, dt, order, estimator)
        w = (
            backward_weights(order)
            if estimator is None
            else savitzky_golay_weights(order, window, degree)
        )
        variances[label] = float(np.nanvar(estimate))
        theory = sigma**2 * float((w**2).sum()) / dt ** (2 * order)
        assert variances[label] == pytest.approx(theory, rel=0.1)
    assert variances["savitzky-golay"] < 0.1 * variances["backward"]


@pytest.fixture(scope="module")
def smoothed(tmp_path_factory):
    """The example with a Savitzky-Golay estimator (W = 9, d = 3) and an IEARR window,
    compiled: (folder, Python module)."""
    folder = tmp_path_factory.mktemp("sg")
    model = folder / f"{NAME}.yaml"
    model.write_text(
        (MODELS / f"{NAME}.yaml").read_text(encoding="utf-8").split("\n# Detection")[0]
        + "\ndetection: {T: 0.05, derivative: {method: savitzky-golay, window: 9, degree: 3}}\n",
        encoding="utf-8",
    )
    out = folder / "out"
    assert main(["compile", str(model), "-o", str(out), "-q"]) == 0
    return model, out, load_python(out, NAME)


def _polynomial_signals(rng, t, columns, degree):
    polynomials = [Polynomial(rng.normal(size=degree + 1)) for _ in range(columns)]
    return polynomials, np.column_stack([p(t) for p in polynomials])


def _exact_columns(slots, polynomials, t):
    """The slot columns with the exact derivatives of the polynomial signals."""
    return [
        polynomials[name].deriv(order)(t) if order else polynomials[name](t)
        for _, name, order in slots
    ]


def test_the_estimator_is_recorded_and_used_by_every_path(smoothed):
    """DETECTION, DIGEST and the C header record the estimator; on polynomial signals of degree 3
    the ARRs and the EARRs of both forms, in the numpy module, the in-process route and C,
    equal the kernels at the exact derivatives (to 1e-9 of their scale) from sample W - 1."""
    model, out, module = smoothed
    assert module.DETECTION["derivative"] == _sg(9, 3)
    plain = run(MODELS / f"{NAME}.yaml")  # the same equations with the backward difference
    assert module_info(plain.plant, plain.diagnosis).digest != module.DIGEST
    header = (out / f"{NAME}_residuals.h").read_text(encoding="utf-8")
    assert f'#define {NAME.upper()}_DERIVATIVE "savitzky-golay W=9 d=3"' in header
    assert f"#define {NAME.upper()}_DEPTH 9" in header
    rng = np.random.default_rng(2)
    t = 0.1 + 0.02 * np.arange(60)
    (py1, py2), y = _polynomial_signals(rng, t, 2, 3)
    (pu,), u = _polynomial_signals(rng, t, 1, 3)
    (pe1, pe2), e = _polynomial_signals(rng, t, 2, 3)
    polynomials = {"y1": py1, "y2": py2, "u": pu, "e_y1": pe1, "e_y2": pe2}
    params = dict(module.PARAMETERS)
    references = {
        "arrs": module._arrs(_exact_columns(module._ARRS_SLOTS, polynomials, t), params),
        "linear": module._earr_linear(
            _exact_columns(module._EARR_LINEAR_SLOTS, polynomials, t), params
        ),
        "exact": module._earr_exact(
            _exact_columns(module._EARR_EXACT_SLOTS, polynomials, t), params
        ),
    }
    lambdified = numeric_residuals(run(model).diagnosis)
    computed = {
        "arrs": [module.arrs(t, y, u), lambdified.arrs(t, y, u)],
        "linear": [module.earrs(t, e, y, u), lambdified.earrs(t, e, y, u, form="linear")],
        "exact": [
            module.earrs(t, e, y, u, form="exact"),
            lambdified.earrs(t, e, y, u, form="exact"),
        ],
    }
    if CC:
        c = load_c(out)
        computed["arrs"].append(c.arrs(t, y, u))
        computed["linear"].append(c.earrs(t, e, y, u))
        computed["exact"].append(c.earrs(t, e, y, u, form="exact"))
    for key, reference in references.items():
        for mine in computed[key]:
            assert np.isnan(mine[:8]).all()  # every row reads a derivative
            np.testing.assert_allclose(
                mine[8:], reference[8:], rtol=0, atol=1e-9 * np.abs(reference).max()
            )


def test_streaming_uses_the_estimator(smoothed):
    """The Detector's EARRs (step and run) are the batch EARRs of its own e with the
    Savitzky-Golay estimator, its first W - 1 samples NaN; the C detector steps the same."""
    _, out, module = smoothed
    dt = 1e-3
    t = np.arange(1500) * dt
    y = np.column_stack([np.sin(3 * t), np.cos(2 * t)])
    u = np.sin(5 * t)[:, None]
    options = {"x_hat0": [0.01, 0, 0, 0.1], "samples": 200, "t0": 10, "window": 50}
    for form in ("linear", "exact"):
        detector = module.Detector(dt, form=form, **options)
        steps = [detector.step(y[k], u[k]) for k in range(len(t))]
        e = np.array([s["e"] for s in steps])
        r = np.array([s["r"] for s in steps])
        batch = module.earrs(t, e, y, u, form=form)
        assert np.isnan(r[:8]).any(axis=1).all() and not np.isnan(r[8:]).any()
        np.testing.assert_allclose(r, batch, rtol=1e-9, atol=1e-12 * np.nanmax(np.abs(batch)))
        block = module.Detector(dt, form=form, **options).run(y, u)
        np.testing.assert_allclose(block["r"], r, rtol=1e-12, atol=0)
        if CC:
            theirs = load_c(out).detector(dt, form=form, **options)
            b = np.array([theirs.step(y[k], u[k])["r"] for k in range(len(t))])
            np.testing.assert_array_equal(np.isnan(b), np.isnan(r))
            np.testing.assert_allclose(b, r, rtol=0, atol=1e-9 * np.nanmax(np.abs(r)))


def _line(text: str, key: str) -> int:
    """The line of ``key`` in the detection section (the last section of the text)."""
    lines = text.splitlines()
    start = lines.index("detection:")
    return next(i for i, line in enumerate(lines[start:], start + 1) if key in line)


@pytest.mark.parametrize(
    ("derivative", "key", "says"),
    [
        (
            "{method: savitzky-golay, window: 3, degree: 3}",
            "window: 3",
            r"detection\.derivative\.window: expected a window of at least degree \+ 1 = 4 "
            r"samples .*found 3",
        ),
        (
            "{method: backward, window: 5}",
            "window: 5",
            r"detection\.derivative\.window: only for method savitzky-golay",
        ),
        (
            "{method: savitzky-golay, window: 5}",
            "derivative:",
            r"detection\.derivative: method savitzky-golay needs degree",
        ),
        (
            "{method: savgol, window: 5, degree: 2}",
            "method: savgol",
            r"detection\.derivative\.method: expected one of backward, savitzky-golay, "
            r"found 'savgol'",
        ),
        (
            "{method: savitzky-golay, window: 5, degree: 1}",
            "degree: 1",
            r"detection\.derivative\.degree: expected a degree of at least 2, the highest "
            r"derivative order the residuals read \(the ARRs order 2",
        ),
    ],
    ids=["window too short", "window with backward", "no degree", "unknown method", "low degree"],
)
def test_bad_derivative_keys_are_model_errors(tmp_path, capsys, derivative, key, says):
    """Each bad `detection.derivative` is reported with its file and line, exit status 2."""
    entries = "\n".join(f"    {entry}" for entry in derivative.strip("{}").split(", "))
    # the example without its own detection and scenario sections
    text = (MODELS / f"{NAME}.yaml").read_text(encoding="utf-8").split("\n# Detection")[0]
    text = text.rstrip("\n")
    text += f"\ndetection:\n  dt: 1.0e-3\n  derivative:\n{entries}\n"
    model = tmp_path / "bad.yaml"
    model.write_text(text, encoding="utf-8")
    assert main(["compile", str(model), "-o", str(tmp_path / "out"), "-q"]) == 2
    error = capsys.readouterr().err
    assert re.search(rf"bad\.yaml:{_line(text, key)}: {says}", error), error
    assert "Traceback" not in error


def test_every_problem_of_the_section_at_once(tmp_path, capsys):
    text = driven_rl(
        sections="detection: {derivative: {method: savitzky-golay, window: 2, degree: 2, w: 1}}\n"
    )
    model = tmp_path / "both.yaml"
    model.write_text(text, encoding="utf-8")
    assert main(["compile", str(model), "-o", str(tmp_path / "out"), "-q"]) == 2
    error = capsys.readouterr().err
    assert "detection.derivative.w: unknown key" in error
    assert "detection.derivative.window: expected a window of at least degree + 1 = 3" in error
