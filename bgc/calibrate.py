"""``bgc calibrate MODEL DATA``: thresholds from fault-free recorded data.

The data are equally spaced samples of the time ``t``, the model's inputs and its outputs
(the detectors), in a CSV file with a header row naming the columns (``t``, each input, each
detector id, in any order; other columns are ignored) or a ``.npz`` file with arrays ``t``
(n,), ``y`` (n, outputs) and ``u`` (n, inputs; absent for a model without inputs). The
residuals are computed by the generated numpy module of the model (the code the detector
runs): the ARRs, and with a certified observer the EARRs of the streaming detector and the
sliding-window IEARRs of its output error. Each threshold is ``margin`` times the largest
J_L (window ``L_w`` samples, from sample ``t0``) over the data. The calibration file records
the model's digest: the generated detector refuses a file calibrated for another model.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bgc.bondgraph.errors import BgcError
from bgc.pipeline import Compiled, generated_module

FORMAT = "bgc-calibration/1"


def read_data(
    path: Path, inputs: tuple[str, ...], outputs: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, y, u)`` from a CSV or ``.npz`` file, checked (raises BgcError)."""
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as archive:
                missing = [k for k in ("t", "y", *(["u"] if inputs else [])) if k not in archive]
                if missing:
                    raise BgcError(
                        f"{path}: missing array(s) {', '.join(missing)} (expected t, "
                        f"y{', u' if inputs else ''})"
                    )
                t = np.asarray(archive["t"], dtype=float)
                y = np.asarray(archive["y"], dtype=float)
                u = np.asarray(archive["u"], dtype=float) if inputs else np.zeros((len(t), 0))
        else:
            with path.open(newline="", encoding="utf-8") as handle:
                rows = list(csv.reader(handle))
            if not rows:
                raise BgcError(f"{path}: empty file")
            header = [h.strip() for h in rows[0]]
            missing = [c for c in ("t", *inputs, *outputs) if c not in header]
            if missing:
                raise BgcError(
                    f"{path}: missing column(s) {', '.join(missing)}; the header "
                    f"has {', '.join(header)}"
                )
            try:
                table = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
            except ValueError as exc:
                raise BgcError(f"{path}: not a number: {exc}") from None
            if table.ndim != 2 or table.shape[1] != len(header):
                raise BgcError(f"{path}: every row needs {len(header)} values")
            column = {name: table[:, header.index(name)] for name in ("t", *inputs, *outputs)}
            t = column["t"]
            y = np.column_stack([column[o] for o in outputs])
            u = np.column_stack([column[i] for i in inputs]) if inputs else np.zeros((len(t), 0))
    except OSError as exc:
        raise BgcError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise BgcError(f"{path}: {exc}") from None
    if t.ndim != 1 or len(t) < 3:
        raise BgcError(f"{path}: t needs at least 3 samples")
    # one output or one input may come as a plain column, as the generated functions take it
    y = y[:, None] if y.ndim == 1 and len(outputs) == 1 else y
    u = u[:, None] if u.ndim == 1 and len(inputs) == 1 else u
    if y.shape != (len(t), len(outputs)) or u.shape != (len(t), len(inputs)):
        raise BgcError(
            f"{path}: y needs shape ({len(t)}, {len(outputs)}) and u "
            f"({len(t)}, {len(inputs)}), found {y.shape} and {u.shape}"
        )
    for name, values in (("t", t), ("y", y), ("u", u)):
        if not np.all(np.isfinite(values)):
            raise BgcError(f"{path}: {name} contains NaN or infinity")
    steps = np.diff(t)
    if not (steps.min() > 0 and np.allclose(steps, steps.mean(), rtol=1e-6, atol=0)):
        raise BgcError(f"{path}: t must increase with a constant step")
    return t, y, u


def calibrate(
    compiled: Compiled,
    data: Path,
    margin: float | None = None,
    samples: int | None = None,
    t0: int | None = None,
    form: str = "linear",
) -> dict[str, Any]:
    """The calibration record (see docs/generated-code.md#calibration); ``form`` is the EARR
    and IEARR form of the detector the thresholds are for."""
    module = generated_module(compiled)
    detection = module.DETECTION
    margin = detection["margin"] if margin is None else margin
    if not module.OUTPUTS:
        raise BgcError(
            f"{compiled.model.name}: the model has no detectors, so no residuals: "
            f"nothing to calibrate"
        )
    t, y, u = read_data(data, module.SIGNAL_INPUTS, module.OUTPUTS)
    dt = float(np.mean(np.diff(t)))
    samples = samples or detection["L_w"] or 1000
    t0 = detection["t0"] if t0 is None else t0
    if t0 + samples > len(t):
        raise BgcError(f"{data}: {len(t)} samples are fewer than t0 + L_w = {t0 + samples}")
    sup: dict[str, dict[str, float]] = {}
    notes = []

    def record(kind: str, rows: tuple[str, ...], residuals: np.ndarray) -> None:
        J = module.evaluation_function(residuals, dt, samples, t0)
        largest = np.where(np.isfinite(J), J, -np.inf).max(axis=0)
        kept = {row: float(v) for row, v in zip(rows, largest, strict=True) if math.isfinite(v)}
        lost = [row for row in rows if row not in kept]
        if lost:
            notes.append(
                f"{kind}: no threshold for {', '.join(lost)}: J_L is not finite at "
                f"any sample (a residual NaN or infinite throughout its window of "
                f"{samples} samples from sample {t0})"
            )
        if kept:
            sup[kind] = kept

    if module.ARR_ROWS:
        record("arrs", module.ARR_ROWS, module.arrs(t, y, u if module.SIGNAL_INPUTS else None))
    else:
        notes.append(f"no ARRs ({_no_arrs_reason(compiled)}): no thresholds")
    if not module.ROWS and module.ARR_ROWS:
        notes.append(f"no EARRs ({_no_earrs_reason(compiled)}): no EARR or IEARR thresholds")
    if module.ROWS and module.OBSERVER_GAIN is not None:
        window = round(detection["T"] / dt) if detection["T"] else None
        try:
            detector = module.Detector(  # no thresholds: only the residuals are needed
                dt, samples=samples, t0=t0, window=window, form=form, thresholds={}
            )
        except ValueError as exc:
            raise BgcError(f"{compiled.model.name}: {exc}") from None
        inputs = u if module.INPUTS else None
        steps = [detector.step(y[k], None if inputs is None else inputs[k]) for k in range(len(t))]
        record("earrs", module.ROWS, np.array([s["r"] for s in steps]))
        if window is not None:
            record("iearrs", module.ROWS, np.array([s["iearr"] for s in steps]))
        else:
            notes.append("no detection.T: no IEARR thresholds")
    elif module.ROWS:
        notes.append("no certified observer gain: no EARR or IEARR thresholds")
    thresholds = {kind: {row: margin * v for row, v in rows.items()} for kind, rows in sup.items()}
    return {
        "format": FORMAT,
        "model": compiled.model.name,
        "digest": module.DIGEST,
        "data": data.name,
        "samples_in_data": len(t),
        "dt": dt,
        "t0": t0,
        "L_w": samples,
        "T": detection["T"],
        "form": form,
        "margin": margin,
        "sup": sup,
        "thresholds": thresholds,
        "notes": notes,
    }


def _no_arrs_reason(compiled: Compiled) -> str:
    if compiled.diagnosis_error:
        return f"the fault-diagnosis stage has no solution: {compiled.diagnosis_error}"
    return "no detector gives an ARR"


def _no_earrs_reason(compiled: Compiled) -> str:
    diagnosis = compiled.diagnosis
    assert diagnosis is not None
    if not diagnosis.form.rows:
        return "no ARR is of the residual form (8)"
    return (
        "the nonlinear part Psi of the ARRs is not Lipschitz (over the operating region, "
        "or globally when none is declared: see observer.ranges and observer.region)"
    )


def calibration_text(record: dict[str, Any]) -> str:
    return json.dumps(record, indent=1, allow_nan=False) + "\n"


def monte_carlo(
    compiled: Compiled,
    scenario: str,
    runs: int,
    *,
    false_alarm: float | None = None,
    confidence: float = 0.95,
    seed: int = 0,
    distribution: str = "uniform",
    margin: float | None = None,
    form: str = "linear",
    engine: str = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Any = None,
    box: Any = None,
) -> dict[str, Any]:
    """The calibration record from ``runs`` fault-free Monte-Carlo runs of ``scenario``
    (its faults removed), the uncertain parameters drawn from ``distribution`` in their
    box and fresh noise per run (see :mod:`bgc.simulation.montecarlo`).

    Each residual's threshold is, with ``false_alarm`` P, the order statistic of its
    ``runs`` per-run maxima of J_L whose per-run false-alarm probability is at most P by a
    one-sided Clopper-Pearson bound at ``confidence``; without P, ``margin`` (default
    detection.margin) times the largest of them.

    Raises
    ------
    BgcError
        An unknown scenario or distribution, bad numbers, a P smaller than ``runs`` runs
        can support, a model without detectors.

    Notes
    -----
    ``box`` (a :class:`bgc.simulation.montecarlo.Box`) replaces the parameters' declared
    uncertainty (what a benchmark of a model without declared uncertainty draws from).
    """
    from bgc.simulation import montecarlo as mc

    module = generated_module(compiled)
    detection = module.DETECTION
    if not module.OUTPUTS:
        raise BgcError(
            f"{compiled.model.name}: the model has no detectors, so no residuals: "
            f"nothing to calibrate"
        )
    check_monte_carlo(runs, false_alarm, confidence, distribution, workers)
    chosen = mc.scenario_named(compiled.model, scenario)
    order = None
    if false_alarm is not None:
        order = mc.order_statistic(runs, false_alarm, confidence)
        if order is None:
            smallest = mc.smallest_false_alarm(runs, confidence)
            raise BgcError(
                f"--false-alarm {false_alarm:g} is smaller than {runs} runs can support at "
                f"{confidence:.0%} confidence (at least {smallest:.3g}, about 3/N at 95 %): "
                f"run at least {_runs_for(false_alarm, confidence)} runs"
            )
    margin = float(detection["margin"] if margin is None else margin)
    box = mc.parameter_box(compiled.model) if box is None else box
    payload = mc.payload_of(compiled, form, engine)
    case = mc.fault_free_case(chosen, box, distribution, seed, mc.CALIBRATION)
    outcomes = mc.run_cases(
        payload, [(case, runs)], workers=workers, scheduler=scheduler, progress=progress
    )[case.label]
    families = [f for f in ("arrs", "earrs", "iearrs") if f in outcomes[0].peaks]
    rows = _rows(module)
    sup: dict[str, dict[str, float]] = {}
    thresholds: dict[str, dict[str, float]] = {}
    maxima: dict[str, dict[str, Any]] = {}
    notes: list[str] = []
    for family in families:
        peaks = np.array([o.peaks[family] for o in outcomes])  # (runs, rows)
        maxima[family] = {}
        for j, row in enumerate(rows[family]):
            column = peaks[:, j]
            summary = mc.maxima_summary(column)
            maxima[family][row] = summary
            value = mc.threshold_of(column, order, margin)
            if value is None:
                notes.append(f"{family}: no threshold for {row}: J_L is never finite")
                continue
            thresholds.setdefault(family, {})[row] = value
            sup.setdefault(family, {})[row] = float(np.nanmax(column))
    if not box.names:
        notes.append(
            "no parameter declares an uncertainty: the runs differ by their noise alone"
            + ("" if chosen.noise else ", and the scenario has none: every run is the same")
        )
    dt = chosen.dt
    samples = int(detection["L_w"] or 1000)
    exceed = None if order is None else runs - order
    return {
        "format": FORMAT,
        "model": compiled.model.name,
        "digest": module.DIGEST,
        "data": None,
        "dt": dt,
        "t0": int(detection["t0"]),
        "L_w": samples,
        "T": detection["T"],
        "form": form,
        "margin": None if order is not None else margin,
        "sup": sup,
        "thresholds": thresholds,
        "notes": notes,
        "monte_carlo": {
            "scenario": chosen.name,
            "runs": runs,
            "seed": seed,
            "duration": chosen.duration,
            "false_alarm": false_alarm,
            "confidence": confidence if false_alarm is not None else None,
            "rule": (
                f"order statistic {order} of {runs} per-run maxima of J_L ({exceed} above "
                f"it): per-run false-alarm probability <= "
                f"{mc.upper_bound(exceed, runs, confidence):.6g} at {confidence:.0%} "
                f"confidence (one-sided Clopper-Pearson)"
                if order is not None and exceed is not None
                else f"{margin:g} x the largest of {runs} per-run maxima of J_L"
            ),
            "order": order,
            "bound": None if exceed is None else mc.upper_bound(exceed, runs, confidence),
            "distribution": {"kind": distribution, "parameters": box.record()},
            "noise": [
                {"output": n.output, "relative": n.relative, "std": n.std} for n in chosen.noise
            ],
            "x_hat0": list(chosen.x_hat0 or [0.0] * len(module.STATES)),
            "engine": "c" if payload.c_files else "python",
            "maxima": maxima,
        },
    }


def _rows(module: Any) -> dict[str, tuple[str, ...]]:
    return {
        "arrs": tuple(module.ARR_ROWS),
        "earrs": tuple(module.ROWS),
        "iearrs": tuple(module.ROWS),
    }


def _runs_for(false_alarm: float, confidence: float) -> int:
    """The fewest runs whose largest maximum supports ``false_alarm``."""
    return math.ceil(math.log(1 - confidence) / math.log(1 - false_alarm))


def check_monte_carlo(
    runs: int,
    false_alarm: float | None,
    confidence: float,
    distribution: str,
    workers: int | None,
) -> None:
    """Every problem of the Monte-Carlo options at once (raises BgcError)."""
    from bgc.simulation.montecarlo import DISTRIBUTIONS

    problems = []
    if runs < 2:
        problems.append(f"--monte-carlo needs at least 2 runs, found {runs}")
    if false_alarm is not None and not (0 < false_alarm < 1):
        problems.append(f"--false-alarm must lie in (0, 1), found {false_alarm}")
    if not (0 < confidence < 1):
        problems.append(f"--confidence must lie in (0, 1), found {confidence}")
    if distribution not in DISTRIBUTIONS:
        problems.append(
            f"unknown distribution {distribution!r}; expected one of {', '.join(DISTRIBUTIONS)}"
        )
    if workers is not None and workers < 1:
        problems.append(f"--workers must be at least 1, found {workers}")
    if problems:
        raise BgcError("; ".join(problems))
