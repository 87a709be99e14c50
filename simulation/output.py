"""The files of a study: one time series per scenario, the summary and the report.

Every file is a pure function of the study (the same model, the same bytes): the ``.npz``
archives are written with a fixed time stamp, the CSV and JSON with fixed number formats.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping
from typing import Any

import numpy as np

from .study import Result, Study

SUMMARY_FORMAT = "bgc-scenarios/1"
#: The paper's Table 2 (thresholds on J_L for its fault-free run), for the report.
PAPER_TABLE_2 = {
    "arrs": (3.9419, 4.3557),
    "earrs": (6.1028e-4, 1.5012e-3),
    "iearrs": (1.5252e-3, 3.3191e-4),
}
LABELS = {
    "arrs": "ARR",
    "arrs_adaptive": "adaptive ARR",
    "earrs": "EARR",
    "iearrs": "IEARR",
    "earrs_exact": "exact EARR",
    "iearrs_exact": "exact IEARR",
}


def columns(result: Result, study: Study) -> dict[str, np.ndarray]:
    """The time series of one scenario, column name -> (k,) array: ``t``, the inputs, the
    outputs ``y`` (measured), ``y_clean`` (before noise), ``y_hat`` and ``e``, each fault's
    signal ``f:<target>``, each disturbance ``d:<name>``, and per residual family ``r``,
    ``J`` and ``alarm`` columns (``<family>:<row>``, ``J_<family>:<row>``,
    ``alarm_<family>:<row>``)."""
    plant, out = result.plant, {"t": result.plant.t}
    for j, name in enumerate(study.inputs):
        out[name] = plant.u_signal[:, j]
    for j, name in enumerate(study.outputs):
        out[name] = result.y[:, j]
        out[f"{name}_clean"] = plant.y[:, j]
        if result.detected.e is not None:
            assert result.detected.y_hat is not None
            out[f"{name}_hat"] = result.detected.y_hat[:, j]
            out[f"e_{name}"] = result.detected.e[:, j]
    for j, fault in enumerate(result.bound.faults):
        out[f"f:{fault.event.target}"] = plant.f[:, j]
    for j, name in enumerate(result.bound.disturbance_names):
        out[f"d:{name}"] = plant.d[:, j]
    for family in result.detected.families.values():
        thresholds = result.thresholds.get(family.name, {})
        for j, row in enumerate(family.rows):
            out[f"{family.name}:{row}"] = family.r[:, j]
            out[f"J_{family.name}:{row}"] = family.J[:, j]
            if row in thresholds:
                J = family.J[:, j]
                out[f"alarm_{family.name}:{row}"] = (np.isfinite(J) & (thresholds[row] < J)).astype(
                    float
                )
    return out


def npz_bytes(data: Mapping[str, np.ndarray]) -> bytes:
    """An ``.npz`` archive (readable by ``numpy.load``) with a fixed time stamp."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, values in data.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(values), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, member.getvalue())
    return buffer.getvalue()


def csv_text(data: Mapping[str, np.ndarray]) -> str:
    """The columns as CSV with a header row, every number in ``repr`` form (round-trips)."""
    names = list(data)
    table = np.column_stack([data[n] for n in names])
    lines = [",".join(names)]
    lines += [",".join(repr(float(v)) for v in row) for row in table]
    return "\n".join(lines) + "\n"


def summary(study: Study) -> dict[str, Any]:
    """The summary record (docs/json-format.md#scenario-summary)."""
    scenarios = []
    for result in study.results:
        s = result.scenario
        settings = study.settings[s.name]
        scenarios.append(
            {
                "name": s.name,
                "description": s.description,
                "requested": s.name in study.requested,
                "duration": s.duration,
                "dt": s.dt,
                "samples": s.samples + 1,
                "faults": [
                    {
                        "target": f.target,
                        "kind": f.kind,
                        "profile": f.profile,
                        "start": f.start,
                    }
                    for f in s.faults
                ],
                "onset": s.onset,
                "noise_std": dict(zip(study.outputs, result.noise_std.tolist(), strict=True)),
                "seed": s.seed,
                "integrator_steps": result.plant.steps,
                "detector": {
                    "L_w": settings.samples,
                    "t0": settings.t0,
                    "window": settings.window,
                    "form": settings.form,
                },
                "thresholds_from": result.threshold_source,
                "residuals": {k: dict(v) for k, v in result.evaluation.items()},
            }
        )
    return {
        "format": SUMMARY_FORMAT,
        "model": study.model,
        "digest": study.digest,
        "margin": study.margin,
        "integrator": dict(study.integrator),
        "engine": study.engine,
        "scenarios": scenarios,
    }


def summary_text(study: Study) -> str:
    return json.dumps(summary(study), indent=1, allow_nan=False) + "\n"


def _format(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def report(study: Study, figures: Mapping[str, list[str]]) -> str:
    """The Markdown report: per scenario the evaluation table and the figures, and the
    thresholds beside the paper's Table 2 (for the paper's example)."""
    lines = [f"# Scenarios of {study.model}", ""]
    lines += [
        f"Integrator: scipy `solve_ivp` {study.integrator['method']}, rtol "
        f"{study.integrator['rtol']:g}, atol {study.integrator['atol']}. Thresholds: margin "
        f"{study.margin:g} x sup J_L over the reference runs. Digest `{study.digest[:16]}`.",
        "",
    ]
    for result in study.results:
        s = result.scenario
        lines += [f"## {s.name}", "", s.description or "", ""]
        if s.faults:
            events = "; ".join(
                f"{f.target} ({f.kind}) {f.profile} from t = {f.start:g} s" for f in s.faults
            )
            lines += [f"Faults: {events}.", ""]
        lines += [f"Thresholds: {result.threshold_source}.", ""]
        header = "| family | residual | sup J_L fault-free | threshold | false alarms |"
        rule = "|---|---|---|---|---|"
        if s.faults:
            header += " first alarm s | delay s | sustained |"
            rule += "---|---|---|"
        lines += [header, rule]
        for family, rows in result.evaluation.items():
            for row, entry in rows.items():
                cells = [
                    LABELS[family],
                    row,
                    _format(entry["sup_fault_free"]),
                    _format(entry["threshold"]),
                    _format(entry.get("false_alarms")),
                ]
                if s.faults:
                    cells += [
                        _format(entry.get("first_alarm")),
                        _format(entry.get("delay")),
                        _format(entry.get("sustained")),
                    ]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        for figure in figures.get(s.name, []):
            lines += [f"![{figure}]({figure})", ""]
    if study.model == "single_link_manipulator":
        lines += _table_2(study)
    return "\n".join(lines).rstrip() + "\n"


def _table_2(study: Study) -> list[str]:
    reference = next((r for r in study.results if r.scenario.name == "fault_free"), None)
    if reference is None:
        return []
    lines = [
        "## Thresholds beside the paper's Table 2",
        "",
        "margin x sup J_L of the fault-free run, and the paper's numbers (which its unstated "
        "input, run length and J_L convention make unreproducible; the orderings are what "
        "can be compared: docs/paper.md).",
        "",
        "| method | r1 (bgc) | r2 (bgc) | r1 (paper) | r2 (paper) |",
        "|---|---|---|---|---|",
    ]
    for family, paper in PAPER_TABLE_2.items():
        values = list(reference.thresholds.get(family, {}).values())
        ours = [_format(v) for v in values[:2]] + ["-"] * (2 - len(values[:2]))
        lines.append(f"| {LABELS[family]}s | {ours[0]} | {ours[1]} | {paper[0]:g} | {paper[1]:g} |")
    return [*lines, ""]


def study_files(study: Study, fmt: str = "npz", plots: bool = True) -> dict[str, str | bytes]:
    """Every file of a study: ``<scenario>.npz`` (or ``.csv``) per scenario run,
    ``scenarios.json`` (the summary), ``scenarios.md`` (the report) and the figures."""
    files: dict[str, str | bytes] = {}
    for result in study.results:
        data = columns(result, study)
        name = result.scenario.name
        files[f"{name}.{fmt}"] = npz_bytes(data) if fmt == "npz" else csv_text(data)
    listed: Mapping[str, list[str]] = {}
    if plots:
        from .figures import figures

        drawn, listed = figures(study)
        files.update(drawn)
    files["scenarios.json"] = summary_text(study)
    files["scenarios.md"] = report(study, listed)
    return files
