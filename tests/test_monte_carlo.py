"""Monte-Carlo calibration and evaluation: the Clopper-Pearson bounds and the order statistic
against the binomial law, the drawn parameters against their box, seeds and workers, the
false-alarm and detection rates of fresh runs, the command line's refusals."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import sympy
from scipy import stats

from bgc.bondgraph.scenarios import Signal
from bgc.calibrate import monte_carlo
from bgc.cli import main
from bgc.evaluate import evaluate
from bgc.pipeline import COMPILE, generated_module, run_text
from bgc.simulation import montecarlo as mc

#: An RC in SI units (tau = R C = 1 ms) with declared uncertainty, an observer with a
#: sliding IEARR, measurement noise, and a step fault of the source current.
RC = """\
bgc: 1
name: rc_mc
parameters:
  R: {value: 1000.0, unit: ohm, uncertainty: 5%}
  C: {value: 1.0e-6, unit: F, uncertainty: [0.9e-6, 1.2e-6]}
inputs: [u]
elements:
  src: {type: Sf, flow: u}
  j: {type: "0"}
  r: {type: R, resistance: R}
  c: {type: C, capacitance: C}
  y: {type: De, measures: effort}
bonds: [src -> j, j -> r, j -> c, j -> y]
faults: [{name: f_in, at: src}]
observer: {form: direct, beta: 0.1, ranges: {q_c: [-2.0e-6, 2.0e-6], u: [-2.0e-3, 2.0e-3]}}
detection: {dt: 1.0e-5, t0: 0, L_w: 20, margin: 1.5, T: 1.0e-4}
scenarios:
  - name: healthy
    duration: 1.0e-3
    inputs: {u: "1e-3*sin(3000*t)"}
    noise: {all: {std: 1.0e-3}}
  - name: faulty
    duration: 1.0e-3
    inputs: {u: "1e-3*sin(3000*t)"}
    noise: {all: {std: 1.0e-3}}
    faults: [{fault: f_in, profile: step, start: 5.0e-4, size: 1.0e-3}]
"""
FAMILIES = ("arrs", "earrs", "iearrs")


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mc")
    path = folder / "rc_mc.yaml"
    path.write_text(RC, encoding="utf-8")
    return run_text(RC, str(path), (*COMPILE, "ir"))


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("BGC_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


# -- statistics against the binomial law ------------------------------------------------------


@pytest.mark.parametrize("n", [1, 10, 59, 300])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_upper_bound_without_exceedance_is_the_closed_form(n, confidence):
    # P(no exceedance in n runs) = (1 - p)^n = 1 - confidence
    assert mc.upper_bound(0, n, confidence) == pytest.approx(1 - (1 - confidence) ** (1 / n))
    assert mc.smallest_false_alarm(n, confidence) == mc.upper_bound(0, n, confidence)


@pytest.mark.parametrize(("x", "n"), [(0, 20), (3, 10), (7, 50), (50, 50)])
def test_clopper_pearson_solves_the_binomial_tail_equations(x, n):
    lower, upper = mc.clopper_pearson(x, n, 0.95)
    # the defining equations: P(X >= x | lower) = 2.5 %, P(X <= x | upper) = 2.5 %
    if x > 0:
        assert stats.binom.sf(x - 1, n, lower) == pytest.approx(0.025, rel=1e-6)
    else:
        assert lower == 0.0
    if x < n:
        assert stats.binom.cdf(x, n, upper) == pytest.approx(0.025, rel=1e-6)
    else:
        assert upper == 1.0
    one_sided = mc.upper_bound(x, n, 0.95)
    if x < n:
        assert stats.binom.cdf(x, n, one_sided) == pytest.approx(0.05, rel=1e-6)


def test_a_hand_computed_case():
    # 1 exceedance in 100 runs at 95 %: (1 - p)^100 + 100 p (1 - p)^99 = 0.05 at p = 0.04656
    p = mc.upper_bound(1, 100, 0.95)
    assert (1 - p) ** 100 + 100 * p * (1 - p) ** 99 == pytest.approx(0.05, rel=1e-9)
    assert p == pytest.approx(0.04656, abs=1e-5)
    assert mc.order_statistic(100, 0.05, 0.95) == 99


@pytest.mark.parametrize(
    ("n", "p", "confidence"), [(100, 0.05, 0.95), (1000, 0.01, 0.95), (500, 0.1, 0.99)]
)
def test_the_order_statistic_is_the_lowest_that_satisfies_the_bound(n, p, confidence):
    k = mc.order_statistic(n, p, confidence)
    assert k is not None
    # Clopper-Pearson upper bound <= p  <=>  P(X <= n - k | p) <= 1 - confidence
    assert stats.binom.cdf(n - k, n, p) <= 1 - confidence
    assert stats.binom.cdf(n - k + 1, n, p) > 1 - confidence  # k - 1 would not do


def test_too_few_runs_support_no_order():
    assert mc.order_statistic(58, 0.05, 0.95) is None  # 1 - 0.05^(1/58) = 0.0503
    assert mc.order_statistic(59, 0.05, 0.95) == 59


def test_the_threshold_holds_the_false_alarm_probability_with_the_confidence():
    """Per-run maxima uniform on [0, 1]: the exceedance probability of a threshold h is
    1 - h. Over many calibrations, it is at most P in at least 95 % of them."""
    rng = np.random.default_rng(7)
    n, p = 200, 0.05
    k = mc.order_statistic(n, p)
    assert k is not None
    maxima = np.sort(rng.random((4000, n)), axis=1)
    exceedance = 1 - maxima[:, k - 1]
    held = np.mean(exceedance <= p)
    assert held >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / 4000)


# -- parameters ------------------------------------------------------------------------------


def test_the_box_comes_from_the_declared_uncertainty(compiled):
    box = mc.parameter_box(compiled.model)
    assert box.names == ("R", "C")
    assert box.lo == pytest.approx((950.0, 0.9e-6)) and box.hi == pytest.approx((1050.0, 1.2e-6))


@pytest.mark.parametrize("distribution", mc.DISTRIBUTIONS)
def test_draws_lie_in_the_box_with_the_declared_distribution(distribution):
    box = mc.Box(("a", "b"), (1.0, 5.0), (0.5, 4.0), (2.0, 5.5))
    draws = np.array(
        [mc.draw(box, distribution, mc.run_generator(3, 0, 0, i)) for i in range(2000)]
    )
    assert np.all(draws >= box.lo) and np.all(draws <= box.hi)
    for j in range(2):
        lo, hi, mode = box.lo[j], box.hi[j], box.nominal[j]
        if distribution == "uniform":
            reference = stats.uniform(lo, hi - lo)
        else:
            reference = stats.triang((mode - lo) / (hi - lo), lo, hi - lo)
        assert stats.kstest(draws[:, j], reference.cdf).pvalue > 1e-3


# -- the runs --------------------------------------------------------------------------------


def test_the_same_seed_gives_the_same_thresholds_on_one_or_two_workers(compiled):
    one = monte_carlo(compiled, "faulty", 60, false_alarm=0.05, seed=11, workers=1)
    two = monte_carlo(compiled, "faulty", 60, false_alarm=0.05, seed=11, workers=2)
    assert one["thresholds"] == two["thresholds"]
    assert one["monte_carlo"]["maxima"] == two["monte_carlo"]["maxima"]
    assert set(one["thresholds"]) == set(FAMILIES)
    # the 60th of 60 maxima: the largest
    assert one["monte_carlo"]["order"] == 60
    for family, rows in one["thresholds"].items():
        for row, value in rows.items():
            assert value == one["monte_carlo"]["maxima"][family][row]["max"]
    other = monte_carlo(compiled, "faulty", 60, false_alarm=0.05, seed=12, workers=1)
    assert other["thresholds"] != one["thresholds"]


def test_a_dask_cluster_gives_the_same_thresholds(compiled):
    distributed = pytest.importorskip("distributed")
    local = monte_carlo(compiled, "healthy", 12, seed=5, workers=1)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        remote = monte_carlo(compiled, "healthy", 12, seed=5, scheduler=cluster.scheduler_address)
    assert remote["thresholds"] == local["thresholds"]
    assert remote["monte_carlo"]["maxima"] == local["monte_carlo"]["maxima"]


def test_an_unreachable_scheduler_is_an_error(model, tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(mc, "SCHEDULER_TIMEOUT", 0.5)
    out = tmp_path / "cal.json"
    args = ["calibrate", str(model), "--monte-carlo", "4", "--scenario", "healthy"]
    assert main([*args, "--scheduler", "tcp://127.0.0.1:1", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:1" in err
    assert "Traceback" not in err and not out.exists()


def test_runs_draw_in_the_box_and_the_plant_follows_the_draw(compiled):
    payload = mc.payload_of(compiled, engine="python")
    box = mc.parameter_box(compiled.model)
    scenario = mc.scenario_named(compiled.model, "healthy")
    case = mc.fault_free_case(scenario, box, "uniform", 1, mc.CALIBRATION)
    outcomes = mc.run_chunk(payload, case, range(5))
    drawn = np.array([o.parameters for o in outcomes])
    assert np.all(drawn >= box.lo) and np.all(drawn <= box.hi)
    assert len({tuple(d) for d in drawn}) == 5
    # the plant integrates the drawn R and C: a constant current I from q(0) = 0 gives
    # v(t) = R I (1 - exp(-t / (R C))) (the closed form, not the integrator)
    from bgc.simulation.plant import simulate_plant
    from bgc.simulation.signals import bind

    constant = replace(scenario, inputs={"u": Signal("1e-3", sympy.Float(1e-3))}, noise=())
    module = generated_module(compiled)
    bound = bind(constant, compiled)
    R, C = drawn[0]
    run = simulate_plant(module, bound, params={"R": R, "C": C})
    expected = R * 1e-3 * (1 - np.exp(-run.t / (R * C)))
    assert np.allclose(run.y[:, 0], expected, rtol=1e-6, atol=1e-9)


def test_fresh_runs_keep_the_false_alarm_rate_and_detect_a_large_fault(compiled, tmp_path):
    p = 0.1
    calibration = monte_carlo(compiled, "faulty", 100, false_alarm=p, seed=2, workers=2)
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(calibration), encoding="utf-8")
    record = evaluate(compiled, 100, calibration=path, sizes=(1.0, 10.0), seed=2, workers=2)
    (scenario,) = record["scenarios"]
    limit = stats.binom.ppf(0.999, 100, p)  # a loose binomial check of rate <= P per residual
    for family, entry in scenario["false_alarm"].items():
        for row, count in entry["rows"].items():
            assert count["count"] <= limit, (family, row, count)
    (fault,) = scenario["faults"]
    large = fault["sizes"][1]
    assert large["factor"] == 10.0 and large["size"] == pytest.approx(1e-2)
    for family, entry in large["families"].items():
        assert entry["detected"]["rate"] == 1.0, family
        assert entry["missed"]["count"] == 0
        assert 0 <= entry["delay"]["max"] < 5.0e-4


def test_without_a_fault_nothing_alarms_far_above_the_maxima(compiled, tmp_path):
    calibration = monte_carlo(compiled, "healthy", 30, seed=4, workers=1, margin=10.0)
    assert calibration["margin"] == 10.0 and calibration["monte_carlo"]["order"] is None
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(calibration), encoding="utf-8")
    record = evaluate(compiled, 30, calibration=path, scenarios=["faulty"], sizes=(1.0,), seed=4)
    for entry in record["scenarios"][0]["false_alarm"].values():
        assert entry["count"] == 0


def test_the_generated_detector_reads_a_monte_carlo_calibration(compiled, tmp_path):
    record = monte_carlo(compiled, "healthy", 10, seed=1, workers=1)
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(record), encoding="utf-8")
    module = generated_module(compiled)
    detector = module.Detector(calibration=str(path))
    assert list(detector.thresholds) == [record["thresholds"]["earrs"]["y"]]
    assert list(detector.iearr_thresholds) == [record["thresholds"]["iearrs"]["y"]]


def test_an_exact_form_calibration_holds_the_exact_detectors_thresholds(compiled, tmp_path):
    """Calibrated in the exact form, the file's EARR and IEARR thresholds are the exact
    detector's: the largest J_L of the exact streaming detector on the same runs."""
    record = monte_carlo(compiled, "healthy", 6, seed=1, workers=1, form="exact", margin=1.0)
    linear = monte_carlo(compiled, "healthy", 6, seed=1, workers=1, margin=1.0)
    assert record["form"] == "exact" and set(record["thresholds"]) == set(FAMILIES)
    path = tmp_path / "exact.json"
    path.write_text(json.dumps(record), encoding="utf-8")
    detector = generated_module(compiled).Detector(calibration=str(path))
    assert detector.form == "exact"
    assert list(detector.thresholds) == [record["thresholds"]["earrs"]["y"]]
    # the ARRs do not depend on the form; the exact IEARR adds Psi's window integral
    assert record["thresholds"]["arrs"] == linear["thresholds"]["arrs"]


# -- the command line ------------------------------------------------------------------------


@pytest.fixture()
def model(tmp_path):
    path = tmp_path / "rc_mc.yaml"
    path.write_text(RC, encoding="utf-8")
    return path


def test_calibrate_and_evaluate_write_their_files(model, tmp_path, capsys):
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler")
    out = tmp_path / "cal.json"
    args = ["calibrate", str(model), "--monte-carlo", "60", "--scenario", "faulty"]
    assert main([*args, "--false-alarm", "0.05", "--workers", "1", "-o", str(out)]) == 0
    record = json.loads(out.read_text(encoding="utf-8"))
    assert record["format"] == "bgc-calibration/1"
    facts = record["monte_carlo"]
    assert (facts["runs"], facts["seed"], facts["false_alarm"]) == (60, 0, 0.05)
    assert facts["distribution"]["kind"] == "uniform"
    assert set(facts["distribution"]["parameters"]) == {"R", "C"}
    assert "Clopper-Pearson" in capsys.readouterr().out
    folders = [tmp_path / "one", tmp_path / "two"]
    for folder in folders:
        command = ["evaluate", str(model), "--monte-carlo", "6", "--calibration", str(out)]
        assert main([*command, "--sizes", "1,3", "--workers", "1", "-o", str(folder), "-q"]) == 0
    names = sorted(p.name for p in folders[0].iterdir())
    assert names == [
        "evaluation.json",
        "evaluation.md",
        "faulty-f_in-detection.png",
        "faulty-f_in-detection.svg",
    ]
    for name in names:
        assert (folders[0] / name).read_bytes() == (folders[1] / name).read_bytes(), name
    summary = json.loads((folders[0] / "evaluation.json").read_text(encoding="utf-8"))
    assert summary["format"] == "bgc-evaluation/1" and summary["sizes"] == [1.0, 3.0]


def test_a_false_alarm_probability_too_small_for_the_runs_is_refused(model, tmp_path, capsys):
    out = tmp_path / "cal.json"
    args = ["calibrate", str(model), "--monte-carlo", "20", "--scenario", "healthy"]
    assert main([*args, "--false-alarm", "0.05", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--false-alarm 0.05 is smaller than 20 runs can support" in err
    assert "at least 59 runs" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--monte-carlo", "10"], "--monte-carlo needs --scenario NAME"),
        (["DATA", "--monte-carlo", "10", "--scenario", "healthy"], "not both"),
        (["--monte-carlo", "10", "--scenario", "nope"], "no scenario named nope"),
        (["--monte-carlo", "1", "--scenario", "healthy"], "at least 2 runs"),
        (["--monte-carlo", "10", "--scenario", "healthy", "--false-alarm", "1.5"], "(0, 1)"),
        (["--monte-carlo", "10", "--scenario", "healthy", "--confidence", "1"], "--confidence"),
        (["--monte-carlo", "10", "--scenario", "healthy", "--workers", "0"], "--workers"),
        (["--scenario", "healthy"], "give recorded DATA"),
        (["DATA", "--false-alarm", "0.1"], "go with --monte-carlo"),
        (
            [
                "--monte-carlo",
                "10",
                "--scenario",
                "healthy",
                "--false-alarm",
                "0.1",
                "--margin",
                "2",
            ],
            "not both",
        ),
    ],
)
def test_bad_calibrate_options_exit_2_and_write_nothing(model, tmp_path, capsys, extra, message):
    out = tmp_path / "cal.json"
    data = tmp_path / "data.csv"
    data.write_text("t,u,y\n0,0,0\n1,0,0\n2,0,0\n", encoding="utf-8")
    extra = [str(data) if a == "DATA" else a for a in extra]
    assert main(["calibrate", str(model), *extra, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ([], "evaluate needs --monte-carlo N"),
        (["--monte-carlo", "5", "--sizes", "1,x"], "--sizes needs comma-separated numbers"),
        (["--monte-carlo", "5", "--sizes", "0,1"], "--sizes needs positive factors"),
        (["--monte-carlo", "5", "--scenario", "nope"], "no scenario named nope"),
        (["--monte-carlo", "5", "--calibration", "missing.json"], "cannot read"),
    ],
)
def test_bad_evaluate_options_exit_2_and_write_nothing(model, tmp_path, capsys, extra, message):
    out = tmp_path / "evaluation"
    assert main(["evaluate", str(model), *extra, "--no-plots", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def _tables(text: str) -> list[set[str]]:
    """The keys (code spans of the first column) of each Markdown table of ``text``."""
    import re

    tables = []
    for block in text.split("\n\n"):
        rows = [line for line in block.splitlines() if line.startswith("| `")]
        if rows:
            keys: set[str] = set()
            for row in rows:
                keys |= set(re.findall(r"`([^`]+)`", row.split("|")[1]))
            tables.append(keys)
    return tables


def test_the_files_have_the_documented_keys(compiled, tmp_path):
    from .conftest import ROOT

    calibration = monte_carlo(compiled, "faulty", 10, seed=1, workers=1)
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(calibration), encoding="utf-8")
    record = evaluate(compiled, 4, calibration=path, sizes=(1.0,), workers=1)
    record = json.loads(json.dumps(record))
    page = (ROOT / "docs" / "json-format.md").read_text(encoding="utf-8")
    section = page.split("## Evaluation summary", 1)[1].split("\n## ", 1)[0]
    top, scenario = _tables(section)
    assert top == set(record)
    assert scenario == set(record["scenarios"][0])
    code = (ROOT / "docs" / "generated-code.md").read_text(encoding="utf-8")
    part = code.split("The `monte_carlo` object records", 1)[1].split("\n## ", 1)[0]
    (facts,) = _tables(part)
    assert facts == set(calibration["monte_carlo"])


def test_evaluate_without_a_file_calibrates_first_on_other_seeds(compiled):
    record = evaluate(compiled, 8, sizes=(10.0,), seed=3, workers=1)
    assert record["threshold_source"].startswith("Monte-Carlo calibration")
    assert record["calibration"]["runs"] == 8 and record["calibration"]["seed"] == 3
    calibration = monte_carlo(compiled, "faulty", 8, seed=3, workers=1)
    assert record["thresholds"] == calibration["thresholds"]
    # the fresh runs are not the calibration's: their maxima differ from the calibration's
    payload = mc.payload_of(compiled)
    box = mc.parameter_box(compiled.model)
    scenario = mc.scenario_named(compiled.model, "faulty")
    first = mc.fault_free_case(scenario, box, "uniform", 3, mc.CALIBRATION)
    fresh = mc.fault_free_case(scenario, box, "uniform", 3, mc.EVALUATION)
    a, b = mc.run_chunk(payload, first, [0])[0], mc.run_chunk(payload, fresh, [0])[0]
    assert not np.array_equal(a.parameters, b.parameters)
