"""The compiler as a chain of stages: load -> causality -> equations -> plant -> emit.

Each stage is a pure function of the previous stage's frozen value.
:func:`compile_model` runs the chain and records how long each stage took;
:func:`write_outputs` renders the result and writes it atomically.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bgc.bondgraph.causality import assign_causality
from bgc.bondgraph.diagnosis import Diagnosis, diagnose
from bgc.bondgraph.equations import state_equations
from bgc.bondgraph.errors import NoSolutionError
from bgc.bondgraph.loader import load_model
from bgc.bondgraph.model import Model
from bgc.bondgraph.plant import Plant, plant_form
from bgc.codegen.c_module import c_files
from bgc.codegen.ir import CertifiedGain, ResidualKernels, residual_kernels
from bgc.codegen.json_report import compiled_json
from bgc.codegen.markdown import compiled_markdown
from bgc.codegen.python_module import python_module
from bgc.synthesis.observer import Design
from bgc.synthesis.stage import ObserverResult, check_sections, observer_stage

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Compiled:
    """Everything ``bgc compile`` derives from one model."""

    model: Model
    plant: Plant
    diagnosis: Diagnosis | None = None
    timings: Mapping[str, float] = field(default_factory=dict)
    #: Why the fault-diagnosis stage has no solution (everything else is still derived).
    diagnosis_error: str | None = None
    #: The observer stage, for a model with an ``observer`` section.
    observer: ObserverResult | None = None

    @property
    def no_solution(self) -> tuple[str, ...]:
        """Why some stage has no solution (exit status 3); empty when all have one."""
        reasons = []
        if self.diagnosis_error:
            reasons.append(self.diagnosis_error)
        if self.observer is not None and self.observer.no_solution:
            reasons.append(self.observer.no_solution)
        return tuple(reasons)

    @property
    def equations(self):
        return self.plant.equations

    @property
    def warnings(self) -> tuple[str, ...]:
        diagnosis = (
            self.diagnosis.warnings
            if self.diagnosis
            else (
                f"no solution: {self.diagnosis_error}"
                if self.diagnosis_error
                else "no detectors: no ARRs",
            )
        )
        observer = self.observer.warnings if self.observer else ()
        return (
            *self.model.warnings,
            *self.plant.equations.warnings,
            *(f"ARRs: {w}" for w in diagnosis),
            *(f"observer: {w}" for w in observer),
        )


def _timed(
    stages: dict[str, float], name: str, progress: Progress | None, start: float, function, *args
):
    began = time.perf_counter()
    result = function(*args)
    stages[name] = time.perf_counter() - began
    if progress is not None:
        progress(name, time.perf_counter() - start)
    return result


def compile_model(
    path: str | Path,
    progress: Progress | None = None,
    upsilon: str = "per-output",
    gamma: float | None = None,
    observer: Mapping[str, object] | None = None,
) -> Compiled:
    """Run every stage of the compiler on a model file.

    Parameters
    ----------
    path : str or Path
        The model file.
    progress : callable, optional
        Called as ``progress(stage, seconds_since_start)`` after each stage.
    upsilon, gamma
        How the residual forms bound Psi (see :func:`bgc.bondgraph.residuals.upsilon`).
    observer : mapping, optional
        Observer settings overriding the model's ``observer`` section; the observer stage
        runs when the model has that section or when this is given.

    Returns
    -------
    Compiled

    Raises
    ------
    ModelError
        If the model is invalid (every problem listed).
    NoSolutionError
        If the model is valid but its equations cannot be derived.
    """
    start = time.perf_counter()
    stages: dict[str, float] = {}
    model = _timed(stages, "load", progress, start, load_model, path)
    causality = _timed(stages, "causality", progress, start, assign_causality, model)
    equations = _timed(stages, "equations", progress, start, state_equations, model, causality)
    plant = _timed(stages, "plant", progress, start, plant_form, equations)
    diagnosis_error = None
    try:
        diagnosis = _timed(
            stages,
            "arrs",
            progress,
            start,
            diagnose,
            model,
            upsilon,
            gamma,
            plant.region,
            plant.equations.outputs,
        )
    except NoSolutionError as exc:
        stages["arrs"] = time.perf_counter() - start - sum(stages.values())
        diagnosis, diagnosis_error = None, str(exc)
    result = None
    sections = model.sections
    if sections.observer is not None or observer is not None:
        result = _timed(stages, "observer", progress, start, observer_stage, plant, observer)
        if result.design is not None:
            stages["observer_solve"] = result.design.solve_seconds
            if result.design.least_norm:
                stages["observer_least_norm"] = result.design.least_norm_seconds
    elif any(x is not None for x in (sections.faults, sections.disturbances, sections.initial)):
        _timed(stages, "observer", progress, start, check_sections, plant)
    return Compiled(model, plant, diagnosis, stages, diagnosis_error, result)


#: The generated-code targets of ``bgc compile --target``.
TARGETS = ("all", "python", "c", "none")


def render(compiled: Compiled, target: str = "all") -> dict[str, str]:
    """The output files of a compiled model: file name -> text (deterministic).

    ``target`` selects the generated residual code: ``python`` adds
    ``<name>_residuals.py`` (numpy only), ``c`` adds ``<name>_residuals.h`` and ``.c``
    (C99), ``all`` both, ``none`` writes only the JSON and the report.
    """
    name = compiled.model.name
    files = {
        f"{name}.json": compiled_json(
            compiled.plant, compiled.diagnosis, compiled.diagnosis_error, compiled.observer
        ),
        f"{name}.md": compiled_markdown(
            compiled.plant, compiled.diagnosis, compiled.diagnosis_error, compiled.observer
        ),
    }
    if target in ("python", "c", "all"):
        ir = residual_kernels(compiled.plant, compiled.diagnosis, certified(compiled))
        if target in ("python", "all"):
            files[f"{name}_residuals.py"] = python_module(ir)
        if target in ("c", "all"):
            files.update(c_files(ir))
    return files


def _certified(compiled: Compiled) -> Design | None:
    """The observer design when it is certified, else None."""
    result = compiled.observer
    if result is None or result.design is None or not result.design.certified:
        return None
    return result.design


def certified_gain(compiled: Compiled) -> list[list[float]] | None:
    """The rows of the observer gain L when the design is certified, else None."""
    design = _certified(compiled)
    if design is None:
        return None
    assert design.L is not None
    return design.L.tolist()


def certified_lyapunov(compiled: Compiled) -> tuple[list[list[float]], float] | None:
    """The certified observer's Lyapunov matrix P (rows) and its decay rate beta, or None:
    the generated detectors test a gain at their sample step against them."""
    design = _certified(compiled)
    P = None if design is None else design.variables.get("P")
    if design is None or P is None:
        return None
    return np.asarray(P, dtype=float).tolist(), float(design.settings.beta)


def gain_parameters(compiled: Compiled) -> dict[str, float] | None:
    """The parameters (with values) that A and C, hence a certified gain, depend on."""
    if _certified(compiled) is None:
        return None
    plant = compiled.plant
    used = set().union(
        *(e.free_symbols for e in (*plant.A.entries.values(), *plant.C.entries.values())), set()
    )
    return {
        p.name: p.value for p in compiled.model.parameters if compiled.model.symbols[p.name] in used
    }


def certified(compiled: Compiled) -> CertifiedGain | None:
    """The certified observer gain with its parameters and certificate, or None."""
    gain, parameters = certified_gain(compiled), gain_parameters(compiled)
    if gain is None or parameters is None:
        return None
    lyapunov = certified_lyapunov(compiled)
    return CertifiedGain(
        L=tuple(map(tuple, gain)),
        parameters=parameters,
        P=None if lyapunov is None else tuple(map(tuple, lyapunov[0])),
        beta=None if lyapunov is None else lyapunov[1],
    )


def generated_python(compiled: Compiled, ir: ResidualKernels | None = None) -> str:
    """The text of ``<name>_residuals.py``, with the observer gain when one is certified."""
    ir = ir or residual_kernels(compiled.plant, compiled.diagnosis, certified(compiled))
    return python_module(ir)


def write_outputs(files: Mapping[str, str], outdir: Path) -> None:
    """Write files into ``outdir`` through a temporary folder, then move them in place.

    Nothing is written unless every file could be rendered. A new ``outdir``
    appears whole at once; in an existing one each file is replaced whole (other
    files there are left alone).
    """
    outdir.parent.mkdir(parents=True, exist_ok=True)
    if outdir.exists() and not outdir.is_dir():
        raise NotADirectoryError(20, "exists and is not a folder", str(outdir))
    staging = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
    try:
        for name, text in files.items():
            (staging / name).write_text(text, encoding="utf-8")
        if not outdir.exists():
            staging.rename(outdir)  # the whole folder appears at once
            return
        for name in files:
            os.replace(staging / name, outdir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
