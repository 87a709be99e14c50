"""The streaming detector's alarms per residual family (EARR, IEARR; ARRs in batch): J_L of
each family against a direct numpy computation over a recorded run, thresholds per kind from
the arguments, the model's ``detection.thresholds`` and a ``bgc calibrate`` file, the C
detector against the Python one, and the noisy-motor scenario where only the IEARR's J_L
catches a small actuator fault."""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from bgc.cli import main
from bgc.codegen import load_c, load_python
from bgc.pipeline import run

from .conftest import MODELS
from .test_codegen_python import _motor_run

NAME = "dc_motor_flexible_shaft"
#: The sensor noise of the scenario: 1 mA on the armature current, 0.01 rad/s on the speed.
NOISE = {"i_a": 1e-3, "w_L": 1e-2}
CC = shutil.which("cc") or shutil.which("gcc")


def _reference_jl(r: np.ndarray, dt: float, samples: int, t0: int) -> np.ndarray:
    """J_L (52) straight from its definition: sqrt(dt * sum of r^2 over the `samples` rows
    ending at each row), NaN before row t0 + samples - 1 and where the window holds a NaN."""
    J = np.full(r.shape, np.nan)
    windows = sliding_window_view(r[t0:], samples, axis=0)  # (rows - samples + 1, k, samples)
    J[t0 + samples - 1 :] = np.sqrt((windows**2).sum(axis=-1) * dt)
    return J


@pytest.fixture(scope="module")
def motor(tmp_path_factory):
    """The zoo's motor with an IEARR window in its detection section (T = 10 ms), compiled,
    and two recorded runs with the scenario's seeded sensor noise: fault-free, and with 1 V
    more on the armature than the command from the middle of the run (t = 0.6 s)."""
    folder = tmp_path_factory.mktemp("motor")
    model = folder / f"{NAME}.yaml"
    model.write_text(
        (MODELS / f"{NAME}.yaml")
        .read_text(encoding="utf-8")
        .replace("detection: {dt: 1.0e-4, t0: 0, L_w: 1000}", "detection: {dt: 1.0e-4, T: 0.01}"),
        encoding="utf-8",
    )
    assert "T: 0.01" in model.read_text(encoding="utf-8")
    out = folder / "out"
    assert main(["compile", str(model), "-o", str(out), "-q"]) == 0
    module = load_python(out, NAME)
    compiled = run(model)
    rng = np.random.default_rng(11)
    runs = {}
    for label, fault in (("healthy", 0.0), ("faulty", 1.0)):
        t, y, u = _motor_run(compiled, fault=fault)
        sd = np.array([NOISE[name] for name in module.OUTPUTS])
        runs[label] = (t, y + rng.normal(size=y.shape) * sd, u)
    return {"model": model, "out": out, "module": module, "runs": runs}


def test_each_family_j_l_matches_its_definition(motor):
    """Over the noisy faulty run, stepping sample by sample: J of the EARRs and J_iearr of the
    IEARRs equal J_L computed from its definition over the detector's own r and iearr (and
    the runtime's batch evaluation_function), each family's alarms are its J_L above its own
    thresholds, and `fired` says which family alarmed; the ARRs, streamed because they have
    thresholds, are the batch ARRs, and their J_L and alarms are checked the same way."""
    module = motor["module"]
    t, y, u = motor["runs"]["faulty"]
    dt, samples, t0, window = t[1] - t[0], 500, 40, 100
    arr_limits = np.nanmedian(
        module.evaluation_function(module.arrs(t, y, u), dt, samples, t0), axis=0
    )
    limits = {
        "earrs": [8.5, 690.0],
        "iearrs": {"i_a": 3e-12, "w_L": 3e-10},
        "arrs": dict(zip(module.ARR_ROWS, arr_limits.tolist(), strict=True)),
    }
    detector = module.Detector(dt, samples=samples, t0=t0, window=window, thresholds=limits)
    steps = [detector.step(y[k], u[k]) for k in range(len(t))]
    got = {key: np.array([s[key] for s in steps]) for key in steps[0]}
    thresholds = {
        "earrs": np.array([8.5, 690.0]),
        "iearrs": np.array([3e-12, 3e-10]),
        "arrs": arr_limits,
    }
    np.testing.assert_allclose(got["arr"], module.arrs(t, y, u), rtol=1e-12, atol=0)
    fired = []
    for residual, J, alarm, kind in (
        ("r", "J", "alarm", "earrs"),
        ("iearr", "J_iearr", "alarm_iearr", "iearrs"),
        ("arr", "J_arr", "alarm_arr", "arrs"),
    ):
        reference = _reference_jl(got[residual], dt, samples, t0)
        np.testing.assert_array_equal(np.isnan(got[J]), np.isnan(reference))
        np.testing.assert_allclose(got[J], reference, rtol=1e-9, atol=0)
        batch = module.evaluation_function(got[residual], dt, samples, t0)
        np.testing.assert_allclose(got[J], batch, rtol=1e-12, atol=0)
        flags = np.nan_to_num(reference, nan=-np.inf) > thresholds[kind]
        np.testing.assert_array_equal(got[alarm], flags)
        assert flags.any() and not flags.all()  # both outcomes occur
        fired.append(flags.any(axis=1))
    np.testing.assert_array_equal(got["fired"], np.column_stack(fired))
    # the IEARR is NaN before its window is full (sample `window`), so J_iearr is NaN until
    # J_L's window of `samples` holds only IEARRs
    first = max(t0, window) + samples - 1
    assert np.isnan(got["J_iearr"][:first]).all() and not np.isnan(got["J_iearr"][first:]).any()
    # ARRs, batch: arrs -> evaluation_function -> alarms
    r = module.arrs(t, y, u)
    J = module.evaluation_function(r, dt, samples, t0)
    reference = _reference_jl(r, dt, samples, t0)
    np.testing.assert_allclose(J, reference, rtol=1e-9, atol=0)
    limit = np.nanmedian(reference, axis=0)
    np.testing.assert_array_equal(
        module.alarms(J, limit), np.nan_to_num(reference, nan=-np.inf) > limit
    )


def test_block_run_gives_the_families_of_step(motor):
    """`run` over blocks gives the J_iearr, alarms and `fired` of `step` sample by sample."""
    module = motor["module"]
    t, y, u = (a[:5000] for a in motor["runs"]["faulty"])
    options = {"samples": 700, "t0": 5, "window": 150, "thresholds": {"iearrs": [3e-12, 3e-10]}}
    stepped = module.Detector(t[1] - t[0], **options)
    steps = [stepped.step(y[k], u[k]) for k in range(len(t))]
    blocks = module.Detector(t[1] - t[0], **options)
    blocks._chunk = 613  # chunks that end inside the J_L blocks
    parts = [blocks.run(y[:1234], u[:1234]), blocks.run(y[1234:], u[1234:])]
    for key in ("J_iearr", "alarm_iearr", "fired"):
        mine = np.concatenate([part[key] for part in parts])
        reference = np.array([s[key] for s in steps])
        np.testing.assert_allclose(mine, reference, rtol=1e-12, atol=0)
    assert "alarm" not in steps[0] and "alarm" not in parts[0]


def test_an_iearr_threshold_alone_raises_an_alarm(motor, tmp_path):
    """IEARR thresholds alone, from the model's detection.thresholds: the detector reads them,
    raises IEARR alarms after the fault and none before it, and no EARR alarm (it has no
    EARR threshold)."""
    model = tmp_path / f"{NAME}.yaml"
    model.write_text(
        motor["model"]
        .read_text(encoding="utf-8")
        .replace("T: 0.01}", "T: 0.01, t0: 0, L_w: 500, thresholds: {iearrs: {i_a: 3.0e-12}}}"),
        encoding="utf-8",
    )
    assert main(["compile", str(model), "-o", str(tmp_path / "out"), "-q"]) == 0
    module = load_python(tmp_path / "out", NAME)
    t, y, u = motor["runs"]["faulty"]
    detector = module.Detector()
    assert detector.thresholds is None
    assert detector.iearr_thresholds.tolist() == [3e-12, np.inf]  # w_L has none: no alarm
    steps = [detector.step(y[k], u[k]) for k in range(len(t))]
    flags = np.array([s["alarm_iearr"] for s in steps])
    fired = np.array([s["fired"] for s in steps])
    half = len(t) // 2
    assert "alarm" not in steps[0] and not fired[:, 0].any()
    assert not flags[:half].any() and flags[half:, 0].any() and not flags[:, 1].any()
    np.testing.assert_array_equal(fired[:, 1], flags.any(axis=1))


def _write_csv(path: Path, t, y, u) -> None:
    with path.open("w", encoding="utf-8") as handle:
        handle.write("t,V,i_a,w_L\n")
        for k in range(len(t)):
            handle.write(",".join(repr(float(v)) for v in (t[k], u[k, 0], *y[k])) + "\n")


def test_calibrated_iearr_thresholds_catch_a_small_actuator_fault_in_noise(motor, tmp_path):
    """The motor with 1 mA / 0.01 rad/s sensor noise: `bgc calibrate` on a fault-free run
    (margin 1.5) writes thresholds for the EARRs and the IEARRs; the detector built from the
    file alarms on neither family before the 1 V actuator fault (another noise draw) and the
    IEARR family's alarm fires within 50 ms of it."""
    t, y, u = motor["runs"]["healthy"]
    data = tmp_path / "healthy.csv"
    _write_csv(data, t, y, u)
    calibration = tmp_path / "calibration.json"
    arguments = [str(motor["model"]), str(data), "-o", str(calibration), "--margin", "1.5"]
    assert main(["calibrate", *arguments]) == 0
    record = json.loads(calibration.read_text(encoding="utf-8"))
    assert set(record["thresholds"]) == {"arrs", "earrs", "iearrs"}
    module = motor["module"]
    detector = module.Detector(calibration=calibration)
    assert detector.window == 100  # T = 10 ms of the model, at dt = 1e-4
    assert detector.iearr_thresholds.tolist() == [
        record["thresholds"]["iearrs"][row] for row in module.ROWS
    ]
    t, y, u = motor["runs"]["faulty"]
    result = detector.run(y, u)
    onset = int(np.argmax(t >= 0.6))
    fired = result["fired"]
    assert not fired[:onset].any()
    within = onset + round(0.05 / (t[1] - t[0]))
    assert fired[onset:within, 1].any()
    assert not fired[:, 0].any()  # the EARRs' J_L, in the noise, never reaches its thresholds


def test_bad_thresholds_are_refused(motor, tmp_path):
    module = motor["module"]
    with pytest.raises(ValueError, match="unknown residual kind 'iearr'"):
        module.Detector(1e-4, window=10, thresholds={"iearr": [1.0, 1.0]})
    with pytest.raises(ValueError, match="unknown row 'x'; the rows are i_a, w_L"):
        module.Detector(1e-4, window=10, thresholds={"iearrs": {"x": 1.0}})
    with pytest.raises(ValueError, match=r"thresholds.earrs: expected 2 numbers"):
        module.Detector(1e-4, thresholds=[1.0, 2.0, 3.0])
    # the zoo's motor has no detection.T: no window unless given
    assert main(["compile", str(MODELS / f"{NAME}.yaml"), "-o", str(tmp_path), "-q"]) == 0
    windowless = load_python(tmp_path, NAME)
    with pytest.raises(ValueError, match="IEARR thresholds need an IEARR window"):
        windowless.Detector(1e-4, thresholds={"iearrs": [1.0, 1.0]})
    assert windowless.Detector(1e-4, window=10, thresholds={"iearrs": [1.0, 1.0]}).window == 10


@pytest.mark.skipif(not CC, reason="no C compiler")
def test_c_detector_gives_the_families_of_the_python_one(motor):
    """The C detector, given the three families' thresholds, writes the J_iearr, the ARRs and
    their J_L, the alarms of each family and `fired` of the Python detector on the noisy
    faulty run, step by step and in one block."""
    module, c = motor["module"], load_c(motor["out"])
    t, y, u = motor["runs"]["faulty"]
    dt, options = t[1] - t[0], {"samples": 500, "t0": 40, "window": 100}
    arr_limits = np.nanmedian(
        module.evaluation_function(module.arrs(t, y, u), dt, 500, 40), axis=0
    ).tolist()
    limits = {"earrs": [8.5, 690.0], "iearrs": [3e-12, 3e-10], "arrs": arr_limits}
    ours = module.Detector(dt, thresholds=limits, **options)
    theirs = c.detector(dt, arrs=True, **options)
    a = [ours.step(y[k], u[k]) for k in range(len(t))]
    b = [theirs.step(y[k], u[k], thresholds=limits) for k in range(len(t))]
    block = c.detector(dt, arrs=True, **options).run(y, u, thresholds=limits)
    for key in ("J", "iearr", "J_iearr", "arr", "J_arr"):
        reference = np.array([s[key] for s in a])
        mine = np.array([s[key] for s in b])
        np.testing.assert_array_equal(np.isnan(mine), np.isnan(reference))
        # round-off of the C loops against Python's sums, to the scale of each quantity
        scale = np.nanmax(np.abs(reference))
        np.testing.assert_allclose(mine, reference, rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(block[key], reference, rtol=1e-9, atol=1e-9 * scale)
    for key in ("alarm", "alarm_iearr", "alarm_arr", "fired"):
        reference = np.array([s[key] for s in a])
        np.testing.assert_array_equal(np.array([s[key] for s in b]), reference)
        np.testing.assert_array_equal(block[key], reference)
        assert reference.any()
    alone = c.detector(dt, **options)
    steps = [alone.step(y[k], u[k], thresholds={"iearrs": limits["iearrs"]}) for k in range(999)]
    assert "alarm" not in steps[-1] and "alarm_iearr" in steps[-1]


def test_calibrated_iearr_thresholds_catch_a_fourfold_load_friction_in_noise(tmp_path):
    """The same noisy motor, with a sliding IEARR of 30 ms and J_L over 200 samples: from
    t = 0.6 s the load friction b_L is four times its value. The plant is integrated by
    solve_ivp through the module's state_derivative (checked against the symbolic equations
    by the codegen tests) with b_L switched at the fault; `bgc calibrate` on the fault-free
    run (margin 1.5); the calibrated detector raises no alarm before the fault and its IEARR
    family fires within 50 ms of it."""
    from scipy.integrate import solve_ivp

    model = tmp_path / f"{NAME}.yaml"
    model.write_text(
        (MODELS / f"{NAME}.yaml")
        .read_text(encoding="utf-8")
        .replace(
            "detection: {dt: 1.0e-4, t0: 0, L_w: 1000}",
            "detection: {dt: 1.0e-4, L_w: 200, T: 0.03}",
        ),
        encoding="utf-8",
    )
    assert main(["compile", str(model), "-o", str(tmp_path / "out"), "-q"]) == 0
    module = load_python(tmp_path / "out", NAME)
    rng = np.random.default_rng(3)
    sines = [(rng.uniform(1, 4), rng.uniform(2, 80), rng.uniform(0, 6.3)) for _ in range(6)]

    def command(t):
        return sum(a * np.sin(w * t + phase) for a, w, phase in sines)

    dt, onset = 1e-4, 0.6
    t = np.arange(12001) * dt
    u = command(t)[:, None]
    faulty_params = {"b_L": 4 * module.PARAMETERS["b_L"]}
    noise = np.random.default_rng(11)

    def measured(fault: bool) -> np.ndarray:
        def rates(time, x):
            params = faulty_params if fault and time >= onset else None
            return module.state_derivative(x[None], np.array([[command(time)]]), params)[0]

        with (
            pytest.warns(UserWarning, match="differs from the value")
            if fault
            else contextlib.nullcontext()
        ):
            run_ = solve_ivp(
                rates, (0, t[-1]), np.zeros(4), t_eval=t, rtol=1e-10, atol=1e-12, max_step=1e-3
            )
        y = module.outputs(run_.y.T, u)
        return y + noise.normal(size=y.shape) * np.array([NOISE[n] for n in module.OUTPUTS])

    data = tmp_path / "healthy.csv"
    _write_csv(data, t, measured(False), u)
    calibration = tmp_path / "calibration.json"
    arguments = [str(model), str(data), "-o", str(calibration), "--margin", "1.5"]
    assert main(["calibrate", *arguments]) == 0
    detector = module.Detector(calibration=calibration)
    assert detector.window == 300 and detector.samples == 200
    fired = detector.run(measured(True), u)["fired"]
    start = int(np.argmax(t >= onset))
    assert not fired[:start].any()
    assert fired[start : start + round(0.05 / dt), 1].any()
    assert not fired[:, 0].any()  # the EARRs' J_L, in the noise, never reaches its thresholds
