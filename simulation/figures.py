"""Figures of a study with matplotlib (Agg backend), PNG and SVG, byte-identical for the same
study on one machine.

Per scenario: the residuals of each family (``<scenario>-residuals``), their evaluation
functions J_L with the thresholds (``<scenario>-evaluation``), and for a faulty scenario the
injected fault signals (``<scenario>-faults``); the fault onset is marked on each. For the
paper's example these are its Figs 6-14 (docs/paper.md). Long runs are drawn from a min/max
envelope of at most :data:`POINTS` points per line, which keeps every peak.
"""

from __future__ import annotations

import io
import itertools
from typing import Any

import numpy as np

from .output import LABELS
from .study import Result, Study

POINTS = 4000
FORMATS = ("png", "svg")


def figure_files(plt: Any, figure: Any, stem: str) -> dict[str, bytes]:
    """``<stem>.png`` and ``<stem>.svg`` of a figure, without time stamps or version strings
    (the same figure, the same bytes); the figure is closed."""
    files = {}
    for fmt in FORMATS:
        buffer = io.BytesIO()
        metadata = {"Date": None} if fmt == "svg" else {"Software": None}
        figure.savefig(buffer, format=fmt, metadata=metadata)
        files[f"{stem}.{fmt}"] = buffer.getvalue()
    plt.close(figure)
    return files


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:  # an optional dependency
        raise ImportError(
            "figures need matplotlib: pip install 'bgc[plots]', or pass --no-plots"
        ) from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "svg.hashsalt": "bgc",
            "svg.fonttype": "path",
            "path.simplify": False,
            "figure.dpi": 100,
            "font.size": 8,
        }
    )
    return plt


def envelope(t: np.ndarray, values: np.ndarray, points: int = POINTS):
    """At most ``points`` samples of a line that keep its extremes: each of ``points // 2``
    bins gives its minimum and its maximum, in time order (NaN bins are dropped)."""
    if len(t) <= points:
        return t, values
    bins = points // 2
    edges = np.linspace(0, len(t), bins + 1).astype(int)
    out_t, out_v = [], []
    for a, b in itertools.pairwise(edges):
        part = values[a:b]
        finite = np.flatnonzero(np.isfinite(part))
        if not len(finite):
            continue
        lo, hi = a + finite[np.argmin(part[finite])], a + finite[np.argmax(part[finite])]
        for k in sorted({int(lo), int(hi)}):
            out_t.append(t[k])
            out_v.append(values[k])
    return np.array(out_t), np.array(out_v)


def _onset(axes, result: Result) -> None:
    if result.scenario.onset is not None:
        axes.axvline(result.scenario.onset, color="0.4", linestyle=":", linewidth=1)


def _figure(plt, rows: int, title: str):
    figure, axes = plt.subplots(rows, 1, figsize=(7, 1.9 * rows + 0.6), sharex=True, squeeze=False)
    figure.suptitle(title)
    return figure, [a[0] for a in axes]


def _residuals(plt, result: Result, evaluation: bool):
    families = list(result.detected.families.values())
    kind = "evaluation functions J_L" if evaluation else "residuals"
    figure, axes = _figure(plt, max(len(families), 1), f"{result.scenario.name}: {kind}")
    t = result.plant.t
    for ax, family in zip(axes, families, strict=False):
        values = family.J if evaluation else family.r
        for j, row in enumerate(family.rows):
            (line,) = ax.plot(*envelope(t, values[:, j]), linewidth=0.8, label=row)
            threshold = result.thresholds.get(family.name, {}).get(row)
            if evaluation and threshold is not None:
                ax.axhline(threshold, color=line.get_color(), linestyle="--", linewidth=0.8)
        ax.set_ylabel(LABELS[family.name] + (" J_L" if evaluation else ""))
        ax.legend(loc="upper right", fontsize=7)
        _onset(ax, result)
    axes[-1].set_xlabel("t [s]")
    return figure


def _faults(plt, result: Result):
    figure, axes = _figure(plt, 1, f"{result.scenario.name}: injected faults")
    t = result.plant.t
    for j, fault in enumerate(result.bound.faults):
        name = fault.event.target if fault.event.kind == "fault" else f"d{fault.event.target}"
        axes[0].plot(*envelope(t, result.plant.f[:, j]), linewidth=0.9, label=name)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[0].set_xlabel("t [s]")
    _onset(axes[0], result)
    return figure


def figures(study: Study) -> tuple[dict[str, bytes], dict[str, list[str]]]:
    """The figure files (name -> bytes) and, per scenario, the PNG names for the report."""
    plt = _pyplot()
    files: dict[str, bytes] = {}
    listed: dict[str, list[str]] = {}
    for result in study.results:
        name = result.scenario.name
        drawn: dict[str, Any] = {
            f"{name}-residuals": _residuals(plt, result, evaluation=False),
            f"{name}-evaluation": _residuals(plt, result, evaluation=True),
        }
        if result.bound.faults:
            drawn = {**drawn, f"{name}-faults": _faults(plt, result)}
        for stem, figure in drawn.items():
            files.update(figure_files(plt, figure, stem))
            listed.setdefault(name, []).append(f"{stem}.png")
    return files, listed
