"""The ``bgc`` command line.

``bgc compile MODEL [-o OUTDIR] [-q]``, ``bgc check MODEL``,
``bgc observer MODEL [--form F] [--objective O] [--beta B] [--lambda LAM] [--json]``,
``bgc calibrate MODEL DATA [-o FILE] [--margin M] [--samples L] [--t0 K] [--form F]``,
``bgc calibrate MODEL --monte-carlo N --scenario NAME [--false-alarm P] [--confidence C]
[--seed S] [--distribution D] [--workers W] [--scheduler ADDRESS] [-o FILE]``,
``bgc evaluate MODEL --monte-carlo N [--calibration FILE] [--scenario NAME ...]
[--sizes F,F,...] [-o OUTDIR]``,
``bgc simulate MODEL [--scenario NAME ...] [-o OUTDIR] [--format npz|csv] [--no-plots]
[--engine auto|python|c]``,
``bgc generate chain N [--velocity-sensors] [--cell-parameters]``. Exit status: 0 success,
2 invalid input (nothing written), 3 a valid model whose problem has no solution.
User errors are printed without a traceback; a bug in bgc keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import bgc
from bgc.bondgraph.errors import BgcError, ModelError, NoSolutionError
from bgc.bondgraph.generators import chain_model_text

EXIT_OK, EXIT_INVALID, EXIT_NO_SOLUTION = 0, 2, 3
#: Seconds after which a compile shows its stages on stderr (env BGC_PROGRESS_AFTER).
PROGRESS_AFTER = 1.0
#: The summary printed by compile shows at most this many equations of each kind.
SUMMARY_LIMIT = 20


def _observer_options(parser: argparse.ArgumentParser) -> None:
    from bgc.synthesis.vocabulary import FORMS, OBJECTIVES, SOLVERS

    parser.add_argument(
        "--form",
        choices=FORMS,
        help="LMI form (default: the model's observer.form, else dilated)",
    )
    parser.add_argument(
        "--objective",
        choices=OBJECTIVES,
        help="min-mu (default) or paper (min eps - gamma)",
    )
    parser.add_argument("--beta", type=float, help="decay rate beta > 0")
    parser.add_argument("--lambda", dest="lam", type=float, help="projection-lemma lambda > 0")
    parser.add_argument("--solver", choices=SOLVERS, help="LMI solver (default clarabel)")


def _monte_carlo_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--monte-carlo", type=int, metavar="N", help="the number of Monte-Carlo runs"
    )
    parser.add_argument(
        "--false-alarm",
        type=float,
        metavar="P",
        help="the per-run false-alarm probability the thresholds hold (default: margin x sup)",
    )
    parser.add_argument(
        "--confidence",
        type=float,
        default=0.95,
        help="the confidence of the Clopper-Pearson bounds and intervals (default 0.95)",
    )
    parser.add_argument("--seed", type=int, default=0, help="the runs' seed (default 0)")
    parser.add_argument(
        "--distribution",
        choices=("uniform", "triangular"),
        default="uniform",
        help="the parameters' distribution in their uncertainty box: uniform (default) or "
        "triangular with its mode at the nominal value",
    )
    parser.add_argument(
        "--workers", type=int, help="local worker processes (default: one per core)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask distributed cluster of this scheduler (tcp://host:8786)",
    )
    _engine_option(parser)


def _engine_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--engine",
        choices=("auto", "python", "c"),
        default="auto",
        help="the streaming detector: the generated C (c), the generated Python (python), or "
        "C when a C compiler is found (auto, the default)",
    )


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    overrides: dict[str, object] = {}
    for key, value in (
        ("form", args.form),
        ("objective", args.objective),
        ("beta", args.beta),
        ("lambda", args.lam),
        ("solver", args.solver),
    ):
        if value is not None:
            overrides[key] = _positive(key, value) if key in ("beta", "lambda") else value
    return overrides


def _positive(flag: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise BgcError(f"--{flag} must be a positive finite number, found {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bgc", description="Symbolic bond-graph compiler for model-based fault detection."
    )
    parser.add_argument("--version", action="version", version=f"bgc {bgc.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    compile_ = commands.add_parser("compile", help="compile a model: equations, report")
    compile_.add_argument("model", type=Path, help="the model file (YAML, format bgc: 1)")
    compile_.add_argument("-o", "--outdir", type=Path, help="output folder (default build/<name>/)")
    compile_.add_argument("-q", "--quiet", action="store_true", help="no progress and no summary")
    compile_.add_argument(
        "--upsilon",
        choices=["per-output", "uniform", "gamma"],
        default="per-output",
        help="how M3n bounds Psi: each output's Lipschitz bound (default), "
        "one bound on every output (19), or a given gamma (the paper's "
        "(64))",
    )
    compile_.add_argument(
        "--gamma", type=float, help="the value for --upsilon gamma (e.g. the observer's gamma)"
    )
    compile_.add_argument(
        "--target",
        choices=["all", "python", "c", "none"],
        default="all",
        help="generated residual code: python (<name>_residuals.py, numpy "
        "only), c (<name>_residuals.h and .c, C99), all (the default) "
        "or none",
    )
    observer = commands.add_parser(
        "observer", help="synthesise and check the observer gain alone (writes nothing)"
    )
    observer.add_argument("model", type=Path)
    _observer_options(observer)
    observer.add_argument(
        "--json", action="store_true", help="print the observer record of the JSON output"
    )
    calibrate = commands.add_parser(
        "calibrate",
        help="thresholds from fault-free recorded data (CSV or .npz of t, u, y), or from "
        "Monte-Carlo runs of a scenario (--monte-carlo N --scenario NAME)",
    )
    calibrate.add_argument("model", type=Path)
    calibrate.add_argument(
        "data",
        type=Path,
        nargs="?",
        help="CSV with columns t, inputs, outputs, or .npz with arrays t, y, u (not with "
        "--monte-carlo)",
    )
    calibrate.add_argument(
        "-o",
        "--output",
        type=Path,
        help="calibration file (default build/<name>/<name>_calibration.json)",
    )
    calibrate.add_argument(
        "--margin",
        type=float,
        help="threshold = margin x sup J_L (default detection.margin, else 1)",
    )
    calibrate.add_argument(
        "--samples", type=int, help="J_L window L_w in samples (default detection.L_w, else 1000)"
    )
    calibrate.add_argument("--t0", type=int, help="settling sample (default detection.t0)")
    calibrate.add_argument(
        "--form",
        choices=("linear", "exact"),
        default="linear",
        help="the EARR and IEARR form the detector will run (default linear)",
    )
    calibrate.add_argument(
        "--scenario",
        metavar="NAME",
        help="the scenario of the Monte-Carlo runs (its faults removed)",
    )
    _monte_carlo_options(calibrate)
    evaluate = commands.add_parser(
        "evaluate",
        help="false-alarm and missed-detection rates and detection delays on fresh "
        "Monte-Carlo runs, with and without each fault of the scenarios",
    )
    evaluate.add_argument("model", type=Path)
    evaluate.add_argument(
        "--scenario",
        action="append",
        default=[],
        metavar="NAME",
        help="a scenario to evaluate (repeatable; default every scenario with faults)",
    )
    evaluate.add_argument(
        "--calibration",
        type=Path,
        help="the thresholds (a bgc calibrate file; default: a Monte-Carlo calibration on the "
        "first scenario, run first)",
    )
    evaluate.add_argument(
        "--sizes",
        default="0.25,0.5,1,2",
        help="fault size factors, times each fault's declared size (default 0.25,0.5,1,2)",
    )
    evaluate.add_argument(
        "--form",
        choices=("linear", "exact"),
        default="linear",
        help="the detector's EARR and IEARR form (default linear; a calibration file's form)",
    )
    evaluate.add_argument(
        "-o", "--outdir", type=Path, help="output folder (default build/<name>/evaluation/)"
    )
    evaluate.add_argument("--no-plots", action="store_true", help="write no figures")
    evaluate.add_argument("-q", "--quiet", action="store_true", help="no progress, no summary")
    _monte_carlo_options(evaluate)
    simulate = commands.add_parser(
        "simulate",
        help="run the model's scenarios: simulate the plant, run the detectors, evaluate",
    )
    simulate.add_argument("model", type=Path)
    simulate.add_argument(
        "--scenario",
        action="append",
        default=[],
        metavar="NAME",
        help="a scenario to run (repeatable; default all; the fault-free scenarios its "
        "thresholds come from run too)",
    )
    simulate.add_argument(
        "-o", "--outdir", type=Path, help="output folder (default build/<name>/scenarios/)"
    )
    simulate.add_argument(
        "--format", choices=("npz", "csv"), default="npz", help="time-series files (npz)"
    )
    simulate.add_argument("--no-plots", action="store_true", help="write no figures")
    simulate.add_argument(
        "--form",
        choices=("linear", "exact"),
        default="linear",
        help="the detector's EARR and IEARR form (default linear)",
    )
    _engine_option(simulate)
    simulate.add_argument("--calibration", type=Path, help="thresholds from a bgc calibrate file")
    simulate.add_argument(
        "--rtol", type=float, default=1e-8, help="the integrator's relative tolerance (1e-8)"
    )
    simulate.add_argument(
        "--atol",
        type=float,
        help="the integrator's absolute tolerance in the states' units (default: each "
        "state's own, 1e-3 x rtol x its largest magnitude over a first pass)",
    )
    simulate.add_argument("-q", "--quiet", action="store_true", help="no progress, no summary")
    check = commands.add_parser("check", help="validate a model and report its problems")
    check.add_argument("model", type=Path)
    generate = commands.add_parser("generate", help="print a generated model (YAML)")
    generate.add_argument("family", choices=["chain"], help="chain: N mass-spring-damper cells")
    generate.add_argument("cells", type=int, help="number of cells")
    generate.add_argument(
        "--velocity-sensors", action="store_true", help="a flow detector on every 1-junction"
    )
    generate.add_argument(
        "--cell-parameters",
        action="store_true",
        help="parameters m_<k>, b_<k>, k_s_<k> for every cell (3N parameters) "
        "instead of m, b, k_s shared by all cells",
    )
    return parser


class _Progress:
    """Prints stages on stderr once a compile has run longer than a second."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        try:
            self.after = float(os.environ.get("BGC_PROGRESS_AFTER", PROGRESS_AFTER))
        except ValueError:
            self.after = PROGRESS_AFTER

    def __call__(self, stage: str, elapsed: float) -> None:
        if self.quiet or elapsed < self.after:
            return
        print(f"bgc: {stage} done ({elapsed:.1f} s)", file=sys.stderr, flush=True)


def _summary(compiled) -> str:
    plant = compiled.plant
    equations = plant.equations
    shown = plant.states[:SUMMARY_LIMIT]
    more = f", ... {len(plant.states) - len(shown)} more" if len(shown) < len(plant.states) else ""
    lines = [
        f"{compiled.model.name}: {len(plant.states)} states "
        f"({', '.join(s.name for s in shown)}{more}), {len(plant.outputs)} outputs, "
        f"{len(plant.inputs)} inputs"
    ]
    for state in shown:
        lines.append(f"  d/dt {state} = {equations.rates[state]}")
    for name, expression in list(equations.outputs.items())[:SUMMARY_LIMIT]:
        lines.append(f"  {name} = {expression}")
    if more or len(equations.outputs) > SUMMARY_LIMIT:
        lines.append("  (all equations are in the JSON and Markdown outputs)")
    lipschitz = plant.lipschitz
    lines.append(
        "  Lipschitz bound of phi: "
        + (f"{lipschitz.bound:.6g}" if lipschitz.globally_lipschitz else "not globally Lipschitz")
        + (" (over the operating region)" if lipschitz.local else "")
    )
    diagnosis = compiled.diagnosis
    if diagnosis is not None:
        for arr in diagnosis.arrs.arrs[:SUMMARY_LIMIT]:
            lines.append(f"  ARR {arr.detector}: {arr.expression}")
    result = compiled.observer
    if result is not None and result.design is not None:
        found = result.design
        lines.append(
            f"  observer ({found.settings.form}, {found.settings.objective}): "
            f"{found.status}"
            + (
                f", gamma = {found.gamma:.6g}, mu = {found.mu:.6g}"
                if found.mu is not None and found.gamma is not None
                else ""
            )
        )
    if result is not None and result.setup is not None:
        lines += [f"  note: observer: {note}" for note in result.setup.notes]
    for warning in compiled.warnings:
        lines.append(f"  warning: {warning}")
    return "\n".join(lines)


def _compile(args: argparse.Namespace) -> int:
    from bgc.pipeline import COMPILE, render, run, write_outputs

    started = time.perf_counter()
    if (args.upsilon == "gamma") != (args.gamma is not None):
        raise BgcError("--gamma G goes with --upsilon gamma, and --upsilon gamma needs --gamma")
    if args.gamma is not None:
        _positive("gamma", args.gamma)
    compiled = run(
        args.model,
        (*COMPILE, "ir") if args.target != "none" else COMPILE,
        progress=_Progress(args.quiet),
        upsilon=args.upsilon,
        gamma=args.gamma,
    )
    files = render(compiled, args.target)
    outdir = args.outdir or Path("build") / compiled.model.name
    timings = {
        "stages_s": {k: round(v, 6) for k, v in compiled.timings.items()},
        "total_s": round(time.perf_counter() - started, 6),
    }
    files["timings.json"] = json.dumps(timings, indent=1) + "\n"
    try:
        write_outputs(files, outdir)
    except OSError as exc:
        raise BgcError(f"cannot write to {outdir}: {exc.strerror or exc}") from None
    if not args.quiet:
        print(_summary(compiled))
        print(f"wrote {', '.join(sorted(files))} to {outdir}")
    for reason in compiled.no_solution:
        print(f"bgc: no solution: {reason}", file=sys.stderr)
    return EXIT_NO_SOLUTION if compiled.no_solution else EXIT_OK


def _observer(args: argparse.Namespace) -> int:
    from bgc.codegen.observer_report import observer_document, observer_markdown
    from bgc.pipeline import run

    result = run(args.model, "observer", observer=_overrides(args)).observer
    assert result is not None  # with overrides given, the observer is always designed
    if args.json:
        print(json.dumps(observer_document(result), indent=1, allow_nan=False))
    else:
        print("\n".join(observer_markdown(result)).rstrip())
    if result.no_solution:
        print(f"bgc: no solution: {result.no_solution}", file=sys.stderr)
        return EXIT_NO_SOLUTION
    return EXIT_OK


def _calibrate(args: argparse.Namespace) -> int:
    from bgc.calibrate import calibrate, calibration_text, monte_carlo
    from bgc.pipeline import COMPILE, run, write_outputs

    if args.margin is not None:
        _positive("margin", args.margin)
    if args.samples is not None and args.samples < 1:
        raise BgcError(f"--samples must be at least 1, found {args.samples}")
    if args.t0 is not None and args.t0 < 0:
        raise BgcError(f"--t0 must be 0 or more, found {args.t0}")
    monte = args.monte_carlo is not None
    problems = []
    if monte:
        if args.data is not None:
            problems.append("give recorded DATA or --monte-carlo N, not both")
        if args.scenario is None:
            problems.append("--monte-carlo needs --scenario NAME")
        if args.samples is not None or args.t0 is not None:
            problems.append(
                "--samples and --t0 are for recorded data; the Monte-Carlo runs use the "
                "model's detection section"
            )
        if args.false_alarm is not None and args.margin is not None:
            problems.append("give --false-alarm P or --margin M, not both")
    else:
        if args.data is None:
            problems.append("give recorded DATA, or --monte-carlo N --scenario NAME")
        given = [
            f"--{flag.replace('_', '-')}"
            for flag in ("scenario", "false_alarm", "scheduler", "workers")
            if getattr(args, flag) is not None
        ]
        if given:
            problems.append(f"{', '.join(given)} go with --monte-carlo N")
    if problems:
        raise BgcError("; ".join(problems))
    compiled = run(args.model, (*COMPILE, "ir"))
    if monte:
        record = monte_carlo(
            compiled,
            args.scenario,
            args.monte_carlo,
            false_alarm=args.false_alarm,
            confidence=args.confidence,
            seed=args.seed,
            distribution=args.distribution,
            margin=args.margin,
            form=args.form,
            engine=args.engine,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=_Bar(False),
        )
    else:
        record = calibrate(compiled, args.data, args.margin, args.samples, args.t0, args.form)
    output = (
        args.output
        or Path("build") / compiled.model.name / f"{compiled.model.name}_calibration.json"
    )
    try:
        write_outputs({output.name: calibration_text(record)}, output.parent)
    except OSError as exc:
        raise BgcError(f"cannot write {output}: {exc.strerror or exc}") from None
    if monte:
        print(record["monte_carlo"]["rule"])
    for kind, rows in record["thresholds"].items():
        print(f"{kind}: " + ", ".join(f"{row} {value:.6g}" for row, value in rows.items()))
    for note in record["notes"]:
        print(f"  note: {note}")
    print(f"wrote {output}")
    return EXIT_OK


def _evaluate(args: argparse.Namespace) -> int:
    from bgc.evaluate import evaluate, evaluation_files
    from bgc.pipeline import COMPILE, run, write_outputs

    if args.monte_carlo is None:
        raise BgcError("evaluate needs --monte-carlo N (the runs per case)")
    try:
        sizes = tuple(float(v) for v in args.sizes.split(",") if v.strip())
    except ValueError:
        raise BgcError(
            f"--sizes needs comma-separated numbers (0.5,1,2), found {args.sizes!r}"
        ) from None
    if not args.no_plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise BgcError(
                "figures need matplotlib (pip install 'bgc[plots]'); or pass --no-plots"
            ) from None
    compiled = run(args.model, (*COMPILE, "ir"))
    record = evaluate(
        compiled,
        args.monte_carlo,
        scenarios=args.scenario,
        calibration=args.calibration,
        sizes=sizes,
        false_alarm=args.false_alarm,
        confidence=args.confidence,
        seed=args.seed,
        distribution=args.distribution,
        form=args.form,
        engine=args.engine,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=_Bar(args.quiet),
    )
    files = evaluation_files(record, not args.no_plots)
    outdir = args.outdir or Path("build") / compiled.model.name / "evaluation"
    try:
        write_outputs(files, outdir)
    except OSError as exc:
        raise BgcError(f"cannot write to {outdir}: {exc.strerror or exc}") from None
    if not args.quiet:
        for scenario in record["scenarios"]:
            rates = ", ".join(
                f"{family} {entry['rate']:.3g}" for family, entry in scenario["false_alarm"].items()
            )
            print(f"{scenario['name']}: false-alarm rate per run: {rates}")
            for fault in scenario["faults"]:
                for sized in fault["sizes"]:
                    found = ", ".join(
                        f"{family} {entry['detected']['rate']:.3g}"
                        for family, entry in sized["families"].items()
                    )
                    print(f"  {fault['fault']} x {sized['factor']:g}: detection rate: {found}")
        print(f"wrote {len(files)} files to {outdir} (report: evaluation.md)")
    return EXIT_OK


class _Bar:
    """A progress bar on stderr for runs longer than a second (a terminal only)."""

    def __init__(self, quiet: bool):
        self.show = not quiet and sys.stderr.isatty()
        self.started = time.perf_counter()

    def __call__(self, name: str, done: int, total: int) -> None:
        if not self.show or time.perf_counter() - self.started < PROGRESS_AFTER:
            return
        width = 30
        filled = width * done // max(total, 1)
        text = f"\rbgc: [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {name}"
        print(f"{text:<78}", end="" if done < total else "\n", file=sys.stderr, flush=True)


def _simulate(args: argparse.Namespace) -> int:
    from bgc.pipeline import COMPILE, run, write_outputs
    from bgc.simulation.output import study_files
    from bgc.simulation.study import study

    for flag in ("rtol", "atol"):
        if getattr(args, flag) is not None:
            _positive(flag, getattr(args, flag))
    compiled = run(args.model, (*COMPILE, "ir"))
    if not args.no_plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise BgcError(
                "figures need matplotlib (pip install 'bgc[plots]'); or pass --no-plots"
            ) from None
    result = study(
        compiled,
        args.scenario,
        form=args.form,
        calibration=args.calibration,
        rtol=args.rtol,
        atol=args.atol,
        progress=_Bar(args.quiet),
        engine=args.engine,
    )
    files = study_files(result, args.format, not args.no_plots)
    outdir = args.outdir or Path("build") / compiled.model.name / "scenarios"
    try:
        write_outputs(files, outdir)
    except OSError as exc:
        raise BgcError(f"cannot write to {outdir}: {exc.strerror or exc}") from None
    if not args.quiet:
        for line in _scenario_lines(result):
            print(line)
        print(f"wrote {len(files)} files to {outdir} (report: scenarios.md)")
    for reason in compiled.no_solution:
        print(f"bgc: no solution: {reason}", file=sys.stderr)
    return EXIT_OK


def _scenario_lines(result) -> list[str]:
    lines = []
    for r in result.results:
        s = r.scenario
        parts = []
        for family, rows in r.evaluation.items():
            for row, entry in rows.items():
                if s.faults:
                    delay = entry.get("delay")
                    parts.append(
                        f"{family} {row} "
                        + ("missed" if delay is None else f"{delay * 1e3:.1f} ms")
                    )
                else:
                    parts.append(f"{family} {row} {entry.get('false_alarms', '-')} false")
        kind = "detection delay" if s.faults else "false alarms"
        lines.append(f"{s.name}: {kind}: " + ", ".join(parts))
    return lines


def _check(args: argparse.Namespace) -> int:
    from bgc.pipeline import has_design_sections, run

    compiled = run(args.model, "equations")
    model, equations = compiled.model, compiled.equations
    if has_design_sections(model):  # bind and check them, without solving the LMI
        compiled = run(compiled, "observer", design=False)
    if model.sections.scenarios:  # bind each scenario to the plant
        from bgc.bondgraph.errors import Problem
        from bgc.simulation.signals import bind

        compiled = run(compiled, "plant")
        problems: list[Problem] = []
        for scenario in model.sections.scenarios:
            try:
                bind(scenario, compiled)
            except ModelError as exc:
                problems += exc.problems
        if problems:
            raise ModelError(problems)
    print(
        f"{args.model}: valid ({len(model.elements)} elements, {len(model.bonds)} bonds, "
        f"{len(equations.states)} states)"
    )
    for warning in (*model.warnings, *equations.warnings):
        print(f"  warning: {warning}")
    return EXIT_OK


def _generate(args: argparse.Namespace) -> int:
    if args.cells < 1:
        print("bgc: error: the chain needs at least 1 cell", file=sys.stderr)
        return EXIT_INVALID
    sys.stdout.write(chain_model_text(args.cells, args.velocity_sensors, args.cell_parameters))
    return EXIT_OK


_COMMANDS = {
    "compile": _compile,
    "check": _check,
    "observer": _observer,
    "calibrate": _calibrate,
    "evaluate": _evaluate,
    "simulate": _simulate,
    "generate": _generate,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``bgc`` command line; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return _COMMANDS[args.command](args)
    except ModelError as exc:
        count = len(exc.problems)
        print(f"bgc: {count} problem{'s' if count != 1 else ''} in the model:", file=sys.stderr)
        for problem in exc.problems:
            print(f"  {problem}", file=sys.stderr)
        return EXIT_INVALID
    except NoSolutionError as exc:
        print(f"bgc: no solution: {exc}", file=sys.stderr)
        return EXIT_NO_SOLUTION
    except BgcError as exc:
        print(f"bgc: error: {exc}", file=sys.stderr)
        return EXIT_INVALID


if __name__ == "__main__":
    sys.exit(main())
