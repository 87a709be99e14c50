"""The detectors on a scenario's samples, as deployed, and their evaluation.

:func:`residuals` runs the generated module on the sampled (noisy) outputs: the ARRs from
``y`` and ``u`` (the module's ``arrs``), and with a certified observer gain the streaming
``Detector`` (the observer, the EARRs of its output error, the sliding IEARR, in the form of
the settings; in Python, or the same model's generated C detector), and the EARRs and
IEARRs of the other form from the same output error (the batch ``earrs`` and
``iearrs_window``, which give the streaming detector's numbers), each residual evaluated by
J_L (``evaluation_function``, window ``L_w`` from sample ``t0``).
:func:`evaluate` compares J_L with thresholds: the largest J_L before the first fault,
false alarms before it, the first alarm after it (the detection delay) and whether the alarm
is sustained while the fault lasts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from bgc.codegen.c_loader import CResidualError

#: The residual families, in the order they are reported: the linear forms of the EARRs and
#: IEARRs under their plain names, the exact forms with ``_exact``; ``arrs_adaptive``, for a
#: model whose ARRs have adaptive thresholds, is |r| / (a(t) + m(t)), whose threshold is 1.
FAMILIES = ("arrs", "arrs_adaptive", "earrs", "iearrs", "earrs_exact", "iearrs_exact")
#: The families whose threshold is fixed, not set from fault-free runs.
FIXED_THRESHOLDS = {"arrs_adaptive": 1.0}


def family_name(family: str, form: str) -> str:
    """The name of the EARR or IEARR ``family`` in ``form``: ``earrs``, ``earrs_exact``..."""
    return family if form == "linear" else f"{family}_exact"


@dataclass(frozen=True, eq=False)
class Family:
    """One family of residuals of a run: its rows, the residuals ``r`` (k, rows) and their
    evaluation functions ``J`` (k, rows; NaN until the window is full)."""

    name: str
    rows: tuple[str, ...]
    r: np.ndarray
    J: np.ndarray


@dataclass(frozen=True, eq=False)
class Detected:
    """What the detectors gave on one run: the families, and the observer's output
    estimate ``y_hat`` and error ``e`` (None without a certified gain)."""

    families: Mapping[str, Family]
    y_hat: np.ndarray | None
    e: np.ndarray | None


@dataclass(frozen=True)
class Settings:
    """How the detectors run: sample step, J_L window and settling sample, sliding IEARR
    window (samples, or None), the EARR/IEARR form and the observer's initial estimate."""

    dt: float
    samples: int
    t0: int
    window: int | None
    form: str
    x_hat0: tuple[float, ...] | None


def settings_of(module: ModuleType, dt: float, form: str, x_hat0) -> Settings:
    """The detector's settings from the model's ``detection`` section (as the generated
    module records it), at the scenario's ``dt``."""
    detection = module.DETECTION
    samples = int(detection["L_w"] or 1000)
    window = round(detection["T"] / dt) if detection["T"] else None
    return Settings(dt, samples, int(detection["t0"]), window, form, x_hat0)


def residuals(
    module: ModuleType,
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    u_signal: np.ndarray,
    settings: Settings,
    c: Any = None,
    both_forms: bool = True,
) -> Detected:
    """Every residual family the module offers, on one run's samples.

    Parameters
    ----------
    module : module
        The model's generated Python module.
    t, y : ndarray
        Sample times (k,) and the measured outputs (k, p).
    u, u_signal : ndarray
        The plant inputs (k, len(module.INPUTS)) and the model's inputs (k,
        len(module.SIGNAL_INPUTS)).
    settings : Settings
    c : CResiduals, optional
        The same model's generated C, bound by :func:`bgc.codegen.load_c`: the streaming
        detector then runs in C (``CDetector.run``, one call per run) instead of the Python
        ``Detector.run``, whose J_L it takes; the ARRs and their J_L stay the module's.
    both_forms : bool
        Also the EARRs and IEARRs of the form the detector does not run, from its output
        error (False: only what the deployed detector computes).

    Returns
    -------
    Detected
    """
    s = settings
    families: dict[str, Family] = {}

    def add(name: str, rows: tuple[str, ...], r: np.ndarray, J: np.ndarray | None = None) -> None:
        r = np.asarray(r, dtype=float).reshape(len(t), len(rows))
        if J is None:
            J = module.evaluation_function(r, s.dt, s.samples, s.t0)
        families[name] = Family(name, rows, r, np.asarray(J, dtype=float).reshape(r.shape))

    if module.ARR_ROWS:
        signals = u_signal if module.SIGNAL_INPUTS else None
        r = module.arrs(t, y, signals)
        add("arrs", tuple(module.ARR_ROWS), r)
        if "arr_thresholds" in module.FEATURES:  # the adaptive alarm |r| > a(t) + m(t)
            bound = module.arr_thresholds(t, y, signals) + module.arr_noise_margins(t, y, signals)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.abs(r) / bound
            add("arrs_adaptive", tuple(module.ARR_ROWS), ratio, ratio)
    rows = tuple(module.ROWS)

    def stream(form: str) -> dict[str, Any]:
        """The streaming detector in ``form`` over the run (C when given, else Python)."""
        options = {
            "samples": s.samples,
            "t0": s.t0,
            "form": form,
            "x_hat0": None if s.x_hat0 is None else list(s.x_hat0),
        }
        if c is None:
            detector = module.Detector(s.dt, window=s.window, **options)
        else:
            detector = c.detector(s.dt, module.OBSERVER_GAIN, window=s.window or 0, **options)
        return detector.run(y, u if module.INPUTS else None)

    def add_stream(out: dict[str, Any], form: str) -> None:
        # the C detector's own J_L (the same sums over the same samples, streamed) spares
        # evaluating the block again
        from_c = c is not None
        add(family_name("earrs", form), rows, out["r"], out["J"] if from_c else None)
        if s.window is not None:
            J = out["J_iearr"] if from_c else None
            add(family_name("iearrs", form), rows, out["iearr"], J)

    y_hat = e = None
    if module.ROWS and module.OBSERVER_GAIN is not None:
        out = stream(s.form)
        e = np.asarray(out["e"], dtype=float)
        y_hat = y - e
        add_stream(out, s.form)
    if both_forms and e is not None:  # the other form, from the same output error
        other = "exact" if s.form == "linear" else "linear"
        streamed: dict[str, Any] | None = None
        if c is not None:  # in C the observer costs little: stream the other form too
            try:
                streamed = stream(other)
            except CResidualError:  # the model's C does not stream it
                streamed = None
        if streamed is not None:
            add_stream(streamed, other)
        else:  # the batch functions (the streaming detector's numbers)
            signals = u_signal if module.SIGNAL_INPUTS else None
            add(family_name("earrs", other), rows, module.earrs(t, e, y, signals, form=other))
            if s.window is not None and (
                other == "linear" or "iearrs_window_exact" in module.FEATURES
            ):
                iearr = module.iearrs_window(t, e, s.window, y=y, u=signals, form=other)
                add(family_name("iearrs", other), rows, iearr)
    return Detected({name: families[name] for name in FAMILIES if name in families}, y_hat, e)


def sup(J: np.ndarray, until: int | None = None) -> np.ndarray:
    """The largest finite J_L per column over samples ``[0, until)`` (NaN where none is)."""
    part = J[:until] if until is not None else J
    finite = np.where(np.isfinite(part), part, -np.inf)
    largest = finite.max(axis=0) if len(part) else np.full(J.shape[1], -np.inf)
    return np.where(np.isfinite(largest), largest, np.nan)


def evaluate(
    family: Family,
    thresholds: Mapping[str, float],
    t: np.ndarray,
    onset: float | None,
    end: float | None,
) -> dict[str, dict[str, Any]]:
    """Each residual of a family against its threshold.

    Parameters
    ----------
    family : Family
    thresholds : mapping of str to float
        Row -> threshold (a row without one is evaluated without alarms).
    t : ndarray
        Sample times.
    onset : float or None
        The first fault's start (None: a fault-free run).
    end : float or None
        When the fault stops acting (a pulse's end), None for one that lasts to the end.

    Returns
    -------
    dict
        Row -> ``sup_fault_free`` (the largest J_L before the onset, or over the run),
        ``threshold``, ``false_alarms`` (samples alarmed before the onset), ``first_false_alarm``
        (its time), ``first_alarm`` and ``delay`` (the first alarm at or after the onset and its
        delay), ``sustained`` (the alarm holds at every sample from the first alarm to the
        fault's end or the run's end).
    """
    k = len(t)
    before = k if onset is None else int(np.searchsorted(t, onset, side="left"))
    largest = sup(family.J, before)
    result: dict[str, dict[str, Any]] = {}
    for j, row in enumerate(family.rows):
        threshold = thresholds.get(row)
        J = family.J[:, j]
        entry: dict[str, Any] = {
            "sup_fault_free": _number(largest[j]),
            "sup": _number(sup(family.J[:, j : j + 1])[0]),
            "threshold": threshold,
        }
        if threshold is not None:
            alarm = np.isfinite(J) & (threshold < J)
            false = np.flatnonzero(alarm[:before])
            entry["false_alarms"] = len(false)
            entry["first_false_alarm"] = float(t[false[0]]) if len(false) else None
            if onset is not None:
                after = np.flatnonzero(alarm[before:]) + before
                first = int(after[0]) if len(after) else None
                entry["first_alarm"] = None if first is None else float(t[first])
                entry["delay"] = None if first is None else float(t[first] - onset)
                stop = k if end is None else int(np.searchsorted(t, end, side="left"))
                entry["sustained"] = bool(
                    first is not None and first < stop and alarm[first:stop].all()
                )
        result[row] = entry
    return result


def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None
