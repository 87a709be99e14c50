"""``bgc evaluate MODEL --monte-carlo N``: false-alarm and missed-detection rates of the
detectors as deployed, on fresh Monte-Carlo runs.

For each scenario evaluated: ``N`` runs without its faults (the false-alarm rate per run of
each residual family: a run raises a false alarm in a family when J_L of any of its residuals
exceeds its threshold), and for each of its declared faults, alone, at each size factor
(the declared size times the factor), ``N`` runs with it (the detection rate: an alarm of
the family at or after the fault's onset; the missed-detection rate; the detection delay
of the detected runs). Rates come with two-sided Clopper-Pearson intervals. The runs draw
the parameters in their uncertainty and fresh noise, with seeds of their own stream: never
those of a calibration. The thresholds are a calibration file's, or those of a Monte-Carlo
calibration on the first scenario run first (the calibration stream of the same seed).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bgc.bondgraph.errors import BgcError
from bgc.calibrate import check_monte_carlo, monte_carlo
from bgc.pipeline import Compiled, generated_module

FORMAT = "bgc-evaluation/1"
#: The default size factors of each fault.
SIZES = (0.25, 0.5, 1.0, 2.0)
_LABELS = {"arrs": "ARR", "earrs": "EARR", "iearrs": "IEARR"}


def evaluate(
    compiled: Compiled,
    runs: int,
    *,
    scenarios: Sequence[str] = (),
    calibration: Path | None = None,
    sizes: Sequence[float] = SIZES,
    false_alarm: float | None = None,
    confidence: float = 0.95,
    seed: int = 0,
    distribution: str = "uniform",
    form: str = "linear",
    engine: str = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    """The evaluation record (see docs/json-format.md, "Evaluation").

    Raises
    ------
    BgcError
        Bad options, an unknown scenario, a calibration file of another model or detection
        setting, a model without scenarios.
    """
    from bgc.simulation import montecarlo as mc

    check_monte_carlo(runs, false_alarm, confidence, distribution, workers)
    bad = [s for s in sizes if not (math.isfinite(s) and s > 0)]
    if bad or not sizes:
        raise BgcError(f"--sizes needs positive factors, found {', '.join(map(str, sizes))}")
    model = compiled.model
    if not model.sections.scenarios:
        raise BgcError(f"{model.name}: the model has no scenarios section")
    names = list(scenarios) or [s.name for s in model.sections.scenarios if s.faults]
    if not names:
        names = [model.sections.scenarios[0].name]
    chosen = [mc.scenario_named(model, n) for n in names]
    module = generated_module(compiled)
    if calibration is not None:
        record = _read_calibration(module, calibration)
        source = str(calibration)
        form = record.get("form", form)
    else:
        record = monte_carlo(
            compiled,
            chosen[0].name,
            runs,
            false_alarm=false_alarm,
            confidence=confidence,
            seed=seed,
            distribution=distribution,
            form=form,
            engine=engine,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
        )
        source = f"Monte-Carlo calibration: {record['monte_carlo']['rule']}"
        source += f", on {chosen[0].name} without faults (seed {seed})"
    thresholds = {k: dict(v) for k, v in record["thresholds"].items()}
    box = mc.parameter_box(model)
    payload = mc.payload_of(compiled, form, engine)
    cases: list[tuple[Any, int]] = []
    plan: list[tuple[Any, list[tuple[Any, list[Any]]]]] = []
    number = 0
    for scenario in chosen:
        free = mc.Case(
            f"{scenario.name} (no fault)",
            number,
            replace(scenario, faults=()),
            mc.EVALUATION,
            box,
            distribution,
            seed,
            thresholds,
        )
        number += 1
        cases.append((free, runs))
        faults = []
        for event in scenario.faults:
            sized = []
            for factor in sizes:
                case = mc.Case(
                    f"{scenario.name}: {event.target} x {factor:g}",
                    number,
                    replace(scenario, faults=(mc.scaled(event, factor),)),
                    mc.EVALUATION,
                    box,
                    distribution,
                    seed,
                    thresholds,
                    factor,
                )
                number += 1
                cases.append((case, runs))
                sized.append(case)
            faults.append((event, sized))
        plan.append((free, faults))
    outcomes = mc.run_cases(payload, cases, workers=workers, scheduler=scheduler, progress=progress)
    rows = {
        "arrs": tuple(module.ARR_ROWS),
        "earrs": tuple(module.ROWS),
        "iearrs": tuple(module.ROWS),
    }
    results = []
    for scenario, (free, faults) in zip(chosen, plan, strict=True):
        entry: dict[str, Any] = {
            "name": scenario.name,
            "duration": scenario.duration,
            "false_alarm": _false_alarms(outcomes[free.label], thresholds, rows, confidence),
            "faults": [],
        }
        for event, sized in faults:
            entry["faults"].append(
                {
                    "fault": event.target,
                    "profile": event.profile,
                    "start": event.start,
                    "declared_size": event.size if event.profile != "drift" else event.rate,
                    "sizes": [
                        {
                            "factor": case.factor,
                            "size": _size(case.scenario.faults[0]),
                            "families": _detections(
                                outcomes[case.label], thresholds, event.start, confidence
                            ),
                        }
                        for case in sized
                    ],
                }
            )
        results.append(entry)
    return {
        "format": FORMAT,
        "model": model.name,
        "digest": module.DIGEST,
        "runs": runs,
        "seed": seed,
        "seed_stream": "evaluation (distinct from the calibration's)",
        "confidence": confidence,
        "distribution": {"kind": distribution, "parameters": box.record()},
        "form": form,
        "engine": "c" if payload.c_files else "python",
        "thresholds": thresholds,
        "threshold_source": source,
        "calibration": _calibration_summary(record),
        "sizes": list(sizes),
        "scenarios": results,
    }


def _calibration_summary(record: Mapping[str, Any]) -> dict[str, Any] | None:
    """The Monte-Carlo facts of the calibration the thresholds come from (None: from data)."""
    facts = record.get("monte_carlo")
    if not facts:
        return None
    keys = ("scenario", "runs", "seed", "false_alarm", "confidence", "order", "bound")
    return {k: facts.get(k) for k in keys}


def _size(event: Any) -> float | None:
    return event.rate if event.profile == "drift" else event.size


def _read_calibration(module: Any, path: Path) -> dict[str, Any]:
    try:
        record = module.load_calibration(path)
    except OSError as exc:
        raise BgcError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise BgcError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from None
    detection = module.DETECTION
    differ = [
        f"{key} {record.get(key)} (the model's {expected})"
        for key, expected in (("L_w", detection["L_w"] or 1000), ("t0", detection["t0"]))
        if record.get(key) != expected
    ]
    if differ:
        raise BgcError(
            f"{path}: calibrated with {', '.join(differ)}: evaluate runs the detector of the "
            f"model's detection section"
        )
    return record


def _rate(count: int, runs: int, confidence: float) -> dict[str, Any]:
    from bgc.simulation.montecarlo import clopper_pearson

    lower, upper = clopper_pearson(count, runs, confidence)
    return {"count": count, "runs": runs, "rate": count / runs, "interval": [lower, upper]}


def _false_alarms(outcomes, thresholds, rows, confidence) -> dict[str, Any]:
    """Per family: the runs with a false alarm (any residual's J_L above its threshold),
    and per residual."""
    found: dict[str, Any] = {}
    runs = len(outcomes)
    for family, limits in thresholds.items():
        if family not in outcomes[0].peaks:
            continue
        peaks = np.array([o.peaks[family] for o in outcomes])
        limit = np.array([limits.get(row, np.inf) for row in rows[family]])
        over = np.nan_to_num(peaks, nan=-np.inf) > limit
        found[family] = {
            **_rate(int(over.any(axis=1).sum()), runs, confidence),
            "rows": {
                row: _rate(int(over[:, j].sum()), runs, confidence)
                for j, row in enumerate(rows[family])
                if row in limits
            },
        }
    return found


def _detections(outcomes, thresholds, onset: float, confidence: float) -> dict[str, Any]:
    """Per family: the runs detected (an alarm at or after the onset), missed, and the
    detection delays of the detected runs."""
    found: dict[str, Any] = {}
    runs = len(outcomes)
    for family in thresholds:
        if family not in outcomes[0].first_alarm:
            continue
        first = np.array([o.first_alarm[family] for o in outcomes])  # (runs, rows)
        earliest = np.where(np.isfinite(first), first, np.inf).min(axis=1)
        detected = np.isfinite(earliest)
        delays = earliest[detected] - onset
        rate = _rate(int(detected.sum()), runs, confidence)
        missed_low, missed_high = 1 - rate["interval"][1], 1 - rate["interval"][0]
        found[family] = {
            "detected": rate,
            "missed": {
                "count": runs - rate["count"],
                "rate": 1 - rate["rate"],
                "interval": [missed_low, missed_high],
            },
            "delay": (
                {
                    "min": float(delays.min()),
                    "median": float(np.median(delays)),
                    "mean": float(delays.mean()),
                    "max": float(delays.max()),
                }
                if len(delays)
                else None
            ),
        }
    return found


def evaluation_text(record: Mapping[str, Any]) -> str:
    return json.dumps(record, indent=1, allow_nan=False) + "\n"


def _interval(entry: Mapping[str, Any]) -> str:
    lo, hi = entry["interval"]
    return f"{entry['rate']:.3g} [{lo:.3g}, {hi:.3g}]"


def evaluation_markdown(record: Mapping[str, Any], figures: Sequence[str] = ()) -> str:
    """The Markdown summary of an evaluation record."""
    c = record["confidence"]
    lines = [
        f"# Evaluation of {record['model']}",
        "",
        f"{record['runs']} Monte-Carlo runs per case (seed {record['seed']}, evaluation "
        f"stream), parameters drawn {record['distribution']['kind']} in their uncertainty, "
        f"fresh noise per run; detector engine {record['engine']}, form {record['form']}.",
        f"Thresholds: {record['threshold_source']}.",
        f"Rates with two-sided Clopper-Pearson intervals at {c:.0%}.",
        "",
    ]
    for scenario in record["scenarios"]:
        lines += [
            f"## {scenario['name']}",
            "",
            "False alarms per run (the scenario without faults):",
            "",
        ]
        lines += ["| family | runs with a false alarm | rate [interval] |", "|---|---|---|"]
        for family, entry in scenario["false_alarm"].items():
            lines.append(
                f"| {_LABELS[family]} | {entry['count']}/{entry['runs']} | {_interval(entry)} |"
            )
        lines.append("")
        for fault in scenario["faults"]:
            lines += [
                f"Fault {fault['fault']} ({fault['profile']} at {fault['start']:g} s, declared "
                f"size {fault['declared_size']:g}):",
                "",
                "| size factor | family | detected [interval] | missed | median delay [s] "
                "| max delay [s] |",
                "|---|---|---|---|---|---|",
            ]
            for sized in fault["sizes"]:
                for family, entry in sized["families"].items():
                    delay = entry["delay"]
                    lines.append(
                        f"| {sized['factor']:g} | {_LABELS[family]} | "
                        f"{_interval(entry['detected'])} | {entry['missed']['rate']:.3g} | "
                        + (f"{delay['median']:.4g} | {delay['max']:.4g} |" if delay else "- | - |")
                    )
            lines.append("")
    for name in figures:
        lines += [f"![{name}]({name})", ""]
    return "\n".join(lines).rstrip() + "\n"


def evaluation_figures(record: Mapping[str, Any]) -> dict[str, bytes]:
    """Detection rate against fault size factor, a line per family with its intervals, one
    figure per scenario and fault: ``<scenario>-<fault>-detection.png`` and ``.svg``."""
    from bgc.simulation.figures import _pyplot, figure_files

    plt = _pyplot()
    files: dict[str, bytes] = {}
    for scenario in record["scenarios"]:
        for fault in scenario["faults"]:
            figure, axes = plt.subplots(figsize=(5.0, 3.2))
            factors = [s["factor"] for s in fault["sizes"]]
            families = list(fault["sizes"][0]["families"]) if fault["sizes"] else []
            for family in families:
                rate = [s["families"][family]["detected"]["rate"] for s in fault["sizes"]]
                lo = [s["families"][family]["detected"]["interval"][0] for s in fault["sizes"]]
                hi = [s["families"][family]["detected"]["interval"][1] for s in fault["sizes"]]
                error = [np.subtract(rate, lo), np.subtract(hi, rate)]
                axes.errorbar(
                    factors,
                    rate,
                    yerr=error,
                    marker="o",
                    capsize=3,
                    linewidth=0.9,
                    label=_LABELS[family],
                )
            axes.set_xscale("log")
            axes.set_xlabel(f"fault size / declared size ({fault['declared_size']:g})")
            axes.set_ylabel("detection rate")
            axes.set_ylim(-0.05, 1.05)
            axes.set_title(f"{scenario['name']}: {fault['fault']} ({record['runs']} runs each)")
            axes.grid(True, linewidth=0.3)
            axes.legend(loc="lower right", fontsize=7)
            figure.tight_layout()
            stem = f"{scenario['name']}-{fault['fault']}-detection"
            files.update(figure_files(plt, figure, stem))
    return files


def evaluation_files(record: Mapping[str, Any], plots: bool = True) -> dict[str, str | bytes]:
    """The files of ``bgc evaluate``: evaluation.json, evaluation.md and the figures."""
    figures = evaluation_figures(record) if plots else {}
    shown = sorted(name for name in figures if name.endswith(".png"))
    return {
        "evaluation.json": evaluation_text(record),
        "evaluation.md": evaluation_markdown(record, shown),
        **figures,
    }
