"""The command line: exit codes, messages without tracebacks, atomic and deterministic output."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import sympy

from bgc.cli import main
from bgc.codegen.json_report import parse_back

from .conftest import MODELS, compile_cli, same
from .conftest import document as compiled
from .test_errors import GOOD, NONLINEAR_LOOP


def run(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bgc.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
        env=None if env is None else {**os.environ, **env},
    )


def test_compile_writes_json_report_and_timings(tmp_path: Path):
    out = tmp_path / "out"
    result = run("compile", str(MODELS / "single_link_manipulator.yaml"), "-o", str(out))
    assert result.returncode == 0, result.stderr
    assert "4 states (p_I_m, q_C_s, p_I_l, theta_l)" in result.stdout
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "single_link_manipulator.json",
        "single_link_manipulator.md",
        "single_link_manipulator_residuals.c",
        "single_link_manipulator_residuals.h",
        "single_link_manipulator_residuals.py",
        "timings.json",
    ]
    document = json.loads((out / "single_link_manipulator.json").read_text())
    assert document["format"] == "bgc-compiled/1"
    assert document["states"] == ["p_I_m", "q_C_s", "p_I_l", "theta_l"]
    assert document["outputs"] == ["y1", "y2"]
    report = (out / "single_link_manipulator.md").read_text()
    assert "## Causality" in report and "\\dot{p_{I\\_m}}" in report


def test_default_outdir_is_build_name(tmp_path: Path):
    model = tmp_path / "rc.yaml"
    model.write_text(GOOD)
    result = run("compile", str(model), "-q", cwd=tmp_path)
    assert result.returncode == 0 and result.stdout == ""
    assert (tmp_path / "build" / "rc" / "rc.json").exists()


def test_output_is_byte_identical_across_runs(tmp_path: Path):
    for name in ("single_link_manipulator", "dc_motor_gearbox", "resistive_ladder"):
        first, second = tmp_path / f"{name}1", tmp_path / f"{name}2"
        for out in (first, second):
            assert main(["compile", str(MODELS / f"{name}.yaml"), "-o", str(out), "-q"]) == 0
        for suffix in (".json", ".md"):
            assert (first / f"{name}{suffix}").read_bytes() == (
                second / f"{name}{suffix}"
            ).read_bytes()


@pytest.mark.slow  # two fresh interpreters compile a model; in-process runs are checked above
def test_output_is_byte_identical_across_processes(tmp_path: Path):
    # Separate interpreters have different hash seeds: output must not depend on them.
    texts = []
    for seed in ("1", "2"):
        out = tmp_path / seed
        model = MODELS / "dc_motor_gearbox.yaml"
        result = run("compile", str(model), "-o", str(out), "-q", env={"PYTHONHASHSEED": seed})
        assert result.returncode == 0, result.stderr
        texts.append((out / "dc_motor_gearbox.json").read_bytes())
    assert texts[0] == texts[1]


def test_invalid_model_exits_2_without_traceback_and_writes_nothing(tmp_path: Path):
    model = tmp_path / "bad.yaml"
    model.write_text(GOOD.replace("type: R,", "type: Q,").replace("effort: V}", "effort: W}"))
    out = tmp_path / "out"
    result = run("compile", str(model), "-o", str(out))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "2 problems" in result.stderr and f"{model}:8: elements.r" in result.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [model]


def test_check_reports_and_exits(tmp_path: Path):
    model = tmp_path / "good.yaml"
    model.write_text(GOOD)
    result = run("check", str(model))
    assert result.returncode == 0 and "valid" in result.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD.replace("- j -> c", "- j -> cc"))
    result = run("check", str(bad))
    assert result.returncode == 2 and "unknown element 'cc'" in result.stderr
    assert "Traceback" not in result.stderr


def test_unsolvable_model_exits_3(tmp_path: Path):
    model = tmp_path / "loop.yaml"
    model.write_text(NONLINEAR_LOOP)
    out = tmp_path / "out"
    result = run("compile", str(model), "-o", str(out))
    assert result.returncode == 3, result.stderr
    assert "nonlinear" in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_progress_on_stderr_for_a_slow_compile(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
):
    # "Slow" is set to 0 s so that the test does not depend on the machine's speed. In
    # process: the other tests run the command itself.
    model = tmp_path / "chain.yaml"
    assert main(["generate", "chain", "3"]) == 0
    model.write_text(capsys.readouterr().out)
    monkeypatch.setenv("BGC_PROGRESS_AFTER", "0")
    assert main(["compile", str(model), "-o", str(tmp_path / "a")]) == 0
    stages = [line.split()[1] for line in capsys.readouterr().err.splitlines()]
    assert stages == ["load", "causality", "equations", "plant", "arrs", "ir"]
    timings = json.loads((tmp_path / "a" / "timings.json").read_text())
    assert list(timings["stages_s"]) == stages
    assert main(["compile", str(model), "-o", str(tmp_path / "d"), "--target", "none"]) == 0
    assert [line.split()[1] for line in capsys.readouterr().err.splitlines()] == stages[:-1]
    assert main(["compile", str(model), "-o", str(tmp_path / "b"), "-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out == ""
    monkeypatch.setenv("BGC_PROGRESS_AFTER", "60")
    assert main(["compile", str(model), "-o", str(tmp_path / "c")]) == 0
    assert capsys.readouterr().err == ""


def test_json_expressions_parse_back_with_the_symbol_table(tmp_path: Path):
    document = compiled(compile_cli(tmp_path, MODELS / "single_link_manipulator.yaml"))
    symbols = document["symbols"]
    assert symbols["K"] == "parameter" and symbols["theta_l"] == "state"
    rate = parse_back(document["state_equations"]["p_I_l"], symbols)
    K, q, m, g, h, theta = sympy.symbols("K q_C_s m g h theta_l", real=True)
    assert same(rate, K * q - m * g * h * sympy.sin(theta))
    for entry in document["plant"]["A"]["entries"]:
        value = parse_back(entry["expr"], symbols).subs(
            {sympy.Symbol(k, real=True): v for k, v in document["parameters"].items()}
        )
        assert abs(float(value) - entry["value"]) <= 1e-12 * max(1.0, abs(entry["value"]))


def test_names_that_are_sympy_builtins_parse_back(tmp_path: Path):
    text = GOOD.replace("{R: 1.0, C: 2.0}", "{R: 1.0, C: 2.0, E: 3.0, I: 4.0, S: 5.0}")
    text = text.replace("effort: V}", "effort: V*E*I*S}")
    document = compiled(compile_cli(tmp_path, text))
    rate = parse_back(document["state_equations"]["q_c"], document["symbols"])
    assert {s.name for s in rate.free_symbols} >= {"E", "I", "S", "V"}
    assert not rate.has(sympy.I) and not rate.has(sympy.E)


def test_generate_chain_is_a_valid_model(tmp_path: Path):
    result = run("generate", "chain", "4", "--velocity-sensors")
    assert result.returncode == 0
    model = tmp_path / "chain.yaml"
    model.write_text(result.stdout)
    assert main(["check", str(model)]) == 0
    assert run("generate", "chain", "0").returncode == 2


def test_generate_chain_with_cell_parameters(tmp_path: Path):
    result = run("generate", "chain", "3", "--cell-parameters", "--velocity-sensors")
    assert result.returncode == 0, result.stderr
    cells = compiled(compile_cli(tmp_path / "cells", result.stdout))
    shared = run("generate", "chain", "3", "--velocity-sensors").stdout
    same_values = compiled(compile_cli(tmp_path / "shared", shared))
    assert cells["parameters"] == {
        f"{name}_{k}": value
        for k in (1, 2, 3)
        for name, value in (("m", 1.0), ("b", 0.5), ("k_s", 2.0))
    }
    # Each cell's parameters have the shared values: the same numbers, other expressions.
    for matrix in ("A", "B", "C", "D"):
        entries = cells["plant"][matrix]["entries"]
        assert [(e["row"], e["col"], e["value"]) for e in entries] == [
            (e["row"], e["col"], e["value"]) for e in same_values["plant"][matrix]["entries"]
        ]
    assert cells["plant"]["A"]["entries"][0]["expr"] == "-b_1/m_1"
