"""The compiler as a chain of stages: load -> causality -> equations -> plant -> arrs ->
observer -> ir, then render and write.

Each stage is a pure function of the frozen values of the stages it needs (:data:`CHAIN`
names them). :func:`run` runs the chain up to a stage, timing each stage, and returns a
frozen :class:`Compiled` holding every value so far; given a :class:`Compiled` instead of a
path it goes on from there, running only the stages that are still missing. Every command
of the command line, the calibration and the tests run the chain through :func:`run` or
:func:`run_text`; :func:`render` turns a run into file texts and :func:`write_outputs`
writes them atomically.

Examples
--------
>>> from bgc.pipeline import run_text
>>> text = '''
... bgc: 1
... name: rc
... parameters: {R: 2.0, C: 0.5}
... elements:
...   src: {type: Sf, flow: "sin(t)"}
...   j: {type: "0"}
...   r: {type: R, resistance: R}
...   c: {type: C, capacitance: C}
...   y: {type: De, measures: effort}
... bonds: [src -> j, j -> r, j -> c, j -> y]
... '''
>>> compiled = run_text(text, "rc.yaml", until="plant")
>>> list(compiled.timings)
['load', 'causality', 'equations', 'plant']
>>> compiled.plant.states
(q_c,)
>>> list(run(compiled, until="arrs").timings)  # goes on: only the missing stage runs
['load', 'causality', 'equations', 'plant', 'arrs']
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from bgc.bondgraph.causality import CausalAssignment, assign_causality
from bgc.bondgraph.diagnosis import Diagnosis, diagnose
from bgc.bondgraph.equations import Equations, state_equations
from bgc.bondgraph.errors import NoSolutionError
from bgc.bondgraph.loader import load_model, load_model_text
from bgc.bondgraph.model import Model
from bgc.bondgraph.plant import Plant, plant_form

if TYPE_CHECKING:  # the observer and code generation are imported when their stage runs
    from bgc.codegen.ir import CertifiedGain, ResidualKernels
    from bgc.synthesis.stage import ObserverResult

Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class Options:
    """What the stages are asked to do, beyond the model itself.

    Parameters
    ----------
    upsilon, gamma
        How the residual forms bound Psi (see :func:`bgc.bondgraph.residuals.upsilon`).
    observer : mapping, optional
        Observer settings overriding the model's ``observer`` section; the observer is
        designed when the model has that section or when this is given.
    design : bool
        False to bind and check the design sections without solving the LMI (what
        ``bgc check`` does).
    """

    upsilon: str = "per-output"
    gamma: float | None = None
    observer: Mapping[str, object] | None = None
    design: bool = True


@dataclass(frozen=True)
class Compiled:
    """The values of the stages run so far on one model, and how long each stage took.

    ``source`` is the model file (or the file name given with the text), ``options`` what
    the stages are asked to do; ``values`` maps each stage that has run to its value. The
    properties read them and say which stage is missing when one has not run.
    """

    source: Path
    text: str | None = None
    options: Options = Options()
    values: Mapping[str, Any] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def of_model(cls, model: Model) -> Compiled:
        """A run whose ``load`` stage has given ``model`` (a model built or changed in
        code), for :func:`run` to go on from."""
        return cls(Path(model.file), values={"load": model})

    def has(self, stage: str) -> bool:
        """Whether ``stage`` has run."""
        return stage in self.values

    def _value(self, stage: str) -> Any:
        if stage not in self.values:
            raise LookupError(f"the stage {stage!r} has not run: run(..., until={stage!r})")
        return self.values[stage]

    @property
    def model(self) -> Model:
        return self._value("load")

    @property
    def causality(self) -> CausalAssignment:
        return self._value("causality")

    @property
    def equations(self) -> Equations:
        return self._value("equations")

    @property
    def plant(self) -> Plant:
        return self._value("plant")

    @property
    def diagnosis(self) -> Diagnosis | None:
        """The fault diagnosis; None without detectors or when it has no solution."""
        return self._value("arrs")[0]

    @property
    def diagnosis_error(self) -> str | None:
        """Why the fault-diagnosis stage has no solution (everything else is still derived)."""
        return self._value("arrs")[1]

    @property
    def observer(self) -> ObserverResult | None:
        """The observer stage, for a model with an ``observer`` section (else None)."""
        return self._value("observer")

    @property
    def kernels(self) -> ResidualKernels:
        """The code-generation IR of the generated residual modules."""
        return self._value("ir")

    @property
    def no_solution(self) -> tuple[str, ...]:
        """Why some stage has no solution (exit status 3); empty when all have one."""
        observer = self.observer.no_solution if self.observer is not None else None
        return tuple(reason for reason in (self.diagnosis_error, observer) if reason)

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


@dataclass(frozen=True)
class Stage:
    """One stage of the chain: its name, the stages whose values it reads, and the pure
    function from those values (and the run's options) to its own value.

    ``details`` gives the timings of parts of the stage that the value records (the LMI
    solve of the observer), entered after the stage's own. A stage that ``applies`` to
    nothing in the model has the value None, and no time.
    """

    name: str
    needs: tuple[str, ...]
    apply: Callable[[Compiled], Any]
    details: Callable[[Any], Mapping[str, float]] = lambda value: {}
    applies: Callable[[Compiled], bool] = lambda compiled: True


def _load(compiled: Compiled) -> Model:
    if compiled.text is not None:
        return load_model_text(compiled.text, str(compiled.source))
    return load_model(compiled.source)


def _arrs(compiled: Compiled) -> tuple[Diagnosis | None, str | None]:
    plant, options = compiled.plant, compiled.options
    try:
        args = (options.upsilon, options.gamma, plant.region, plant.equations.outputs)
        return diagnose(compiled.model, *args), None
    except NoSolutionError as exc:
        return None, str(exc)


def has_design_sections(model: Model) -> bool:
    """Whether the model has a section the observer design reads (``faults``,
    ``disturbances``, ``initial`` or ``observer``)."""
    return any(
        getattr(model.sections, k) is not None
        for k in ("faults", "disturbances", "initial", "observer")
    )


def _designs(compiled: Compiled) -> bool:
    """Whether the observer stage designs an observer (else it only checks the sections)."""
    options = compiled.options
    return options.design and (
        compiled.model.sections.observer is not None or options.observer is not None
    )


def _observer(compiled: Compiled) -> ObserverResult | None:
    from bgc.synthesis.stage import check_sections, observer_stage

    if _designs(compiled):
        return observer_stage(compiled.plant, compiled.options.observer)
    check_sections(compiled.plant)
    return None


def _observer_details(result: ObserverResult | None) -> dict[str, float]:
    if result is None or result.design is None:
        return {}
    details = {"observer_solve": result.design.solve_seconds}
    if result.design.least_norm:
        details["observer_least_norm"] = result.design.least_norm_seconds
    return details


def _ir(compiled: Compiled) -> ResidualKernels:
    from bgc.codegen.ir import residual_kernels

    return residual_kernels(compiled.plant, compiled.diagnosis, certified(compiled))


#: The stages in the order they run; a stage needs only stages before it.
CHAIN: tuple[Stage, ...] = (
    Stage("load", (), _load),
    Stage("causality", ("load",), lambda c: assign_causality(c.model)),
    Stage("equations", ("load", "causality"), lambda c: state_equations(c.model, c.causality)),
    Stage("plant", ("equations",), lambda c: plant_form(c.equations)),
    Stage("arrs", ("load", "plant"), _arrs),
    Stage(
        "observer",
        ("plant",),
        _observer,
        _observer_details,
        lambda c: _designs(c) or has_design_sections(c.model),
    ),
    # the observer gives the certified gain that the generated code carries
    Stage("ir", ("plant", "arrs", "observer"), _ir),
)
STAGES: Mapping[str, Stage] = {stage.name: stage for stage in CHAIN}
#: What ``bgc compile`` derives before rendering (and ``"ir"`` for generated code).
COMPILE = ("arrs", "observer")


def _wanted(until: Iterable[str]) -> set[str]:
    wanted: set[str] = set()
    pending = list(until)
    while pending:
        name = pending.pop()
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}; the stages are {', '.join(STAGES)}")
        if name not in wanted:
            wanted.add(name)
            pending.extend(STAGES[name].needs)
    return wanted


def run(
    source: str | Path | Compiled,
    until: str | Iterable[str] = COMPILE,
    *,
    progress: Progress | None = None,
    **options: Any,
) -> Compiled:
    """Run the chain on a model file up to the stage(s) ``until`` and what they need.

    Parameters
    ----------
    source : str, Path or Compiled
        The model file, or a run to go on from (its stages are not run again, and its
        options hold unless given here).
    until : str or iterable of str
        The stage(s) wanted (see :data:`CHAIN`); the stages they need run first, in the
        order of the chain, and no others. The default is what ``bgc compile`` derives.
    progress : callable, optional
        Called as ``progress(stage, seconds_since_start)`` after each stage.
    **options
        The fields of :class:`Options`: ``upsilon``, ``gamma``, ``observer``, ``design``.

    Returns
    -------
    Compiled
        The values of every stage run so far; ``timings`` has their seconds, in order.

    Raises
    ------
    ModelError
        If the model is invalid (every problem listed), or the design sections do not fit
        the plant.
    NoSolutionError
        If the model is valid but its equations cannot be derived. (When only the fault
        diagnosis or the observer has no solution, the run completes and says so in
        :attr:`Compiled.no_solution`.)
    ValueError
        For an unknown stage in ``until``.

    Examples
    --------
    >>> run("models/series_rlc.yaml", until="nope")
    Traceback (most recent call last):
    ...
    ValueError: unknown stage 'nope'; the stages are load, causality, equations, plant, ...
    """
    compiled = source if isinstance(source, Compiled) else Compiled(Path(source))
    if options:
        compiled = replace(compiled, options=replace(compiled.options, **options))
    wanted = _wanted((until,) if isinstance(until, str) else until)
    start = time.perf_counter()
    for stage in CHAIN:
        if stage.name not in wanted or compiled.has(stage.name):
            continue
        if not stage.applies(compiled):
            compiled = replace(compiled, values={**compiled.values, stage.name: None})
            continue
        began = time.perf_counter()
        value = stage.apply(compiled)
        timings = {
            **compiled.timings,
            stage.name: time.perf_counter() - began,
            **stage.details(value),
        }
        compiled = replace(compiled, values={**compiled.values, stage.name: value}, timings=timings)
        if progress is not None:
            progress(stage.name, time.perf_counter() - start)
    return compiled


def run_text(
    text: str,
    filename: str = "<string>",
    until: str | Iterable[str] = COMPILE,
    **options: Any,
) -> Compiled:
    """:func:`run` on a model given as YAML text; ``filename`` names it in messages."""
    return run(Compiled(Path(filename), text), until, **options)


def render(compiled: Compiled, target: str = "all") -> dict[str, str]:
    """The output files of a compiled model: file name -> text (deterministic).

    ``target`` selects the generated residual code: ``python`` adds
    ``<name>_residuals.py`` (numpy only), ``c`` adds ``<name>_residuals.h`` and ``.c``
    (C99), ``all`` both, ``none`` writes only the JSON and the report.
    """
    from bgc.codegen.c_module import c_files
    from bgc.codegen.json_report import compiled_json
    from bgc.codegen.markdown import compiled_markdown
    from bgc.codegen.python_module import python_module

    name = compiled.model.name
    parts = (compiled.plant, compiled.diagnosis, compiled.diagnosis_error, compiled.observer)
    files = {f"{name}.json": compiled_json(*parts), f"{name}.md": compiled_markdown(*parts)}
    if target in ("python", "c", "all"):
        ir = run(compiled, "ir").kernels
        if target in ("python", "all"):
            files[f"{name}_residuals.py"] = python_module(ir)
        if target in ("c", "all"):
            files.update(c_files(ir))
    return files


def certified(compiled: Compiled) -> CertifiedGain | None:
    """The certified observer gain with the parameters (with values) that A and C, hence the
    gain, depend on, and its Lyapunov certificate (P and the decay rate beta, which the
    generated detectors test a gain at their sample step against); None when uncertified."""
    from bgc.codegen.ir import CertifiedGain

    design = compiled.observer.design if compiled.observer is not None else None
    if design is None or not design.certified:
        return None
    assert design.L is not None
    plant, model = compiled.plant, compiled.model
    used = set().union(
        *(e.free_symbols for e in (*plant.A.entries.values(), *plant.C.entries.values())), set()
    )
    P = design.variables.get("P")
    return CertifiedGain(
        L=tuple(map(tuple, design.L.tolist())),
        parameters={p.name: p.value for p in model.parameters if model.symbols[p.name] in used},
        P=None if P is None else tuple(map(tuple, np.asarray(P, dtype=float).tolist())),
        beta=None if P is None else float(design.settings.beta),
    )


def generated_python(compiled: Compiled) -> str:
    """The text of ``<name>_residuals.py``, with the observer gain when one is certified
    (the chain runs on to the ``ir`` stage when it has not run)."""
    from bgc.codegen.python_module import python_module

    return python_module(run(compiled, "ir").kernels)


def generated_module(compiled: Compiled) -> ModuleType:
    """The model's generated numpy module (the code a user deploys), written to a temporary
    folder and imported by path."""
    from bgc.codegen import load_python

    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / f"{compiled.model.name}_residuals.py"
        path.write_text(generated_python(compiled), encoding="utf-8")
        return load_python(scratch, compiled.model.name)


def write_outputs(files: Mapping[str, str | bytes], outdir: Path) -> None:
    """Write files (text, or bytes for binary files) into ``outdir`` through a temporary
    folder, then move them in place.

    Nothing is written unless every file could be rendered. A new ``outdir``
    appears whole at once; in an existing one each file is replaced whole (other
    files there are left alone).
    """
    outdir.parent.mkdir(parents=True, exist_ok=True)
    if outdir.exists() and not outdir.is_dir():
        raise NotADirectoryError(20, "exists and is not a folder", str(outdir))
    staging = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
    try:
        for name, content in files.items():
            if isinstance(content, bytes):
                (staging / name).write_bytes(content)
            else:
                (staging / name).write_text(content, encoding="utf-8")
        if not outdir.exists():
            staging.rename(outdir)  # the whole folder appears at once
            return
        for name in files:
            os.replace(staging / name, outdir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
