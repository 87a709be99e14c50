"""A model's scenarios end to end: simulate, add noise, detect, set thresholds, evaluate.

:func:`study` runs the chain for the scenarios asked for (and the fault-free scenarios their
thresholds come from). Each threshold is ``detection.margin`` times the largest J_L of its
residual over the reference runs: the fault-free scenarios with noise for a scenario with
noise, those without for one without (all fault-free scenarios when there is none of the
same kind), as the paper sets Table 2 from its fault-free run; or the thresholds of a
calibration file (``bgc calibrate``).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from bgc.bondgraph.errors import BgcError
from bgc.bondgraph.scenarios import Scenario
from bgc.codegen import load_c
from bgc.codegen.c_loader import CResiduals, compiler
from bgc.pipeline import Compiled, generated_module, render

from .detect import (
    FAMILIES,
    FIXED_THRESHOLDS,
    Detected,
    Settings,
    evaluate,
    family_name,
    residuals,
    settings_of,
    sup,
)
from .plant import METHOD, RTOL, PlantRun, add_noise, simulate_plant
from .signals import Bound, bind

Progress = Callable[[str, int, int], None]
#: The detector engines: ``auto`` is ``c`` when a C compiler is found, else ``python``.
ENGINES = ("auto", "python", "c")


@dataclass(frozen=True, eq=False)
class Result:
    """One scenario's run: the plant, the measured outputs (with noise), the noise's
    standard deviations, what the detectors gave and the evaluation against thresholds."""

    scenario: Scenario
    bound: Bound
    plant: PlantRun
    y: np.ndarray
    noise_std: np.ndarray
    detected: Detected
    thresholds: Mapping[str, Mapping[str, float]]
    threshold_source: str
    evaluation: Mapping[str, Mapping[str, dict[str, Any]]]


@dataclass(frozen=True, eq=False)
class Study:
    """The results of the scenarios run, in the model's order, and the module's facts."""

    model: str
    digest: str
    settings: Mapping[str, Settings]
    results: tuple[Result, ...]
    requested: tuple[str, ...]
    margin: float
    integrator: Mapping[str, Any]
    #: The model's inputs and outputs (the columns of ``u_signal`` and ``y``).
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    #: The streaming detector's engine: ``python`` (the generated module's) or ``c`` (the
    #: generated C, one call per run).
    engine: str = "python"


def resolve_engine(engine: str = "auto") -> str:
    """The streaming detector's engine: ``c`` or ``python`` (``auto``: ``c`` when a C
    compiler is found).

    Raises
    ------
    BgcError
        An unknown engine, or ``c`` without a C compiler.
    """
    if engine not in ENGINES:
        raise BgcError(f"unknown detector engine {engine!r}; expected one of {', '.join(ENGINES)}")
    if engine == "c" and not compiler():
        raise BgcError("the detector engine c needs a C compiler: none found (set CC)")
    return "c" if engine == "c" or (engine == "auto" and compiler()) else "python"


def _cache_dir() -> Path:
    """Where the generated C of :func:`generated_c` is kept between runs: ``$BGC_CACHE_DIR``,
    else ``$XDG_CACHE_HOME/bgc``, else ``~/.cache/bgc``."""
    given = os.environ.get("BGC_CACHE_DIR")
    if given:
        return Path(given)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bgc"


def generated_c(compiled: Compiled) -> CResiduals:
    """The model's generated C (``<name>_residuals.h`` and ``.c``), compiled and bound.

    The sources go to a folder of the cache (:func:`_cache_dir`) named by their digest, so
    that :func:`bgc.codegen.load_c` compiles them once and later runs reuse the library; a
    temporary folder when the cache cannot be written.

    Raises
    ------
    CompileError
        The generated C does not compile.
    """
    return load_c_sources(compiled.model.name, c_sources(compiled))


def c_sources(compiled: Compiled) -> dict[str, bytes]:
    """The model's generated C sources: file name -> bytes."""
    return {
        file: text.encode("utf-8")
        for file, text in render(compiled, "c").items()
        if file.endswith(("_residuals.c", "_residuals.h"))
    }


def load_c_sources(name: str, files: Mapping[str, bytes]) -> CResiduals:
    """:func:`generated_c` from the sources (what a worker process is sent)."""
    digest = hashlib.sha256(b"".join(files[f] for f in sorted(files))).hexdigest()[:16]
    folder = _cache_dir() / "c" / f"{name}_{digest}"
    try:
        _write_once(folder, files)
        return load_c(folder, name)
    except OSError:
        with tempfile.TemporaryDirectory() as scratch:
            _write_once(Path(scratch), files)
            return load_c(scratch, name)  # the library stays loaded


def _write_once(folder: Path, files: Mapping[str, bytes]) -> None:
    """Write the files into ``folder`` unless they are there (each through a temporary file
    and a rename, so that a concurrent run reads a whole file)."""
    folder.mkdir(parents=True, exist_ok=True)
    for file, data in files.items():
        target = folder / file
        if target.exists() and target.read_bytes() == data:
            continue
        with tempfile.NamedTemporaryFile(dir=folder, delete=False) as handle:
            handle.write(data)
        os.replace(handle.name, target)


def _fault_end(scenario: Scenario) -> float | None:
    """When a scenario's faults stop acting: the last pulse's end when every fault is a
    pulse, else None (they last to the end of the run)."""
    if scenario.faults and all(f.profile == "pulse" for f in scenario.faults):
        return max(f.start + (f.width or 0.0) for f in scenario.faults)
    return None


def _references(scenario: Scenario, fault_free: Sequence[Scenario]) -> tuple[Scenario, ...]:
    same = tuple(s for s in fault_free if bool(s.noise) == bool(scenario.noise))
    return same or tuple(fault_free)


def study(
    compiled: Compiled,
    names: Sequence[str] = (),
    *,
    form: str = "linear",
    calibration: Path | None = None,
    rtol: float = RTOL,
    atol: float | None = None,
    method: str = METHOD,
    progress: Progress | None = None,
    engine: str = "auto",
) -> Study:
    """Run the scenarios ``names`` (all the model's when empty); the streaming detector of
    the ``engine`` (:data:`ENGINES`, see :func:`resolve_engine`).

    Raises
    ------
    BgcError
        An unknown scenario name, a model without scenarios, or the engine ``c`` without a
        C compiler.
    ModelError
        A scenario that does not fit the plant.
    NoSolutionError
        The plant's integration failed.
    """
    scenarios = compiled.model.sections.scenarios
    if not scenarios:
        raise BgcError(f"{compiled.model.name}: the model has no scenarios section")
    by_name = {s.name: s for s in scenarios}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise BgcError(
            f"no scenario named {', '.join(unknown)}; the model has {', '.join(by_name)}"
        )
    requested = tuple(names) or tuple(by_name)
    fault_free = [s for s in scenarios if s.fault_free]
    needed = set(requested)
    if calibration is None:
        for name in requested:
            needed |= {s.name for s in _references(by_name[name], fault_free)}
    order = [s for s in scenarios if s.name in needed]
    module = generated_module(compiled)
    record = _calibration(module, calibration) if calibration is not None else None
    bound = {s.name: bind(s, compiled) for s in order}  # every binding problem first
    chosen = resolve_engine(engine)
    streams = bool(module.ROWS) and module.OBSERVER_GAIN is not None
    c = generated_c(compiled) if chosen == "c" and streams else None
    runs: dict[str, tuple[PlantRun, np.ndarray, np.ndarray, Detected, Settings]] = {}
    for index, scenario in enumerate(order):
        if progress is not None:
            progress(scenario.name, index, len(order))
        b = bound[scenario.name]
        plant = simulate_plant(module, b, rtol, atol, method)
        std = _noise_std(module, b, plant, compiled, rtol, atol, method)
        y = add_noise(plant.y, std, scenario.seed)
        settings = settings_of(module, scenario.dt, form, tuple(b.x_hat0))
        detected = residuals(module, plant.t, y, plant.u, plant.u_signal, settings, c)
        runs[scenario.name] = (plant, y, std, detected, settings)
    if progress is not None:
        progress("", len(order), len(order))
    margin = float(module.DETECTION["margin"])
    results = []
    for scenario in order:
        plant, y, std, detected, settings = runs[scenario.name]
        if record is not None:
            form = record.get("form", "linear")  # the calibrated form's EARRs and IEARRs
            thresholds = {
                k if k == "arrs" else family_name(k, form): dict(v)
                for k, v in record["thresholds"].items()
            }
            source = "calibration file"
        else:
            references = _references(scenario, fault_free)
            thresholds = _thresholds([runs[r.name][3] for r in references], margin)
            source = f"{margin:g} x sup J_L over " + ", ".join(r.name for r in references)
        for name, value in FIXED_THRESHOLDS.items():  # whatever else gives the thresholds
            if name in detected.families:
                thresholds[name] = dict.fromkeys(detected.families[name].rows, value)
        evaluation = {
            name: evaluate(
                family, thresholds.get(name, {}), plant.t, scenario.onset, _fault_end(scenario)
            )
            for name, family in detected.families.items()
        }
        results.append(
            Result(
                scenario,
                bound[scenario.name],
                plant,
                y,
                std,
                detected,
                thresholds,
                source,
                evaluation,
            )
        )
    return Study(
        compiled.model.name,
        str(module.DIGEST),
        {name: run[4] for name, run in runs.items()},
        tuple(results),
        requested,
        margin,
        {"method": method, "rtol": rtol, "atol": "per state" if atol is None else atol},
        tuple(module.SIGNAL_INPUTS),
        tuple(module.OUTPUTS),
        chosen,
    )


def _calibration(module: ModuleType, path: Path) -> dict[str, Any]:
    """A ``bgc calibrate`` file, read by the generated module (which refuses one of another
    format or digest)."""
    try:
        return module.load_calibration(path)
    except OSError as exc:
        raise BgcError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:  # not JSON, another format or another model's digest
        raise BgcError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from None


def _thresholds(references: Sequence[Detected], margin: float) -> dict[str, dict[str, float]]:
    """margin x the largest J_L of each residual over the reference runs."""
    thresholds: dict[str, dict[str, float]] = {}
    for family in FAMILIES:
        present = [d.families[family] for d in references if family in d.families]
        if not present:
            continue
        if family in FIXED_THRESHOLDS:
            continue
        largest = np.nanmax(np.vstack([sup(f.J) for f in present]), axis=0)
        thresholds[family] = {
            row: margin * float(v)
            for row, v in zip(present[0].rows, largest, strict=True)
            if np.isfinite(v)
        }
    return thresholds


def _noise_std(module, b: Bound, plant: PlantRun, compiled, rtol, atol, method) -> np.ndarray:
    """Each output's noise standard deviation: absolute, or relative to the peak-to-peak
    range of the output over the same scenario without faults (and without noise)."""
    outputs = list(module.OUTPUTS)
    std = np.zeros(len(outputs))
    if not b.scenario.noise:
        return std
    clean = plant
    if any(n.relative is not None for n in b.scenario.noise) and b.scenario.faults:
        healthy = bind(replace(b.scenario, faults=()), compiled)
        clean = simulate_plant(module, healthy, rtol, atol, method)
    span = np.ptp(clean.y, axis=0)
    for noise in b.scenario.noise:
        j = outputs.index(noise.output)
        std[j] = noise.std if noise.std is not None else (noise.relative or 0.0) * span[j]
    return std
