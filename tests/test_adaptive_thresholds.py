"""The ARRs' adaptive thresholds a(t) from the declared parameter uncertainty, and the streamed
ARR family |r| > a(t) + m(t).

References, all independent of bgc's output: hand-derived ARRs and thresholds of small
circuits and a mass-spring-damper in SI units; the supremum of |r(theta) - r(theta0)| over
the box's vertices (the exact route's tightness) and over random points of the box (the
interval route's guarantee), with the ARR evaluated by sympy; closed-form signals with exact
derivatives; simulated runs (bgc.simulation) with the parameter anywhere in its box.
"""

from __future__ import annotations

import itertools
import json
import textwrap

import numpy as np
import pytest
import sympy

from bgc.bondgraph.arr import signal
from bgc.bondgraph.errors import ModelError
from bgc.bondgraph.model import TIME
from bgc.cli import main
from bgc.codegen import load_python
from bgc.codegen.c_loader import CDetector, load_c
from bgc.pipeline import generated_module, run_text
from bgc.simulation.plant import simulate_plant
from bgc.simulation.signals import bind

from .conftest import CC, MODELS

#: A series resistor R into a parallel C and R2, driven by a voltage source, its capacitor
#: voltage and its current measured (SI: ohm, farad). By hand: the ARRs are
#: R i - v_in + v = 0 (the source's loop, affine in R) and C v' - i + v / R2 = 0 (the node,
#: R2 in a denominator).
RC = """\
bgc: 1
name: rc_adaptive
parameters:
  R: {{value: 1000, unit: ohm, uncertainty: [900, 1200]}}
  R2: {{value: 2000, unit: ohm, uncertainty: 5%}}
  C: {{value: 1.0e-6, unit: F}}
inputs: [{{name: v_in, unit: V}}]
elements:
  src: {{type: Se, effort: v_in}}
  j1: {{type: "1"}}
  r1: {{type: R, resistance: R}}
  n: {{type: "0"}}
  c: {{type: C, capacitance: C}}
  r2: {{type: R, resistance: R2}}
  vc: {{type: De, measures: effort}}
  am: {{type: Df, measures: flow}}
bonds: [src -> j1, j1 -> r1, j1 -> n, n -> c, n -> r2, n -> vc, j1 -> am]
{sections}
"""
SIGMA_AM, SIGMA_VC, NOISE_K = 1.0e-6, 1.0e-4, 3.0

#: A mass-spring-damper (SI: kg, N s/m, N/m) driven by a force F, its displacement measured:
#: F - m x'' - b x' - k x = 0, affine in m, b and k, with boxes not centred on the values.
MSD = """\
bgc: 1
name: msd
parameters:
  m: {value: 2.0, unit: kg, uncertainty: [1.8, 2.5]}
  b: {value: 0.5, unit: N*s/m, uncertainty: [0.4, 0.55]}
  k: {value: 800, unit: N/m, uncertainty: [700, 1000]}
inputs: [F]
elements:
  force: {type: Se, effort: F}
  j: {type: "1"}
  mass: {type: I, inertance: m}
  damper: {type: R, resistance: b}
  spring: {type: C, capacitance: 1/k}
  x: {type: Df, measures: displacement}
bonds: [force -> j, j -> mass, j -> damper, j -> spring, j -> x]
"""


def _rc(sections: str = "") -> str:
    return RC.format(sections=textwrap.dedent(sections))


def _thresholds(compiled):
    diagnosis = compiled.diagnosis
    assert diagnosis is not None
    return {a.detector: a for a in diagnosis.thresholds}, {
        a.detector: a.expression for a in diagnosis.arrs.arrs
    }


def _deviation(arr: sympy.Expr, model, theta: dict[str, float], point: dict) -> float:
    """|r(theta) - r(theta0)| at one point of the signals, by sympy in exact rationals (the
    floats' cancellation in r(theta) - r(theta0) would blur the comparison)."""
    exact = {key: sympy.Rational(float(value)) for key, value in point.items()}
    nominal = {model.symbols[p.name]: sympy.Rational(p.value) for p in model.parameters}
    true = {**nominal, **{model.symbols[n]: sympy.Rational(v) for n, v in theta.items()}}
    r = arr.xreplace(exact)
    return abs(float((r.xreplace(true) - r.xreplace(nominal)).evalf(40)))


def _signal_point(arr: sympy.Expr, rng: np.random.Generator, scale: float = 1.0) -> dict:
    """Random values (in [-scale, scale]) of every signal atom an ARR reads."""
    atoms = sorted(arr.atoms(sympy.Derivative), key=str) + sorted(
        (f for f in arr.atoms(sympy.Function) if f.args == (sympy.Symbol("t"),)), key=str
    )
    return {a: sympy.Float(rng.uniform(-scale, scale)) for a in atoms}


def test_hand_derived_thresholds_of_a_circuit_in_si_units():
    compiled = run_text(_rc(), "rc.yaml", until="arrs")
    found, arrs = _thresholds(compiled)
    i, v, v_in = signal("am"), signal("vc"), signal("v_in")
    R, R2, C = (compiled.model.symbols[n] for n in ("R", "R2", "C"))
    # the ARRs, by hand (up to sign)
    assert sympy.expand(arrs["am"] - (R * i - v_in + v)) == 0 or (
        sympy.expand(arrs["am"] + (R * i - v_in + v)) == 0
    )
    # exact: c_R = i, box [900, 1200] around 1000: |i| (|1050 - 1000| + 150) = 200 |i|
    assert found["am"].method == "exact"
    assert [p.name for p in found["am"].parameters] == ["R"]
    a = found["am"].threshold
    for value in (-2.5e-3, 1e-3, 7e-4):
        assert float(a.xreplace({i: value})) == pytest.approx(200 * abs(value), rel=1e-12)
    # interval: sup |1/R2 - 1/2000| over [1900, 2100] = 1/1900 - 1/2000, times |v|
    assert found["vc"].method == "interval"
    a = found["vc"].threshold
    assert float(a.xreplace({v: 3.0})) == pytest.approx(3 * (1 / 1900 - 1 / 2000), rel=1e-9)
    assert float(a.xreplace({v: 3.0})) >= 3 * (1 / 1900 - 1 / 2000)  # never below
    assert R2 not in a.free_symbols and C not in a.free_symbols


def test_generated_batch_thresholds_and_noise_margins_match_the_hand_derivation():
    sections = f"detection: {{noise_k: {NOISE_K}, sigma_y: {{am: {SIGMA_AM}, vc: {SIGMA_VC}}}}}"
    module = generated_module(run_text(_rc(sections), "rc.yaml", until="ir"))
    assert module.ARR_ROWS == ("vc", "am") or module.ARR_ROWS == ("am", "vc")
    col = {name: j for j, name in enumerate(module.ARR_ROWS)}
    dt = 1e-5
    t = np.arange(400) * dt
    v = 2.0 * np.sin(2e3 * t) + 0.5
    i = 1e-3 * np.cos(3e3 * t)
    u = (1000 * i + v)[:, None]
    y = np.column_stack([{"vc": v, "am": i}[name] for name in module.OUTPUTS])
    a = module.arr_thresholds(t, y, u)
    m = module.arr_noise_margins(t, y, u)
    np.testing.assert_allclose(a[:, col["am"]], 200 * np.abs(i), rtol=1e-12)
    np.testing.assert_allclose(a[:, col["vc"]], (1 / 1900 - 1 / 2000) * np.abs(v), rtol=1e-9)
    # m = k sqrt(sum over the noisy samples of (the ARR's weight on it)^2 sigma^2): the loop
    # ARR weighs i by R and v by 1; the node ARR C v' (backward difference 1.5, -2, 0.5 over
    # dt) + v / R2 - i weighs the newest v by 1.5 C / dt + 1 / R2, the two before by -2 C / dt
    # and 0.5 C / dt, and i by -1.
    C, R, R2 = 1e-6, 1000.0, 2000.0
    loop = NOISE_K * np.hypot(SIGMA_AM * R, SIGMA_VC)
    node = NOISE_K * np.sqrt(
        SIGMA_VC**2 * ((1.5 * C / dt + 1 / R2) ** 2 + (2 * C / dt) ** 2 + (0.5 * C / dt) ** 2)
        + SIGMA_AM**2
    )
    np.testing.assert_allclose(m[:, col["am"]], loop, rtol=1e-12)
    np.testing.assert_allclose(m[:, col["vc"]], node, rtol=1e-12)
    assert module.ARR_METHODS[col["am"]] == "exact"
    assert module.ARR_METHODS[col["vc"]] == "interval"


def test_exact_threshold_is_the_supremum_attained_at_a_vertex():
    """The mass-spring-damper, closed-form signals and their exact derivatives: a(t) is
    the largest |r(theta) - r(theta0)| over the box's vertices, and no point of the box
    exceeds it."""
    compiled = run_text(MSD, "msd.yaml", until="ir")
    found, arrs = _thresholds(compiled)
    (threshold,) = found.values()
    assert threshold.method == "exact"
    assert [p.name for p in threshold.parameters] == ["b", "k", "m"]
    module = generated_module(compiled)
    model = compiled.model
    boxes = {p.name: p.uncertainty for p in model.parameters}
    omega, t = 37.0, np.linspace(0.0, 0.5, 201)
    exact = {  # x = 0.01 sin(omega t) + 0.002 t: its derivatives
        0: 0.01 * np.sin(omega * t) + 0.002 * t,
        1: 0.01 * omega * np.cos(omega * t) + 0.002,
        2: -0.01 * omega**2 * np.sin(omega * t),
    }
    columns = [exact[order] for _, _, order in module._ARR_THRESHOLDS_SLOTS]
    a = module._arr_thresholds(columns, module._params(None))[:, 0]
    arr = next(iter(arrs.values()))
    x = signal("x")
    rng = np.random.default_rng(7)
    vertices = list(itertools.product(*(boxes[name] for name in ("m", "b", "k"))))
    for sample in range(0, len(t), 20):
        point = {
            x.diff(TIME, 2): exact[2][sample],
            x.diff(TIME): exact[1][sample],
            x: exact[0][sample],
        }
        point = {key: sympy.Float(value) for key, value in point.items()}
        worst = max(
            _deviation(arr, model, dict(zip(("m", "b", "k"), vertex, strict=True)), point)
            for vertex in vertices
        )
        assert a[sample] == pytest.approx(worst, rel=1e-9, abs=1e-15)
        for _ in range(5):
            theta = {name: rng.uniform(*boxes[name]) for name in boxes}
            assert _deviation(arr, model, theta, point) <= a[sample] * (1 + 1e-12)


@pytest.mark.parametrize("which", ["rc", "manipulator"])
def test_interval_threshold_bounds_every_point_of_the_box(which):
    """A parameter in a denominator (R2 of the circuit) and a product of two uncertain
    parameters (m h of the manipulator's gravity): sampled over the box and the signals,
    |r(theta) - r(theta0)| never exceeds a."""
    if which == "rc":
        compiled = run_text(_rc(), "rc.yaml", until="arrs")
        detector, scale = "vc", 5.0
    else:
        path = MODELS / "single_link_manipulator_uncertain.yaml"
        compiled = run_text(path.read_text(), str(path), until="arrs")
        detector, scale = "y2", 3.0
    found, arrs = _thresholds(compiled)
    threshold, arr = found[detector], arrs[detector]
    assert threshold.method == "interval"
    model = compiled.model
    boxes = {p.name: (p.lo, p.hi) for p in threshold.parameters}
    rng = np.random.default_rng(11)
    for _ in range(60):
        point = _signal_point(arr, rng, scale)
        a = float(threshold.threshold.xreplace(point).xreplace(model.parameter_values))
        corners = list(itertools.product(*boxes.values()))
        thetas = [dict(zip(boxes, c, strict=True)) for c in corners]
        thetas += [{n: rng.uniform(*b) for n, b in boxes.items()} for _ in range(10)]
        assert max(_deviation(arr, model, theta, point) for theta in thetas) <= a


def test_the_manipulator_thresholds_say_which_arrs_are_exact():
    path = MODELS / "single_link_manipulator_uncertain.yaml"
    compiled = run_text(path.read_text(), str(path), until="arrs")
    found, _ = _thresholds(compiled)
    assert found["y1"].method == "exact"  # B and K enter the motor's ARR affinely
    assert [p.name for p in found["y1"].parameters] == ["B", "K"]
    assert found["y2"].method == "interval"  # m h in the gravity term
    assert [p.name for p in found["y2"].parameters] == ["K", "h", "m"]


def _simulated(sections: str, resistance: float):
    """The circuit's simulated outputs with R at ``resistance`` from t = 0 (a parameter
    fault of the scenario), no disturbance, no noise."""
    size = resistance - 1000.0
    scenario = f"""\
    scenarios:
      - name: run
        duration: 0.01
        dt: 1.0e-5
        inputs: {{v_in: "5*sin(2000*t) + 2*cos(700*t)"}}
        faults: [{{parameter: R, profile: step, start: 0, size: {size!r}}}]
    """
    compiled = run_text(_rc(sections + textwrap.dedent(scenario)), "rc.yaml", until="ir")
    module = generated_module(compiled)
    run = simulate_plant(module, bind(compiled.model.sections.scenarios[0], compiled))
    u = run.u_signal
    return module, run.t, run.y, u


@pytest.mark.parametrize("resistance", [900.0, 1200.0, 1000.0, 1111.0, 943.5])
def test_simulated_runs_with_the_parameter_in_its_box_never_exceed_the_threshold(resistance):
    """The loop ARR reads no derivative: on the simulated plant with R anywhere in its box
    (the vertices included), |r| <= a(t) at every sample; at a vertex a(t) is attained."""
    module, t, y, u = _simulated("", resistance)
    col = module.ARR_ROWS.index("am")
    r = module.arrs(t, y, u)[:, col]
    a = module.arr_thresholds(t, y, u)[:, col]
    assert np.all(np.abs(r) <= a * (1 + 1e-9) + 1e-15)
    if resistance in (900.0, 1200.0):
        big = a > 1e-3 * a.max()
        ratio = np.abs(r[big]) / a[big]
        if resistance == 1200.0:  # the vertex of the supremum: R - R0 = 200 = a / |i|
            np.testing.assert_allclose(ratio, 1.0, rtol=1e-6)
        else:
            np.testing.assert_allclose(ratio, 100 / 200, rtol=1e-6)


def _detectors(module, outdir=None):
    """The Python streaming detector, and the C one when a compiler is there."""
    gain = module.OBSERVER_GAIN
    found = [("python", module.Detector(dt=1e-5, samples=100))]
    if outdir is not None and CC:
        found.append(("c", CDetector(load_c(outdir), 1e-5, gain, samples=100)))
    return found


OBSERVED = f"""\
observer: {{ranges: {{q_c: [-1.0e-4, 1.0e-4], v_in: [-10, 10]}}}}
detection: {{dt: 1.0e-5, noise_k: {NOISE_K}, sigma_y: {{am: {SIGMA_AM}, vc: {SIGMA_VC}}}}}
"""


@pytest.mark.parametrize("resistance, alarms", [(1200.0, False), (1500.0, True)])
def test_a_fault_beyond_the_bound_alarms_and_the_box_does_not(resistance, alarms, tmp_path):
    """R = 1500 is outside the box: the loop ARR is (1000 - 1500) i, above a(t) + m(t) =
    200 |i| + m wherever 300 |i| > m; at the box's vertex 1200 nothing alarms (no noise)."""
    module, t, y, u = _simulated(OBSERVED, resistance)
    col = module.ARR_ROWS.index("am")
    current = y[:, module.OUTPUTS.index("am")]
    margin = NOISE_K * np.hypot(SIGMA_AM * 1000.0, SIGMA_VC)
    compiled_dir = tmp_path / "out"
    source = tmp_path / "rc.yaml"
    source.write_text(_rc(OBSERVED))
    assert main(["compile", str(source), "-o", str(compiled_dir)]) == 0
    for engine, detector in _detectors(load_python(compiled_dir), compiled_dir):
        result = detector.run(y, u)
        flags = result["alarm_arr_adaptive"][:, col]
        np.testing.assert_allclose(result["arr"][:, col], module.arrs(t, y, u)[:, col], rtol=1e-12)
        if alarms:
            expected = 300 * np.abs(current) > margin * (1 + 1e-6)
            assert flags[expected].all(), engine
            assert expected.mean() > 0.5
        else:
            assert not result["fired_arr_adaptive"].any(), engine


def test_python_and_c_stream_the_same_arr_family(zoo_outdirs):
    if not CC:
        pytest.skip("no C compiler")
    name = "single_link_manipulator_uncertain"
    module = load_python(zoo_outdirs[name])
    residuals = load_c(zoo_outdirs[name])
    dt = 1e-4
    t = np.arange(2500) * dt
    y = np.column_stack([np.sin(3 * t) + 0.01 * np.sin(90 * t), 0.9 * np.sin(3 * t)])
    u = (2 * np.sin(t))[:, None]
    batch = np.hstack([module.arr_thresholds(t, y, u), module.arr_noise_margins(t, y, u)])
    np.testing.assert_allclose(residuals.arr_thresholds(t, y, u), batch, rtol=1e-12, atol=0)
    python = module.Detector()
    c_block = CDetector(residuals, dt, module.OBSERVER_GAIN, samples=1000, t0=80)
    c_steps = CDetector(residuals, dt, module.OBSERVER_GAIN, samples=1000, t0=80)
    ours = python.run(y[:1200], u[:1200])
    more = [python.step(y[k], u[k]) for k in range(1200, len(t))]
    theirs = c_block.run(y, u)
    stepped = [c_steps.step(y[k], u[k]) for k in range(len(t))]
    for key in ("arr", "J_arr", "arr_bound", "alarm_arr_adaptive", "fired_arr_adaptive"):
        mine = np.concatenate(
            [np.asarray(ours[key], float), [np.asarray(s[key], float) for s in more]]
        )
        np.testing.assert_allclose(np.asarray(theirs[key], float), mine, rtol=1e-12, equal_nan=True)
        each = np.array([np.asarray(s[key], float) for s in stepped])
        np.testing.assert_allclose(each, mine, rtol=1e-12, equal_nan=True)
    # the streamed family is the batch ARRs against a(t) + m(t)
    np.testing.assert_allclose(ours["arr"], module.arrs(t, y, u)[:1200], rtol=1e-12)
    np.testing.assert_allclose(ours["arr_bound"], batch[:1200, :2] + batch[:1200, 2:], rtol=1e-12)


def test_a_parameter_inside_a_function_of_a_signal_gets_no_pretended_bound():
    text = (
        _rc()
        .replace(
            "  src: {type: Se, effort: v_in}", "  src: {type: Se, effort: v_in + sin(phi*v_c)}"
        )
        .replace(
            "  vc: {type: De, measures: effort}", "  vc: {type: De, measures: effort, signal: v_c}"
        )
        .replace(
            "  C: {value: 1.0e-6, unit: F}",
            "  C: {value: 1.0e-6, unit: F}\n  phi: {value: 2, uncertainty: 10%}",
        )
    )
    compiled = run_text(text, "rc.yaml", until="ir")
    found, _ = _thresholds(compiled)
    assert found["am"].method == "none"
    assert found["am"].threshold is None
    assert "mixes uncertain parameters with the signals" in found["am"].reason
    assert compiled.diagnosis is not None
    warnings = compiled.diagnosis.warnings
    assert any("the ARR of 'am' has no adaptive threshold" in w for w in warnings)
    module = generated_module(compiled)
    t = np.arange(10) * 1e-5
    a = module.arr_thresholds(t, np.ones((10, 2)), np.ones((10, 1)))
    assert np.all(np.isinf(a[:, module.ARR_ROWS.index("am")]))


BOX = "R: {value: 1000, unit: ohm, uncertainty: [900, 1200]}"


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            BOX,
            BOX.replace("900", "1100"),
            "lo <= 1000 <= hi (the box must contain the value), found [1100, 1200]",
        ),
        (
            BOX,
            BOX.replace("1200", "950"),
            "lo <= 1000 <= hi (the box must contain the value), found [900, 950]",
        ),
        ("bonds:", "detection: {sigma_y: {vx: 0.1}}\nbonds:", "no detector named 'vx'"),
        ("bonds:", "detection: {noise_k: -1}\nbonds:", "detection.noise_k"),
        ("bonds:", "detection: {sigma_y: {vc: -0.1}}\nbonds:", "detection.sigma_y.vc"),
    ],
)
def test_bad_uncertainty_and_noise_margin_are_located_errors(old, new, message):
    text = _rc().replace(old, new)
    line = next(k for k, row in enumerate(text.splitlines(), 1) if new.split("\n")[0] in row)
    with pytest.raises(ModelError) as caught:
        run_text(text, "rc.yaml", until="load")
    assert f"rc.yaml:{line}:" in str(caught.value)
    assert message in str(caught.value)


def test_the_json_and_the_report_record_the_thresholds(tmp_path):
    source = tmp_path / "rc.yaml"
    source.write_text(_rc())
    assert main(["compile", str(source), "-o", str(tmp_path / "out")]) == 0

    document = json.loads((tmp_path / "out" / "rc_adaptive.json").read_text())
    entries = {e["detector"]: e for e in document["adaptive_thresholds"]}
    assert entries["am"]["method"] == "exact"
    assert entries["am"]["coefficients"] == {"R": "am(t)"}
    assert entries["am"]["parameters"] == [
        {"name": "R", "value": 1000.0, "lo": 900.0, "hi": 1200.0}
    ]
    assert entries["vc"]["method"] == "interval"
    (term,) = entries["vc"]["terms"]
    assert term["factor"] == "1/R2" and term["bound"] >= 1 / 1900 - 1 / 2000
    report = (tmp_path / "out" / "rc_adaptive.md").read_text()
    assert "### Adaptive thresholds" in report
    assert "| `am` | exact | `R` [900, 1200] |" in report


def test_a_module_without_adaptive_thresholds_says_so(zoo_outdirs):
    module = load_python(zoo_outdirs["single_link_manipulator"])
    assert "arr_thresholds" not in module.FEATURES and module.ARR_METHODS == ()
    t = np.arange(10) * 1e-4
    with pytest.raises(ValueError, match="has no adaptive ARR thresholds"):
        module.arr_thresholds(t, np.zeros((10, 2)), np.zeros((10, 1)))
    assert "arr" not in module.Detector().step([0.0, 0.0], [0.0])
    streamed = module.Detector(arrs=True).step([0.0, 0.0], [0.0])  # r and J_L, no bound
    assert "arr" in streamed and "J_arr" in streamed and "arr_bound" not in streamed


def test_simulate_evaluates_the_adaptive_alarm():
    """`bgc simulate`'s study evaluates |r| / (a(t) + m(t)) against 1: no alarm while R stays
    in its box (nominal, then ramped to 1100 inside [900, 1200]), an alarm soon after R leaves
    it on its way to 1500; noise-free, so m(t) = 0, and ramps (no jump of the current for the
    derivative estimates to straddle: their error is not in a(t))."""
    from bgc.simulation.study import study

    scenarios = """\
        detection: {dt: 1.0e-6, L_w: 50}
        scenarios:
          - name: healthy
            duration: 2.0e-3
            inputs: {v_in: "sin(2000*t)"}
          - name: inside
            duration: 2.0e-3
            inputs: {v_in: "sin(2000*t)"}
            faults: [{parameter: R, profile: ramp, start: 1.0e-3, end: 1.5e-3, size: 100}]
          - name: outside
            duration: 2.0e-3
            inputs: {v_in: "sin(2000*t)"}
            faults: [{parameter: R, profile: ramp, start: 1.0e-3, end: 1.5e-3, size: 500}]
        """
    compiled = run_text(_rc(scenarios), "rc_adaptive.yaml", until=("arrs", "ir"))
    found = {r.scenario.name: r for r in study(compiled, engine="python").results}
    for name in ("healthy", "inside", "outside"):
        evaluation = found[name].evaluation["arrs_adaptive"]["am"]
        assert evaluation["threshold"] == 1.0
        assert evaluation["false_alarms"] == 0, name
        if name == "inside":
            assert evaluation["first_alarm"] is None
            assert found[name].evaluation["arrs_adaptive"]["vc"]["first_alarm"] is None
        if name == "outside":  # R leaves the box (1200) 0.2 ms after the ramp starts
            assert evaluation["delay"] is not None and 1.9e-4 < evaluation["delay"] < 3.0e-4
