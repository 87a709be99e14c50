"""Fault scenarios: the section's checks, the simulated plant against closed-form solutions,
the injected faults, disturbances and noise, the evaluation, ``bgc simulate``.

The plant is a parallel RC circuit in SI units driven by a current source ``u`` (A), its
capacitor voltage measured: ``q' = u - q / (R C)``, ``y = q / C``. For a piecewise-constant
input the solution is exact on each piece, ``q(t) = q(a) e^{-(t-a)/tau} + I tau (1 -
e^{-(t-a)/tau})`` with ``tau = R C``: the reference every run is checked against.
"""

from __future__ import annotations

import io
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bgc.bondgraph.errors import ModelError
from bgc.cli import main
from bgc.pipeline import generated_module, run_text
from bgc.simulation.detect import Family, evaluate
from bgc.simulation.plant import simulate_plant
from bgc.simulation.signals import bind
from bgc.simulation.study import study

from .conftest import MODELS

R, C = 1.0e3, 1.0e-6  # ohm, farad: tau = 1 ms
TAU = R * C

RC = """\
bgc: 1
name: rc
parameters: {{R: {R}, C: {C}}}
inputs: [u]
elements:
  src: {{type: Sf, flow: u}}
  j: {{type: "0"}}
  r: {{type: R, resistance: R}}
  c: {{type: C, capacitance: C}}
  y: {{type: De, measures: effort}}
bonds: [src -> j, j -> r, j -> c, j -> y]
{sections}
"""


def _model(sections: str) -> str:
    return RC.format(R=R, C=C, sections=textwrap.dedent(sections))


def _compiled(sections: str, tmp_path: Path | None = None):
    filename = str((tmp_path or Path(".")) / "rc.yaml")
    return run_text(_model(sections), filename, until="plant")


def _piecewise(t: np.ndarray, pieces: list[tuple[float, float, float]], tau=TAU) -> np.ndarray:
    """q(t) for the current I on [a, b) of each (a, b, I), from q(0) = 0; ``tau`` may be a
    list (one per piece)."""
    q = np.zeros_like(t)
    start = 0.0
    taus = tau if isinstance(tau, list) else [tau] * len(pieces)
    for (a, b, current), time_constant in zip(pieces, taus, strict=True):
        inside = (t >= a) & (t <= b)
        decay = np.exp(-(t[inside] - a) / time_constant)
        q[inside] = start * decay + current * time_constant * (1 - decay)
        end = math.exp(-(b - a) / time_constant)
        start = start * end + current * time_constant * (1 - end)
    return q


def _run(sections: str, name: str, tmp_path: Path | None = None):
    compiled = _compiled(sections, tmp_path)
    module = generated_module(compiled)
    scenario = next(s for s in compiled.model.sections.scenarios if s.name == name)
    return simulate_plant(module, bind(scenario, compiled))


def test_a_pulse_fault_on_the_source_matches_the_closed_form():
    plant = _run(
        """\
        faults: [{name: f_in, at: src}]
        scenarios:
          - name: pulse
            duration: 5.0e-3
            dt: 1.0e-5
            inputs: {u: "1e-3"}
            faults: [{fault: f_in, profile: pulse, start: 1.5e-3, width: 2.0e-4, size: 2e-3}]
        """,
        "pulse",
    )
    pieces = [(0, 1.5e-3, 1e-3), (1.5e-3, 1.7e-3, 3e-3), (1.7e-3, 5e-3, 1e-3)]
    expected = _piecewise(plant.t, pieces) / C
    assert plant.t[-1] == pytest.approx(5e-3) and len(plant.t) == 501
    np.testing.assert_allclose(plant.y[:, 0], expected, rtol=1e-6, atol=1e-9 * expected.max())
    # the fault signal as recorded: 2 mA on [1.5, 1.7) ms
    on = (plant.t >= 1.5e-3 - 1e-12) & (plant.t < 1.7e-3 - 1e-12)
    np.testing.assert_array_equal(plant.f[:, 0], np.where(on, 2e-3, 0.0))


def test_a_component_fault_changes_the_parameter_in_the_equations():
    # R doubles at 2 ms: the time constant doubles from there on (a linearisation would
    # keep tau and add a term)
    plant = _run(
        """\
        scenarios:
          - name: resistor
            duration: 6.0e-3
            dt: 1.0e-5
            inputs: {u: "1e-3"}
            faults: [{parameter: R, profile: step, start: 2.0e-3, size: 1000}]
        """,
        "resistor",
    )
    q = _piecewise(plant.t, [(0, 2e-3, 1e-3), (2e-3, 6e-3, 1e-3)], tau=[TAU, 2 * TAU])
    np.testing.assert_allclose(plant.y[:, 0], q / C, rtol=1e-6, atol=1e-9)
    # towards the new R times the current, 2 V (not 1 V), from 1 - e^-2 V at 2 ms
    at_onset = 1 - math.exp(-2)
    assert plant.y[-1, 0] == pytest.approx(2 + (at_onset - 2) * math.exp(-2), rel=1e-6)


def test_matrix_faults_and_disturbances_enter_through_their_columns():
    # Q1 adds f to q' (A), Q2 adds 0.5 f to y (V); D1 adds 2 d to q'
    plant = _run(
        """\
        faults: {Q1: [[1.0]], Q2: [[0.5]]}
        disturbances: {D1: [[2.0]], D2: [[0.0]]}
        scenarios:
          - name: both
            duration: 4.0e-3
            dt: 1.0e-5
            disturbances: {d1: "1e-4"}
            faults: [{fault: f1, profile: step, start: 1.0e-3, size: 5e-4}]
        """,
        "both",
    )
    q = _piecewise(plant.t, [(0, 1e-3, 2e-4), (1e-3, 4e-3, 2e-4 + 5e-4)])
    sensor = np.where(plant.t >= 1e-3 - 1e-12, 0.5 * 5e-4, 0.0)
    np.testing.assert_allclose(plant.y[:, 0], q / C + sensor, rtol=1e-6, atol=1e-9)


def test_a_ramp_fault_and_a_held_file_input(tmp_path):
    (tmp_path / "current.csv").write_text("t,i\n0,1e-3\n2e-3,0\n", encoding="utf-8")
    plant = _run(
        """\
        scenarios:
          - name: file
            duration: 4.0e-3
            dt: 1.0e-5
            inputs: {u: {file: current.csv, column: i, interpolate: hold}}
        """,
        "file",
        tmp_path,
    )
    q = _piecewise(plant.t, [(0, 2e-3, 1e-3), (2e-3, 4e-3, 0.0)])
    np.testing.assert_allclose(plant.y[:, 0], q / C, rtol=1e-6, atol=1e-9)


def test_a_file_input_without_interpolation_follows_the_detectors_hold(tmp_path):
    """detection.input_hold: zoh holds a file input (the step response of the closed form);
    the default (foh) interpolates it linearly; a disturbance file stays linear."""
    (tmp_path / "current.csv").write_text("t,i\n0,1e-3\n2e-3,0\n", encoding="utf-8")
    scenario = """\
        scenarios:
          - name: file
            duration: 4.0e-3
            dt: 1.0e-5
            inputs: {u: {file: current.csv, column: i}}
        """
    held = _run("        detection: {input_hold: zoh}\n" + scenario, "file", tmp_path)
    q = _piecewise(held.t, [(0, 2e-3, 1e-3), (2e-3, 4e-3, 0.0)])
    np.testing.assert_allclose(held.y[:, 0], q / C, rtol=1e-6, atol=1e-9)
    linear = _run(scenario, "file", tmp_path)
    np.testing.assert_allclose(linear.u[:, 0], np.interp(linear.t, [0, 2e-3], [1e-3, 0]))


def _ramp_response(t: np.ndarray, slope: float, start: float = 0.0) -> np.ndarray:
    """q(t) of the current ``slope (t - start)`` from ``start`` on (zero before)."""
    s = np.clip(t - start, 0.0, None)
    return slope * TAU * (s - TAU * (1 - np.exp(-s / TAU)))


def test_a_linear_npz_input_and_a_drift_fault(tmp_path):
    # the current rises linearly (npz samples, linear interpolation) and a drift on the
    # source adds rate (t - start): two ramp responses, superposed
    slope, rate, start = 0.5, 0.25, 1.0e-3
    np.savez(tmp_path / "ramp.npz", t=np.array([0.0, 4e-3]), i=np.array([0.0, 4e-3 * slope]))
    plant = _run(
        f"""\
        faults: [{{name: f_in, at: src}}]
        scenarios:
          - name: drift
            duration: 4.0e-3
            dt: 1.0e-5
            inputs: {{u: {{file: ramp.npz, column: i}}}}
            faults: [{{fault: f_in, profile: drift, start: {start}, rate: {rate}}}]
        """,
        "drift",
        tmp_path,
    )
    q = _ramp_response(plant.t, slope) + _ramp_response(plant.t, rate, start)
    np.testing.assert_allclose(plant.y[:, 0], q / C, rtol=1e-6, atol=1e-9)


def test_the_fault_profiles():
    from bgc.bondgraph.scenarios import FaultEvent
    from bgc.simulation.signals import profile, profile_at

    t = np.array([0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0])
    events: dict[str, tuple[FaultEvent, list[float]]] = {
        "step": (FaultEvent("f", "fault", "step", 1.0, size=2.0), [0, 2, 2, 2, 2, 2, 2]),
        "pulse": (
            FaultEvent("f", "fault", "pulse", 1.0, size=2.0, width=1.0),
            [0, 2, 2, 0, 0, 0, 0],
        ),
        "ramp": (
            FaultEvent("f", "fault", "ramp", 1.0, size=4.0, end=3.0),
            [0, 0, 1, 2, 3, 4, 4],
        ),
        "drift": (FaultEvent("f", "fault", "drift", 2.0, rate=0.5), [0, 0, 0, 0, 0.25, 0.5, 1]),
    }
    for name, (event, expected) in events.items():
        np.testing.assert_allclose(profile(event)(t), expected, err_msg=name)
        np.testing.assert_allclose([profile_at(event)(v) for v in t], expected, err_msg=name)
    import sympy

    from bgc.bondgraph.model import TIME

    wave = FaultEvent("f", "fault", "expression", 2.0, expression=sympy.sin(TIME))
    sine = np.where(t >= 2.0, np.sin(t), 0.0)
    np.testing.assert_allclose(profile(wave)(t), sine)
    np.testing.assert_allclose([profile_at(wave)(v) for v in t], sine)


NOISY = """\
scenarios:
  - name: noisy
    duration: 0.05
    dt: 1.0e-5
    inputs: {u: "1e-3*sin(2000*t)"}
    noise: {y: {relative: 2%}}
    seed: 7
  - name: other_seed
    duration: 0.05
    dt: 1.0e-5
    inputs: {u: "1e-3*sin(2000*t)"}
    noise: {all: {std: 0.01}}
    seed: 8
"""


def test_noise_is_relative_to_the_clean_range_and_seeded():
    compiled = run_text(_model(NOISY), "rc.yaml", until=("arrs", "ir"))
    result = study(compiled)
    noisy, other = result.results
    clean = noisy.plant.y[:, 0]
    expected = 0.02 * np.ptp(clean)
    assert noisy.noise_std[0] == pytest.approx(expected, rel=1e-12)
    drawn = noisy.y[:, 0] - clean
    # 5001 samples: the sample standard deviation is within a few percent of sigma
    assert np.std(drawn) == pytest.approx(expected, rel=0.05)
    assert abs(np.mean(drawn)) < 4 * expected / math.sqrt(len(drawn))
    assert np.std(other.y[:, 0] - other.plant.y[:, 0]) == pytest.approx(0.01, rel=0.05)
    again = study(compiled, ["noisy"]).results[0]
    np.testing.assert_array_equal(again.y, noisy.y)


def test_the_arr_of_the_simulated_plant_sees_a_component_fault():
    # ARR of the node: u - C dy/dt - y / R = 0 with the nominal R; after R doubles it is
    # y / R' - y / R = -y / (2 R) exactly (the derivative by a backward difference: dt^2)
    compiled = run_text(
        _model(
            """\
            detection: {dt: 1.0e-6, t0: 0, L_w: 50}
            scenarios:
              - name: resistor
                duration: 6.0e-3
                inputs: {u: "1e-3"}
                faults: [{parameter: R, profile: step, start: 2.0e-3, size: 1000}]
            """
        ),
        "rc.yaml",
        until=("arrs", "ir"),
    )
    result = study(compiled).results[0]
    family = result.detected.families["arrs"]
    y = result.plant.y[:, 0]
    t = result.plant.t
    after = t > 2.1e-3
    scale = 1e-3  # the node's currents
    residual = family.r[:, 0] * np.sign(family.r[after, 0].mean())
    np.testing.assert_allclose(residual[after], y[after] / (2 * R), rtol=2e-3, atol=1e-6 * scale)
    before = (t > 5e-5) & (t < 1.99e-3)
    assert np.abs(family.r[before, 0]).max() < 1e-5 * scale


def _family(J: np.ndarray) -> Family:
    return Family("earrs", ("y",), np.zeros_like(J), J)


def test_evaluation_reports_delay_false_alarms_and_sustained():
    t = np.arange(100) * 0.01
    J = np.full((100, 1), 0.5)
    J[:10] = np.nan  # the window is not full yet
    J[30] = 2.0  # a false alarm before the onset at 0.5 s
    J[55:80] = 2.0  # the alarm 0.05 s after the onset, held until 0.8 s
    found = evaluate(_family(J), {"y": 1.0}, t, onset=0.5, end=0.8)["y"]
    assert found["false_alarms"] == 1 and found["first_false_alarm"] == pytest.approx(0.3)
    assert found["first_alarm"] == pytest.approx(0.55)
    assert found["delay"] == pytest.approx(0.05)
    assert found["sustained"] is True
    assert found["sup_fault_free"] == 2.0
    dropped = J.copy()
    dropped[70] = 0.5
    assert evaluate(_family(dropped), {"y": 1.0}, t, 0.5, 0.8)["y"]["sustained"] is False
    healthy = evaluate(_family(np.full((100, 1), 0.5)), {"y": 1.0}, t, None, None)["y"]
    assert healthy["false_alarms"] == 0 and "delay" not in healthy


BAD = """\
faults: [{name: f_in, at: src}]
detection: {dt: 1.0e-3}
scenarios:
  - name: a
    duration: 0.0105
    inputs: {v: "1", u: "sin("}
    faults:
      - {fault: f_out, profile: step, size: 1}
      - {fault: f_in, profile: pulse, size: 1}
      - {parameter: Rx, profile: ramp, size: 1, end: 1}
      - {fault: f_in, profile: step}
    noise: {y: {std: -1}, z: {std: 1}}
  - name: b
    duration: 1
    disturbances: {d1: "1"}
    inputs: {u: {file: missing_column.csv}}
  - name: a
    duration: 1
"""


def test_every_problem_of_the_section_at_once_with_its_line(tmp_path):
    (tmp_path / "missing_column.csv").write_text("t,w\n0,1\n1,2\n", encoding="utf-8")
    with pytest.raises(ModelError) as raised:
        run_text(_model(BAD), str(tmp_path / "rc.yaml"), until="load")
    text = str(raised.value)
    lines = {p.line for p in raised.value.problems}
    for expected in (
        "expected a whole number of samples of dt = 0.001 s, found 0.0105 s",
        "no input named 'v'",
        "scenarios[0].inputs.u: not a valid expression",
        "no fault named 'f_out'",
        "profile pulse needs width",
        "no parameter named 'Rx'",
        "profile step needs size",
        "scenarios[0].noise.y.std: expected a nonnegative finite number, found int -1",
        "no output named 'z'",
        "no disturbance named 'd1'; the model has no disturbances",
        "missing_column.csv: no column u; found t, w",
        "'a' is already a scenario on line",
    ):
        assert expected in text, expected
    assert len(lines) >= 10  # each problem at its own line


def test_a_scenario_that_does_not_fit_the_plant(tmp_path):
    compiled = _compiled(
        """\
        scenarios:
          - name: a
            duration: 1.0e-3
            dt: 1.0e-5
            initial: {x: [0, 0]}
        """
    )
    with pytest.raises(ModelError, match=r"initial.x: expected 1 values, one per state \(q_c\)"):
        bind(compiled.model.sections.scenarios[0], compiled)


CLI_MODEL = """\
faults: [{name: f_in, at: src}]
detection: {dt: 1.0e-5, t0: 0, L_w: 20, margin: 1.5}
scenarios:
  - name: healthy
    duration: 2.0e-3
    inputs: {u: "1e-3*sin(3000*t)"}
  - name: faulty
    duration: 2.0e-3
    inputs: {u: "1e-3*sin(3000*t)"}
    faults: [{fault: f_in, profile: step, start: 1.0e-3, size: 1e-3}]
"""


def test_simulate_writes_deterministic_files(tmp_path, capsys):
    model = tmp_path / "rc.yaml"
    model.write_text(_model(CLI_MODEL), encoding="utf-8")
    first, second = tmp_path / "one", tmp_path / "two"
    assert main(["simulate", str(model), "-o", str(first), "-q"]) == 0
    assert main(["simulate", str(model), "-o", str(second), "-q"]) == 0
    names = sorted(p.name for p in first.iterdir())
    assert names == sorted(p.name for p in second.iterdir())
    assert {"healthy.npz", "faulty.npz", "scenarios.json", "scenarios.md"} <= set(names)
    assert "faulty-evaluation.png" in names and "faulty-residuals.svg" in names
    for name in names:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    with np.load(first / "faulty.npz") as data:
        assert {"t", "u", "y", "y_clean", "f:f_in", "arrs:y", "J_arrs:y"} <= set(data.files)
        assert len(data["t"]) == 201
    report = (first / "scenarios.md").read_text(encoding="utf-8")
    assert "## faulty" in report and "faulty-evaluation.png" in report
    # the healthy run sets the thresholds; the step in the source current is seen at once
    import json

    summary = json.loads((first / "scenarios.json").read_text(encoding="utf-8"))
    faulty = summary["scenarios"][1]["residuals"]["arrs"]["y"]
    assert faulty["false_alarms"] == 0 and faulty["delay"] is not None
    assert faulty["delay"] < 1e-4
    # docs/json-format.md lists exactly the keys written, at each of the three levels
    documented = _documented_summary_keys()
    assert documented[0] == set(summary)
    assert documented[1] == set(summary["scenarios"][1])
    assert documented[2] == set(faulty)


def _documented_summary_keys() -> list[set[str]]:
    import re

    text = (MODELS.parent / "docs" / "json-format.md").read_text(encoding="utf-8")
    section = text.split("## Scenario summary", 1)[1].split("\n## ", 1)[0]
    tables = []
    for block in section.split("\n\n"):
        rows = [line for line in block.splitlines() if line.startswith("| `")]
        if rows:
            keys = set()
            for row in rows:
                keys |= set(re.findall(r"`([^`]+)`", row.split("|")[1]))
            tables.append(keys)
    return tables


def test_simulate_csv_without_plots(tmp_path):
    model = tmp_path / "rc.yaml"
    model.write_text(_model(CLI_MODEL), encoding="utf-8")
    out = tmp_path / "out"
    args = ["simulate", str(model), "-o", str(out), "-q", "--format", "csv", "--no-plots"]
    assert main([*args, "--scenario", "faulty"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "faulty.csv",
        "healthy.csv",  # its thresholds' reference runs too
        "scenarios.json",
        "scenarios.md",
    ]
    table = np.loadtxt(io.StringIO((out / "faulty.csv").read_text()), delimiter=",", skiprows=1)
    assert table.shape[0] == 201


def test_simulate_takes_thresholds_from_a_calibration_file(tmp_path, capsys):
    import json

    model = tmp_path / "rc.yaml"
    model.write_text(_model(CLI_MODEL), encoding="utf-8")
    runs = tmp_path / "runs"
    common = ["-q", "--format", "csv", "--no-plots"]
    assert main(["simulate", str(model), "-o", str(runs), *common, "--scenario", "healthy"]) == 0
    calibration = tmp_path / "rc_calibration.json"
    data = runs / "healthy.csv"
    assert main(["calibrate", str(model), str(data), "-o", str(calibration)]) == 0
    out = tmp_path / "out"
    args = ["simulate", str(model), "-o", str(out), *common, "--scenario", "faulty"]
    assert main([*args, "--calibration", str(calibration)]) == 0
    summary = json.loads((out / "scenarios.json").read_text(encoding="utf-8"))
    # only the scenario asked for runs: its thresholds are the file's
    assert [s["name"] for s in summary["scenarios"]] == ["faulty"]
    (faulty,) = summary["scenarios"]
    assert faulty["thresholds_from"] == "calibration file"
    recorded = json.loads(calibration.read_text(encoding="utf-8"))["thresholds"]["arrs"]["y"]
    assert faulty["residuals"]["arrs"]["y"]["threshold"] == recorded
    # a file for another model (another digest) is refused, nothing written
    other = tmp_path / "other.json"
    record = json.loads(calibration.read_text(encoding="utf-8"))
    other.write_text(json.dumps({**record, "digest": "0" * 64}), encoding="utf-8")
    capsys.readouterr()
    nowhere = ["simulate", str(model), "-o", str(tmp_path / "none"), *common]
    assert main([*nowhere, "--calibration", str(other)]) == 2
    assert "calibrated for another model or version" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_simulate_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    model = tmp_path / "rc.yaml"
    model.write_text(_model(BAD), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["simulate", str(model), "-o", str(out)]) == 2
    assert "problems in the model" in capsys.readouterr().err
    assert not out.exists()
    good = tmp_path / "good.yaml"
    good.write_text(_model(CLI_MODEL), encoding="utf-8")
    assert main(["simulate", str(good), "-o", str(out), "--scenario", "nope"]) == 2
    assert "no scenario named nope" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_the_papers_orderings_hold_on_the_example():
    """docs/paper.md: the claims of the paper's section 4 that can be checked (ERRATA 17)."""
    from bgc.pipeline import run

    result = study(run(MODELS / "single_link_manipulator.yaml", until=("arrs", "ir")))
    by = {r.scenario.name: r for r in result.results}

    def sup(name: str, family: str) -> np.ndarray:
        return np.array([e["sup"] for e in by[name].evaluation[family].values()])

    # scenario 1: the IEARR thresholds far below the ARR ones, the EARRs below them
    assert np.all(sup("fault_free", "iearrs") < 1e-3 * sup("fault_free", "arrs"))
    assert np.all(sup("fault_free", "earrs") < sup("fault_free", "arrs"))
    # scenarios 4 / 1: the IEARR the least sensitive to measurement noise
    ratio = {f: sup("fault_free_noise", f) / sup("fault_free", f) for f in ("arrs", "earrs")}
    iearr = sup("fault_free_noise", "iearrs") / sup("fault_free", "iearrs")
    assert np.all(iearr < 1e-3 * ratio["arrs"]) and np.all(iearr < 1e-3 * ratio["earrs"])
    # scenarios 2 and 3: the faults detected, without false alarms
    for name, family in (("actuator_pulse", "earrs"), ("friction", "iearrs")):
        for entry in by[name].evaluation[family].values():
            assert entry["false_alarms"] == 0 and entry["delay"] is not None


def test_simulate_engines_c_and_python_agree(tmp_path, monkeypatch):
    """The C and the Python streaming detector on the same runs (an RC with an observer and
    a sliding IEARR): the same alarms and delays, the residuals to round-off, and the engine
    in the summary."""
    import json
    import shutil

    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler")
    monkeypatch.setenv("BGC_CACHE_DIR", str(tmp_path / "cache"))
    sections = CLI_MODEL.replace("margin: 1.5}", "margin: 1.5, T: 1.0e-4}")
    model = tmp_path / "rc.yaml"
    model.write_text(_model(sections + "observer: {form: direct, beta: 0.1}\n"), encoding="utf-8")
    runs = {}
    for engine in ("c", "python"):
        out = tmp_path / engine
        assert (
            main(["simulate", str(model), "-o", str(out), "-q", "--no-plots", "--engine", engine])
            == 0
        )
        summary = json.loads((out / "scenarios.json").read_text(encoding="utf-8"))
        assert summary["engine"] == engine
        with np.load(out / "faulty.npz") as data:
            runs[engine] = (summary, {k: data[k] for k in data.files})
    (folder,) = (tmp_path / "cache" / "c").iterdir()  # the C compiled once, kept for reuse
    assert sorted(p.name for p in folder.glob("rc_residuals.*")) == [
        "rc_residuals.c",
        "rc_residuals.h",
    ]
    (c, c_data), (py, py_data) = runs["c"], runs["python"]
    faulty = [s["residuals"] for s in (c["scenarios"][1], py["scenarios"][1])]
    families = {"arrs", "earrs", "iearrs", "earrs_exact", "iearrs_exact"}
    assert set(faulty[0]) == set(faulty[1]) == families
    for family in ("earrs", "iearrs", "earrs_exact", "iearrs_exact"):
        for row, mine in faulty[0][family].items():
            theirs = faulty[1][family][row]
            assert mine["delay"] is not None and mine["false_alarms"] == 0
            for key in ("false_alarms", "first_alarm", "delay", "sustained"):
                assert mine[key] == theirs[key], (family, row, key)
            assert mine["sup"] == pytest.approx(theirs["sup"], rel=1e-9)
    assert set(c_data) == set(py_data)
    for key, reference in py_data.items():
        np.testing.assert_array_equal(np.isnan(c_data[key]), np.isnan(reference), err_msg=key)
        scale = np.nanmax(np.abs(reference)) if np.isfinite(reference).any() else 1.0
        np.testing.assert_allclose(c_data[key], reference, rtol=0, atol=1e-9 * scale, err_msg=key)


def test_simulate_engine_c_without_a_compiler_exits_2(tmp_path, capsys, monkeypatch):
    model = tmp_path / "rc.yaml"
    model.write_text(_model(CLI_MODEL), encoding="utf-8")
    monkeypatch.setattr("bgc.simulation.study.compiler", lambda: None)
    out = tmp_path / "out"
    assert main(["simulate", str(model), "-o", str(out), "-q", "--engine", "c"]) == 2
    assert "needs a C compiler" in capsys.readouterr().err
    assert not out.exists()
    assert main(["simulate", str(model), "-o", str(out), "-q", "--no-plots"]) == 0  # auto
    import json

    assert json.loads((out / "scenarios.json").read_text(encoding="utf-8"))["engine"] == "python"
