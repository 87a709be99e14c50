"""The generated C detector over a block of samples (``<name>_detector_run``, ``CDetector.run``):
the numbers of one ``step`` per sample, bit for bit; the Python ``Detector.run`` to the
C-vs-Python tolerance; blocks that continue each other; shapes refused."""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import numpy as np
import pytest

from bgc.cli import main
from bgc.codegen import CResidualError, load_c, load_python

from .conftest import MODELS

CC = shutil.which("cc") or shutil.which("gcc") or ""
pytestmark = pytest.mark.skipif(not CC, reason="no C compiler")
NAMES = ("single_link_manipulator", "dc_motor_flexible_shaft", "three_tank_torricelli")


@pytest.fixture(scope="module")
def outdirs(tmp_path_factory) -> dict[str, Path]:
    result = {}
    for name in NAMES:
        out = tmp_path_factory.mktemp(name)
        assert main(["compile", str(MODELS / f"{name}.yaml"), "-o", str(out), "-q"]) == 0
        result[name] = out
    return result


def _signals(c, n: int, dt: float):
    """Smooth outputs and inputs with some structure, n samples."""
    t = np.arange(n) * dt
    y = np.column_stack([np.sin((3 + j) * t + j) for j in range(c.n_outputs)])
    u = np.column_stack([np.cos((2 + j) * t) for j in range(c.n_inputs)])
    return y, (u if c.n_inputs else None)


def _options(name: str) -> dict:
    if name == "single_link_manipulator":
        return {"x_hat0": [0.01, 0, 0, 0.1], "samples": 100, "t0": 10, "window": 50}
    return {"samples": 200, "t0": 5, "window": 100}


def _steps(detector, y, u, thresholds=None) -> dict[str, np.ndarray]:
    steps = [
        detector.step(y[k], None if u is None else u[k], thresholds=thresholds)
        for k in range(len(y))
    ]
    return {key: np.array([s[key] for s in steps]) for key in steps[0]}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("form", ["linear", "exact"])
def test_run_is_n_steps_exactly(outdirs, name, form):
    """run over a block gives, bit for bit, what step gives sample by sample, alarms and
    the operating region's flags included (the tank's region is left by the made-up levels)."""
    c = load_c(outdirs[name])
    dt = 1e-3
    options = {**_options(name), "form": form}
    try:
        stepped = c.detector(dt, **options)
    except CResidualError as exc:  # the exact window this model cannot stream
        assert "no such residual" in str(exc)
        return
    y, u = _signals(c, 1500, dt)
    probe = _steps(c.detector(dt, **options), y, u)
    thresholds = {
        "earrs": 0.5 * np.nanmax(probe["J"], axis=0),
        "iearrs": 0.5 * np.nanmax(probe["J_iearr"], axis=0),
    }
    a = _steps(stepped, y, u, thresholds)
    b = c.detector(dt, **options).run(y, u, thresholds)
    assert set(a) == set(b)
    for key in a:
        assert b[key].shape == a[key].shape, key
        np.testing.assert_array_equal(b[key], a[key], err_msg=key)
    assert b["alarm"].any() and not b["alarm"].all()
    if name == "three_tank_torricelli":
        assert b["outside"].any()


@pytest.mark.parametrize("name", NAMES[:2])
def test_run_matches_the_python_detector_run(outdirs, name):
    """The C block and the Python block (``Detector.run``) agree to the tolerance of the
    C-vs-Python step tests, on the same keys and shapes; alarms are the C J_L above the
    thresholds."""
    out = outdirs[name]
    c, py = load_c(out), load_python(out, name)
    dt = py.DETECTION["dt"] or 1e-3
    y, u = _signals(c, 3000, dt)
    for form in ("linear", "exact"):
        options = {**_options(name), "form": form}
        ours = py.Detector(dt, **options).run(y, u)
        thresholds = np.nanmax(ours["J"], axis=0) / 2
        theirs = c.detector(dt, **options).run(y, u, thresholds)
        assert set(theirs) - {"alarm", "fired", "outside"} == set(ours)
        for key in ("e", "r", "J", "iearr", "J_iearr"):
            reference = ours[key]
            assert theirs[key].shape == reference.shape
            np.testing.assert_array_equal(np.isnan(theirs[key]), np.isnan(reference))
            np.testing.assert_allclose(
                theirs[key], reference, rtol=0, atol=1e-9 * np.nanmax(np.abs(reference))
            )
        J = np.nan_to_num(theirs["J"], nan=-np.inf)
        assert np.array_equal(theirs["alarm"], thresholds < J) and theirs["alarm"].any()
        assert np.array_equal(theirs["fired"][:, 0], theirs["alarm"].any(axis=1))
        assert not theirs["fired"][:, 1].any()


def test_blocks_continue_each_other(outdirs):
    """run(a) then run(b) is run(a + b), at any split (the J_L window and the IEARR window
    straddle the boundaries)."""
    c = load_c(outdirs["single_link_manipulator"])
    dt = 1e-3
    y, u = _signals(c, 700, dt)
    options = _options("single_link_manipulator")
    whole = c.detector(dt, **options).run(y, u, [1e-3, 1e-3])
    for cuts in ([1], [50, 51, 400], [333, 699]):
        detector = c.detector(dt, **options)
        edges = [0, *cuts, len(y)]
        parts = [detector.run(y[a:b], u[a:b], [1e-3, 1e-3]) for a, b in itertools.pairwise(edges)]
        for key, value in whole.items():
            np.testing.assert_array_equal(np.concatenate([p[key] for p in parts]), value)


def test_run_refuses_bad_shapes_and_values(outdirs):
    c = load_c(outdirs["single_link_manipulator"])
    detector = c.detector(1e-3, samples=10)
    y, u = _signals(c, 20, 1e-3)
    with pytest.raises(ValueError, match=r"y needs shape \(n, 2\)"):
        detector.run(y[:, :1], u)
    with pytest.raises(ValueError, match=r"u needs shape \(20, 1\)"):
        detector.run(y, u[:10])
    with pytest.raises(ValueError, match=r"u needs shape"):
        detector.run(y, None)
    with pytest.raises(ValueError, match="no samples"):
        detector.run(y[:0], u[:0])
    with pytest.raises(ValueError, match=r"earrs thresholds need shape \(2,\)"):
        detector.run(y, u, [1.0])
    bad = y.copy()
    bad[5, 1] = np.nan
    with pytest.raises(CResidualError, match="NaN"):
        detector.run(bad, u)
