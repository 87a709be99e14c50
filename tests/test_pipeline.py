"""The chain of stages (:func:`bgc.pipeline.run`), the error hierarchy, and the documented
``Raises`` that no other test triggers, each with its message."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest
import sympy
from sympy.solvers.solveset import NonlinearError

import bgc.bondgraph.yamlio as yamlio
import bgc.cli as cli
from bgc.bondgraph import errors
from bgc.bondgraph.arr import derive_arrs, signal
from bgc.bondgraph.diagnosis import diagnose
from bgc.bondgraph.equations import source_fault_equations
from bgc.bondgraph.errors import (
    BgcError,
    CausalityError,
    CompileError,
    CResidualError,
    ExpressionError,
    ModelError,
    NoSolutionError,
    NotLipschitzError,
)
from bgc.bondgraph.expr import parse_expression, parse_law
from bgc.bondgraph.loader import load_model_text
from bgc.bondgraph.model import TIME
from bgc.bondgraph.residuals import upsilon
from bgc.bondgraph.resolve import resolve, solve_linear
from bgc.codegen import load_c
from bgc.pipeline import CHAIN, Compiled, render, run, run_text
from bgc.synthesis.stage import check_sections

from .conftest import MODELS, driven_rl, same
from .test_errors import NONLINEAR_LOOP

#: A capacitor charged through a resistor by a current source; by hand the state is the
#: charge q_c, d/dt q_c = i(t) - q_c/(R C), and the detector reads the voltage q_c / C.
RC = """
bgc: 1
name: rc
parameters: {R: 2.0, C: 0.5}
elements:
  src: {type: Sf, flow: "sin(t)"}
  j: {type: "0"}
  r: {type: R, resistance: R}
  c: {type: C, capacitance: C}
  y: {type: De, measures: effort}
bonds: [src -> j, j -> r, j -> c, j -> y]
"""

# --- the chain -----------------------------------------------------------------------------


def test_run_stops_at_the_stage_and_its_needs():
    compiled = run_text(RC, "rc.yaml", until="plant")
    assert list(compiled.timings) == ["load", "causality", "equations", "plant"]
    q, t = sympy.Symbol("q_c", real=True), TIME
    (state,) = compiled.plant.states
    assert state == q
    R, C = (compiled.model.symbols[n] for n in ("R", "C"))
    assert same(compiled.equations.rates[q], sympy.sin(t) - q / (R * C))
    assert all(math.isfinite(s) and s >= 0 for s in compiled.timings.values())
    with pytest.raises(
        LookupError, match=r"the stage 'arrs' has not run: run\(..., until='arrs'\)"
    ):
        _ = compiled.diagnosis
    # the observer needs the plant, not the ARRs: they are not derived for it
    observed = run_text(RC + "observer: {}\n", "rc.yaml", until="observer")
    assert not observed.has("arrs") and observed.observer is not None


def test_a_run_goes_on_from_where_it_stopped():
    early = run_text(RC, "rc.yaml", until="equations")
    later = run(early, until="arrs")
    assert later.model is early.model and later.equations is early.equations
    assert list(later.timings) == ["load", "causality", "equations", "plant", "arrs"]
    assert later.timings["load"] == early.timings["load"]  # not run again
    assert early.has("equations") and not early.has("plant")  # the first run is unchanged
    assert later.diagnosis is not None
    (arr,) = later.diagnosis.arrs.arrs
    y, t = signal("y"), TIME
    R, C = (later.model.symbols[n] for n in ("R", "C"))
    # by hand, the flows at the 0-junction: sin(t) = y / R + C y'
    assert arr.detector == "y" and same(arr.expression, C * y.diff(t) + y / R - sympy.sin(t))


def test_the_options_of_a_run_hold_when_it_goes_on():
    text = driven_rl(sections="observer: {}\n")
    checked = run_text(text, "rl.yaml", until="equations")
    bound = run(checked, until="observer", design=False)
    assert bound.options.design is False and bound.observer is None  # bound, not solved
    assert "observer" in bound.timings and "observer_solve" not in bound.timings
    designed = run(checked, until="observer")
    assert designed.observer is not None and designed.observer.design is not None
    assert "observer_solve" in designed.timings


def test_a_stage_with_nothing_to_do_takes_no_time():
    compiled = run(MODELS / "series_rlc.yaml")
    assert compiled.observer is None and "observer" not in compiled.timings
    assert [stage.name for stage in CHAIN] == [
        "load",
        "causality",
        "equations",
        "plant",
        "arrs",
        "observer",
        "ir",
    ]


def test_render_goes_on_to_the_ir_stage_when_it_has_not_run():
    compiled = run(MODELS / "series_rlc.yaml", until="ir")
    assert "ir" in compiled.timings
    name = "series_rlc_residuals.py"
    printed = render(compiled, "python")[name]
    # the files are printed from the ir stage's value: another IR gives another module
    other = run(MODELS / "single_link_manipulator.yaml", until="ir").kernels
    swapped = dataclasses.replace(compiled, values={**compiled.values, "ir": other})
    assert render(swapped, "python")[name] != printed
    # without the stage, render runs it (and the output is the same, deterministic)
    assert render(run(MODELS / "series_rlc.yaml"), "python")[name] == printed


def test_of_model_starts_after_loading():
    model = load_model_text(RC, "rc.yaml")
    compiled = run(Compiled.of_model(model), until="plant")
    assert compiled.model is model and "load" not in compiled.timings
    assert compiled.source == Path("rc.yaml")


def test_run_raises_model_error_listing_the_problems(tmp_path: Path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(RC.replace("capacitance: C", "capacitance: Q").replace("type: R,", "type: RR,"))
    with pytest.raises(ModelError) as info:
        run(bad)
    assert len(info.value.problems) == 2
    assert "unknown name 'Q'" in str(info.value) and "unknown element type 'RR'" in str(info.value)


def test_run_raises_no_solution_error_for_a_nonlinear_loop():
    with pytest.raises(NoSolutionError, match="nonlinear"):
        run_text(NONLINEAR_LOOP, "loop.yaml", until="equations")


def test_run_raises_value_error_for_an_unknown_stage():
    with pytest.raises(ValueError, match="unknown stage 'emit'; the stages are load, causality"):
        run_text(RC, until="emit")


# --- the source-fault equations --------------------------------------------------------------


def test_source_fault_equations_add_the_signal_to_the_source():
    model = load_model_text(RC, "rc.yaml")
    equations = source_fault_equations(model, [("f", "src")])
    (q, f), t = (sympy.Symbol(n, real=True) for n in ("q_c", "f")), TIME
    assert equations.model.symbols["f"] == f and "f" in equations.model.inputs
    # by hand: d/dt q_c = sin(t) + f - q_c / (R C)
    R, C = (model.symbols[n] for n in ("R", "C"))
    assert same(equations.rates[q], sympy.sin(t) + f - q / (R * C))
    assert "f" not in model.inputs  # the model given is unchanged


def test_source_fault_equations_raise_for_an_element_that_is_not_a_source():
    model = load_model_text(RC, "rc.yaml")
    with pytest.raises(ValueError, match=r"expected a source element .*, found 'r'; the sources"):
        source_fault_equations(model, [("f", "r")])


# --- one error hierarchy -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("error", "builtin"),
    [
        (ModelError, ValueError),
        (CausalityError, ValueError),
        (ExpressionError, ValueError),
        (NoSolutionError, ArithmeticError),
        (NotLipschitzError, ValueError),
        (CompileError, RuntimeError),
        (CResidualError, ValueError),
    ],
)
def test_every_error_is_a_bgc_error_and_its_builtin(error, builtin):
    assert issubclass(error, BgcError) and issubclass(error, builtin)
    assert error.__module__ == errors.__name__  # one module holds them all


def test_no_solution_is_distinct_from_invalid_input():
    assert not issubclass(NoSolutionError, ModelError)
    assert not issubclass(ModelError, NoSolutionError)
    assert issubclass(NotLipschitzError, NoSolutionError)


def test_the_old_import_places_name_the_same_classes():
    from bgc.bondgraph.expr import ExpressionError as FromExpr
    from bgc.bondgraph.residuals import NotLipschitzError as FromResiduals
    from bgc.codegen import CompileError as FromCodegen
    from bgc.codegen.c_loader import CResidualError as FromLoader

    assert (FromExpr, FromResiduals, FromCodegen, FromLoader) == (
        ExpressionError,
        NotLipschitzError,
        CompileError,
        CResidualError,
    )


@pytest.mark.parametrize(
    ("error", "status", "line"),
    [
        (ExpressionError("expected a number, found 'x'"), 2, "bgc: error: expected a number"),
        (CompileError("cannot compile m.c"), 2, "bgc: error: cannot compile m.c"),
        (CResidualError("m_arrs: invalid argument"), 2, "bgc: error: m_arrs: invalid"),
        (NotLipschitzError("Psi is not globally Lipschitz"), 3, "bgc: no solution: Psi is"),
        (NoSolutionError("the loop is singular"), 3, "bgc: no solution: the loop is singular"),
    ],
)
def test_the_cli_maps_errors_to_exit_statuses_without_a_traceback(
    monkeypatch, capsys, error, status, line
):
    def fail(*args):
        raise error

    monkeypatch.setattr(cli, "chain_model_text", fail)
    assert cli.main(["generate", "chain", "2"]) == status
    captured = capsys.readouterr()
    assert captured.err.startswith(line) and "Traceback" not in captured.err
    assert captured.out == ""


def test_a_bug_keeps_its_traceback(monkeypatch):
    def fail(*args):
        raise KeyError("a bug")

    monkeypatch.setattr(cli, "chain_model_text", fail)
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["generate", "chain", "2"])


# --- documented Raises -------------------------------------------------------------------------


def _cubic_form():
    """The residual form of the driven R-L circuit with the resistor law e = R f + b f^3:
    by hand Psi holds b y^3, whose derivative 3 b y^2 is unbounded."""
    text = driven_rl().replace("e = R*f + b*tanh(f)", "e = R*f + b*f**3")
    model = load_model_text(text, "rl.yaml")
    diagnosis = diagnose(model)
    assert diagnosis is not None
    return diagnosis, model


def test_upsilon_raises_not_lipschitz_error():
    diagnosis, model = _cubic_form()
    with pytest.raises(NotLipschitzError, match=r"Psi is not globally Lipschitz in y: d/dy of"):
        upsilon(diagnosis.form, model.parameter_values)
    # the diagnosis says so instead of failing
    assert any("no linear EARR or IEARR: Psi is not globally" in w for w in diagnosis.warnings)


def test_upsilon_raises_value_error_for_an_unknown_mode():
    diagnosis, model = _cubic_form()
    with pytest.raises(ValueError, match="upsilon mode must be one of per-output, uniform, gamma"):
        upsilon(diagnosis.form, model.parameter_values, "largest")


def test_diagnose_raises_value_error_for_a_missing_gamma():
    model = load_model_text(driven_rl(), "rl.yaml")
    with pytest.raises(ValueError, match="upsilon mode 'gamma' needs a positive finite gamma"):
        diagnose(model, "gamma")


def test_parse_expression_raises_expression_error():
    names = {"x": sympy.Symbol("x", real=True)}
    with pytest.raises(ExpressionError, match="unknown function '__import__'"):
        parse_expression("__import__('os')", names)
    with pytest.raises(ExpressionError, match="expected an expression, found an empty string"):
        parse_expression("", names)
    with pytest.raises(ExpressionError, match="unknown name 'y'"):
        parse_expression("x + y", names)


def test_parse_law_raises_expression_error():
    allowed = {"e": "f", "f": "e"}
    with pytest.raises(ExpressionError, match=r'expected a law of the form "e = g\(f\)" or'):
        parse_law("q = f", allowed, {})
    with pytest.raises(ExpressionError, match=r"clash with model names \['e'\]"):
        parse_law("e = f", allowed, {"e": sympy.Symbol("e")})


def test_solve_linear_raises_nonlinear_error():
    x = sympy.Symbol("x")
    with pytest.raises(NonlinearError):
        solve_linear([x**2 - 1], [x])


def test_resolve_raises_no_solution_error_for_a_singular_loop():
    a, b = sympy.symbols("a b")
    with pytest.raises(NoSolutionError, match="is singular: its equations do not determine"):
        resolve({a: b + 1, b: a}, {a: "A", b: "B"})


def test_read_yaml_raises_model_error_for_each_documented_case(monkeypatch):
    with pytest.raises(ModelError, match=r"m\.yaml:2: yaml: invalid YAML"):
        yamlio.read_yaml("a: 1\n b: [\n", "m.yaml")
    with pytest.raises(ModelError, match="duplicate"):
        yamlio.read_yaml("a: 1\na: 2\n", "m.yaml")
    with pytest.raises(
        ModelError,
        match=re.escape("m.yaml:1: a: tag 'tag:yaml.org,2002:python/none' is not allowed in a"),
    ):
        yamlio.read_yaml("a: !!python/none x\n", "m.yaml")
    monkeypatch.setattr(yamlio, "MAX_NODES", 10)
    with pytest.raises(ModelError, match="more than 10 YAML nodes"):
        yamlio.read_yaml("a: &x [1, 2, 3, 4]\nb: [*x, *x, *x]\n", "m.yaml")


def test_load_c_raises_file_not_found_error_for_a_folder_without_c(tmp_path: Path):
    with pytest.raises(FileNotFoundError, match=r"residuals\.c"):
        load_c(tmp_path)


def test_derive_arrs_raises_model_error_for_a_law_the_inverted_causality_cannot_invert():
    # the detector imposes the junction's effort, so r must give f from e: by hand e = f**2
    # has two real roots, and the state equations (r gives e from f) do not need it inverted
    text = """
bgc: 1
name: sq
elements:
  src: {type: Sf, flow: "sin(t)"}
  j: {type: "0"}
  r: {type: R, law: "e = f**2"}
  y: {type: De, measures: effort}
bonds: [src -> j, j -> r, j -> y]
"""
    model = load_model_text(text, "m.yaml")
    assert run(Compiled.of_model(model), until="equations").equations.outputs
    with pytest.raises(ModelError) as info:
        derive_arrs(model)
    (problem,) = info.value.problems
    assert (problem.line, problem.where) == (7, "elements.r")
    assert problem.message.startswith("its causality needs f from e, but the law e = f**2")


def test_check_sections_raises_model_error_when_the_sections_do_not_fit(tmp_path: Path):
    # one state (the inductor's momentum): a fault column of two rows does not fit it
    text = driven_rl(sections="faults: {Q1: [[1.0], [0.0]]}\n")
    compiled = run_text(text, "rl.yaml", until="plant")
    with pytest.raises(
        ModelError,
        match=re.escape("rl.yaml:12: faults.Q1: expected 1 rows, one per state (p_i), found 2"),
    ):
        check_sections(compiled.plant)
    model = tmp_path / "rl.yaml"
    model.write_text(text)
    assert cli.main(["check", str(model)]) == 2
