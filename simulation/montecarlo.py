"""Monte-Carlo runs of a scenario: parameters drawn in their uncertainty, fresh noise per run.

A :class:`Case` is one scenario as run (its faults removed for calibration and for the
false-alarm rate, one fault at a scaled size for the missed-detection rate). Run ``i`` of a
case draws its parameters and its noise from a generator seeded by
``SeedSequence(seed, spawn_key=(stream, case, i))``, so that a run's numbers depend on the
seed and its index alone: the same for one worker, many, or a Dask cluster. Each worker
builds the plant, the generated module and the generated C once (:func:`_context`), sets one
BLAS thread, and integrates with the absolute tolerances of a pilot pass of the nominal
plant (done once per case, not per run). A run gives, per residual family, each residual's
largest J_L (before the fault's onset, or over the run) and with thresholds its first alarm
at or after the onset.

:func:`order_statistic` and :func:`clopper_pearson` turn the per-run maxima into thresholds
for a false-alarm probability per run: J_L's windows overlap by ``L_w - 1`` samples, so the
samples of one run are not independent, while the runs are. The threshold is the ``k``-th
smallest of the ``N`` maxima, with ``k`` the smallest order whose exceedance probability is
at most ``P`` with the stated confidence: that probability is Beta(N - k + 1, k) distributed
whatever the distribution of the maxima, and its ``confidence`` quantile is the one-sided
Clopper-Pearson upper bound for ``N - k`` exceedances in ``N`` runs.
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing
import os
import pickle
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from scipy.stats import beta

from bgc.bondgraph.errors import BgcError
from bgc.bondgraph.model import Model
from bgc.bondgraph.scenarios import FaultEvent, Scenario

#: How parameters are drawn in their ``uncertainty`` box: ``uniform`` in the box, or
#: ``triangular`` with its mode at the nominal value.
DISTRIBUTIONS = ("uniform", "triangular")
#: The seed streams: calibration runs and evaluation runs never share a seed.
CALIBRATION, EVALUATION = 0, 1
#: The environment variables that hold a worker to one BLAS/OpenMP thread.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

#: Seconds to wait for a Dask scheduler to answer.
SCHEDULER_TIMEOUT = 10.0

Progress = Callable[[str, int, int], None]


# -- statistics ------------------------------------------------------------------------------


def clopper_pearson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The two-sided Clopper-Pearson interval of a binomial probability.

    Parameters
    ----------
    successes, trials : int
        ``x`` events in ``n`` trials.
    confidence : float
        The interval's coverage (0.95: 2.5 % in each tail).

    Returns
    -------
    tuple of float
        ``(lower, upper)``.

    Examples
    --------
    >>> clopper_pearson(0, 10)[0], round(clopper_pearson(0, 10)[1], 4)
    (0.0, 0.3085)
    """
    alpha = 1.0 - confidence
    x, n = successes, trials
    lower = 0.0 if x == 0 else float(beta.ppf(alpha / 2, x, n - x + 1))
    upper = 1.0 if x == n else float(beta.ppf(1 - alpha / 2, x + 1, n - x))
    return lower, upper


def upper_bound(exceedances: int, trials: int, confidence: float = 0.95) -> float:
    """The one-sided Clopper-Pearson upper bound of a probability, at ``confidence``, from
    ``exceedances`` events in ``trials`` trials.

    Examples
    --------
    >>> round(upper_bound(0, 100), 5)  # 1 - 0.05 ** (1 / 100)
    0.02951
    """
    if exceedances >= trials:
        return 1.0
    return float(beta.ppf(confidence, exceedances + 1, trials - exceedances))


def smallest_false_alarm(trials: int, confidence: float = 0.95) -> float:
    """The smallest false-alarm probability ``trials`` runs can support at ``confidence``:
    the upper bound with no exceedance, ``1 - (1 - confidence) ** (1 / trials)`` (about
    ``3 / trials`` at 95 %)."""
    return upper_bound(0, trials, confidence)


def order_statistic(trials: int, false_alarm: float, confidence: float = 0.95) -> int | None:
    """The order ``k`` (1-based) of the threshold among ``trials`` per-run maxima sorted up:
    the smallest with ``upper_bound(trials - k, trials, confidence) <= false_alarm``; None
    when even the largest maximum (``k = trials``) does not support ``false_alarm``.

    Examples
    --------
    >>> order_statistic(100, 0.05)  # 1 exceedance in 100: upper bound 0.0466
    99
    >>> order_statistic(50, 0.05) is None  # 1 - 0.05 ** (1 / 50) = 0.058 > 0.05
    True
    """
    x = np.arange(trials)  # exceedances: trials - k
    bounds = beta.ppf(confidence, x + 1, trials - x)
    allowed = np.flatnonzero(bounds <= false_alarm)
    if not len(allowed):
        return None
    return trials - int(allowed.max())


# -- parameters ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Box:
    """The uncertain parameters: names, nominal values and their ``[lo, hi]``."""

    names: tuple[str, ...]
    nominal: tuple[float, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def record(self) -> dict[str, dict[str, float]]:
        return {
            name: {"nominal": v, "lo": a, "hi": b}
            for name, v, a, b in zip(self.names, self.nominal, self.lo, self.hi, strict=True)
        }


def parameter_box(model: Model) -> Box:
    """The model's parameters that declare an ``uncertainty``, in the model's order."""
    chosen = [p for p in model.parameters if p.uncertainty is not None]
    return Box(
        tuple(p.name for p in chosen),
        tuple(float(p.value) for p in chosen),
        tuple(float(p.uncertainty[0]) for p in chosen if p.uncertainty is not None),
        tuple(float(p.uncertainty[1]) for p in chosen if p.uncertainty is not None),
    )


def draw(box: Box, distribution: str, rng: np.random.Generator) -> np.ndarray:
    """One draw of the uncertain parameters (in the box's order).

    ``uniform``: each independently uniform on ``[lo, hi]``; ``triangular``: each
    independently triangular on ``[lo, hi]`` with its mode at the nominal value.
    """
    lo, hi = np.array(box.lo), np.array(box.hi)
    if distribution == "uniform":
        return lo + (hi - lo) * rng.random(len(lo))
    assert distribution == "triangular"
    return np.array(
        [
            rng.triangular(a, m, b) if b > a else a
            for a, m, b in zip(lo, box.nominal, hi, strict=True)
        ]
    )


def run_generator(seed: int, stream: int, case: int, index: int) -> np.random.Generator:
    """The generator of run ``index`` of case ``case`` in seed stream ``stream``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, case, index)))


# -- the runs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Payload:
    """What a worker needs to run any case of one model: the model's text (the plant and the
    scenarios' binding are rebuilt from it), the generated Python module and, for the C
    engine, the generated C sources."""

    model_text: str
    model_file: str
    name: str
    module_text: str
    c_files: Mapping[str, bytes] | None
    form: str = "linear"
    rtol: float = 1e-8
    method: str = "LSODA"

    @property
    def key(self) -> str:
        digest = hashlib.sha256()
        for part in (self.model_text, self.model_file, self.module_text, self.form):
            digest.update(part.encode("utf-8") + b"\0")
        for file in sorted(self.c_files or {}):
            digest.update((self.c_files or {})[file])
        digest.update(f"{self.rtol!r} {self.method}".encode())
        return digest.hexdigest()


@dataclass(frozen=True)
class Case:
    """One scenario as the runs of a Monte-Carlo study run it.

    ``label`` names it in the results; ``number`` (with the study's seed and ``stream``)
    seeds its runs; ``thresholds`` (family -> row -> value), when given, make each run
    report its first alarm at or after the fault's onset.
    """

    label: str
    number: int
    scenario: Scenario
    stream: int
    box: Box
    distribution: str
    seed: int
    thresholds: Mapping[str, Mapping[str, float]] | None = None
    #: The fault's size factor (1 for the declared size; None for a fault-free case).
    factor: float | None = None


@dataclass(frozen=True)
class Outcome:
    """One run: its index, the drawn parameters, and per family each residual's largest J_L
    (before the onset; NaN where J_L is never finite) and first alarm time at or after the
    onset (NaN: none, or no thresholds)."""

    index: int
    parameters: np.ndarray
    peaks: Mapping[str, np.ndarray]
    first_alarm: Mapping[str, np.ndarray]


@dataclass
class _Prepared:
    bound: Any
    atol: np.ndarray
    std: np.ndarray
    settings: Any


@dataclass
class _Context:
    compiled: Any
    module: ModuleType
    c: Any
    #: per scenario as run (the digest of its pickle: the scenario's whole value)
    prepared: dict[str, _Prepared] = field(default_factory=dict)


#: The worker's model, module and C library, keyed by the payload's digest: built once per
#: worker process (a cache of values that depend on the payload alone).
_CONTEXTS: dict[str, _Context] = {}


def _limit_threads() -> None:
    """One BLAS/OpenMP thread in this (worker) process."""
    from threadpoolctl import threadpool_limits

    for variable in THREAD_VARIABLES:
        os.environ[variable] = "1"
    threadpool_limits(limits=1)


def _context(payload: Payload) -> _Context:
    key = payload.key
    if key not in _CONTEXTS:
        from bgc.codegen import load_python
        from bgc.pipeline import run_text

        from .study import load_c_sources

        compiled = run_text(payload.model_text, payload.model_file, "plant")
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / f"{payload.name}_residuals.py"
            path.write_text(payload.module_text, encoding="utf-8")
            module = load_python(scratch, payload.name)
        c = load_c_sources(payload.name, payload.c_files) if payload.c_files else None
        _CONTEXTS[key] = _Context(compiled, module, c)
    return _CONTEXTS[key]


def _prepare(payload: Payload, context: _Context, case: Case) -> _Prepared:
    """The case's bound scenario, the absolute tolerances of the nominal plant's pilot pass,
    the noise's standard deviations (relative noise: from the nominal plant without faults)
    and the detector's settings."""
    from .detect import settings_of
    from .plant import _right_hand_side, simulate_plant, state_tolerances
    from .signals import bind

    key = hashlib.sha256(pickle.dumps(case.scenario)).hexdigest()
    if key not in context.prepared:
        module, scenario = context.module, case.scenario
        bound = bind(scenario, context.compiled)
        atol = state_tolerances(
            _right_hand_side(module, bound), bound, payload.rtol, payload.method
        )
        std = np.zeros(len(module.OUTPUTS))
        if scenario.noise:
            healthy = bind(replace(scenario, faults=()), context.compiled)
            clean = simulate_plant(module, healthy, payload.rtol, atol, payload.method)
            span = np.ptp(clean.y, axis=0)
            outputs = list(module.OUTPUTS)
            for noise in scenario.noise:
                j = outputs.index(noise.output)
                std[j] = noise.std if noise.std is not None else (noise.relative or 0.0) * span[j]
        x_hat0 = tuple(bound.x_hat0)
        settings = settings_of(module, scenario.dt, payload.form, x_hat0)
        context.prepared[key] = _Prepared(bound, atol, std, settings)
    return context.prepared[key]


def one_run(payload: Payload, case: Case, index: int) -> Outcome:
    """Run ``index`` of ``case``: draw, integrate, add noise, detect."""
    from .detect import residuals, sup
    from .plant import simulate_plant

    context = _context(payload)
    prepared = _prepare(payload, context, case)
    module, bound = context.module, prepared.bound
    rng = run_generator(case.seed, case.stream, case.number, index)
    drawn = draw(case.box, case.distribution, rng)
    params = dict(zip(case.box.names, drawn.tolist(), strict=True))
    plant = simulate_plant(module, bound, payload.rtol, prepared.atol, payload.method, params)
    y = plant.y + rng.standard_normal(plant.y.shape) * prepared.std
    detected = residuals(
        module, plant.t, y, plant.u, plant.u_signal, prepared.settings, context.c, both_forms=False
    )
    onset = case.scenario.onset
    before = len(plant.t) if onset is None else int(np.searchsorted(plant.t, onset, side="left"))
    peaks, first = {}, {}
    for label, family in detected.families.items():
        name = label.removesuffix("_exact")  # the detector's form: arrs, earrs, iearrs
        peaks[name] = sup(family.J, before)
        limits = (case.thresholds or {}).get(name)
        alarm_times = np.full(len(family.rows), np.nan)
        if limits is not None and onset is not None:
            for j, row in enumerate(family.rows):
                if row in limits:
                    J = family.J[before:, j]
                    hits = np.flatnonzero(np.isfinite(J) & (limits[row] < J))
                    if len(hits):
                        alarm_times[j] = plant.t[before + hits[0]]
        first[name] = alarm_times
    return Outcome(index, drawn, peaks, first)


def run_chunk(payload: Payload, case: Case, indices: Sequence[int]) -> list[Outcome]:
    """The runs ``indices`` of ``case`` (one task of a worker)."""
    return [one_run(payload, case, i) for i in indices]


def _dask_chunk(payload: Payload, case: Case, indices: Sequence[int]) -> list[Outcome]:
    _limit_threads()
    return run_chunk(payload, case, indices)


def _cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1


def _chunks(count: int, size: int) -> Iterator[tuple[int, ...]]:
    for start in range(0, count, size):
        yield tuple(range(start, min(start + size, count)))


def run_cases(
    payload: Payload,
    cases: Sequence[tuple[Case, int]],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Progress | None = None,
) -> dict[str, list[Outcome]]:
    """Every run of each ``(case, runs)``, on local worker processes or a Dask cluster.

    Parameters
    ----------
    payload : Payload
        The model, its generated module and C (:func:`payload_of`).
    cases : sequence of (Case, int)
        Each case and its number of runs (runs ``0 .. runs - 1``).
    workers : int, optional
        Local worker processes (default: the cores this process may use; 1: the runs in
        this process, with one BLAS thread while they last).
    scheduler : str, optional
        The address of a Dask distributed scheduler: the runs go to its cluster instead.
    progress : callable, optional
        Called as ``progress(case label, runs done, runs in all)`` as runs complete.

    Returns
    -------
    dict
        Case label -> its outcomes in run order.

    Raises
    ------
    BgcError
        Dask is not installed, or the scheduler cannot be reached.
    """
    total = sum(n for _, n in cases)
    width = workers or (1 if scheduler else _cores())
    size = max(1, min(50, math.ceil(max(n for _, n in cases) / (4 * max(width, 1)))))
    tasks = [(case, chunk) for case, n in cases for chunk in _chunks(n, size)]
    results: dict[str, list[Outcome]] = {case.label: [] for case, _ in cases}
    done = 0

    def collect(case: Case, outcomes: list[Outcome]) -> None:
        nonlocal done
        results[case.label].extend(outcomes)
        done += len(outcomes)
        if progress is not None:
            progress(case.label, done, total)

    if progress is not None:
        progress("", 0, total)
    if scheduler is not None:
        _on_dask(payload, tasks, scheduler, collect)
    elif width == 1:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            for case, chunk in tasks:
                collect(case, run_chunk(payload, case, chunk))
    else:
        # fork where there is one (no re-import of the caller's main module), else spawn
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
        with ProcessPoolExecutor(width, mp_context=context, initializer=_limit_threads) as pool:
            pending = {pool.submit(run_chunk, payload, case, chunk): case for case, chunk in tasks}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    collect(pending.pop(future), future.result())
    return {label: sorted(found, key=lambda o: o.index) for label, found in results.items()}


def _on_dask(payload: Payload, tasks, scheduler: str, collect) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise BgcError(
            "--scheduler needs Dask distributed: pip install 'bgc[montecarlo]'"
        ) from None
    try:
        client = Client(scheduler, timeout=SCHEDULER_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise BgcError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    with client:
        shared = client.scatter(payload, broadcast=True)
        futures = {
            client.submit(_dask_chunk, shared, case, chunk, pure=False): case
            for case, chunk in tasks
        }
        for future in as_completed(futures, loop=client.loop):
            collect(futures[future], future.result())


# -- cases -----------------------------------------------------------------------------------


def fault_free_case(
    scenario: Scenario,
    box: Box,
    distribution: str,
    seed: int,
    stream: int,
    thresholds: Mapping[str, Mapping[str, float]] | None = None,
) -> Case:
    """The case of ``scenario`` without its faults (case number 0 of ``stream``)."""
    return Case(
        f"{scenario.name} (no fault)",
        0,
        replace(scenario, faults=()),
        stream,
        box,
        distribution,
        seed,
        thresholds,
    )


def scaled(event: FaultEvent, factor: float) -> FaultEvent:
    """A fault event at ``factor`` times its declared size (its size, or a drift's rate).

    Raises
    ------
    BgcError
        An expression profile, which has no size to scale, with a factor other than 1.
    """
    if factor == 1:
        return event
    if event.profile == "expression":
        raise BgcError(
            f"fault {event.target}: an expression profile has no size to scale; use --sizes 1"
        )
    return replace(
        event,
        size=None if event.size is None else event.size * factor,
        rate=None if event.rate is None else event.rate * factor,
    )


def payload_of(
    compiled: Any, form: str = "linear", engine: str = "auto", rtol: float = 1e-8
) -> Payload:
    """The payload of a compiled model (compiled to the ``ir`` stage) for the detector
    ``engine`` (``auto``: the C detector when a C compiler is found)."""
    from bgc.pipeline import generated_python

    from .study import c_sources, resolve_engine

    text = compiled.text
    if text is None:
        text = Path(compiled.source).read_text(encoding="utf-8")
    chosen = resolve_engine(engine)
    module_text = generated_python(compiled)
    files = c_sources(compiled) if chosen == "c" else None
    return Payload(text, str(compiled.source), compiled.model.name, module_text, files, form, rtol)


def scenario_named(model: Model, name: str) -> Scenario:
    """The model's scenario ``name``.

    Raises
    ------
    BgcError
        A model without scenarios, or no scenario of that name.
    """
    scenarios = model.sections.scenarios
    if not scenarios:
        raise BgcError(f"{model.name}: the model has no scenarios section")
    by_name = {s.name: s for s in scenarios}
    if name not in by_name:
        raise BgcError(f"no scenario named {name}; the model has {', '.join(by_name)}")
    return by_name[name]


def maxima_summary(peaks: np.ndarray) -> dict[str, float | None]:
    """min, median, mean, max of the finite per-run maxima of one residual, and how many
    runs have none (J_L never finite)."""
    finite = peaks[np.isfinite(peaks)]
    if not len(finite):
        return {"min": None, "median": None, "mean": None, "max": None, "missing": len(peaks)}
    return {
        "min": float(finite.min()),
        "median": float(np.median(finite)),
        "mean": float(finite.mean()),
        "max": float(finite.max()),
        "missing": int(len(peaks) - len(finite)),
    }


def threshold_of(peaks: np.ndarray, order: int | None, margin: float) -> float | None:
    """The threshold from one residual's per-run maxima: the ``order``-th smallest (a run
    without a finite J_L counts as the smallest), or without an order ``margin`` x the
    largest; None when no run has a finite J_L."""
    finite = np.where(np.isfinite(peaks), peaks, -np.inf)
    if not np.isfinite(finite).any():
        return None
    if order is None:
        return margin * float(finite.max())
    value = float(np.sort(finite)[order - 1])
    return value if math.isfinite(value) else None
