"""The fault-diagnosis stage: ARRs, residual forms, EARRs, IEARRs and the ARR-FSM."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import sympy

from .arr import ARRSet, derive_arrs
from .fsm import FaultSignature, fault_signature
from .model import Model
from .region import Region
from .residuals import (
    EARR,
    IEARR,
    NotLipschitzError,
    ResidualForm,
    Upsilon,
    earr,
    iearr,
    m3n,
    residual_form,
    upsilon,
)
from .thresholds import AdaptiveThreshold, adaptive_thresholds


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """Everything derived for fault detection; forms are None when Psi is not Lipschitz."""

    arrs: ARRSet
    form: ResidualForm
    fsm: FaultSignature
    upsilon: Upsilon | None
    earr: EARR | None
    iearr: IEARR | None
    warnings: tuple[str, ...]
    #: the ARRs' adaptive thresholds (:mod:`bgc.bondgraph.thresholds`), one per ARR
    thresholds: tuple[AdaptiveThreshold, ...] = ()

    @property
    def m3n(self):
        return None if self.upsilon is None else m3n(self.form, self.upsilon)


def diagnose(
    model: Model,
    upsilon_mode: str = "per-output",
    gamma: float | None = None,
    region: Region | None = None,
    outputs: Mapping[str, sympy.Expr] | None = None,
) -> Diagnosis | None:
    """Derive the diagnosis of a model, or None (with nothing to report) if it has no detectors.

    Parameters
    ----------
    model : Model
    upsilon_mode : {"per-output", "uniform", "gamma"}
        How Upsilon is chosen (see :class:`~bgc.bondgraph.residuals.Upsilon`).
    gamma : float, optional
        The value for mode ``"gamma"``.
    region : Region, optional
        The operating region (the plant's, :attr:`bgc.bondgraph.plant.Plant.region`):
        Upsilon then bounds Psi's Jacobian over the outputs and inputs of the region only.
    outputs : mapping of str to sympy.Expr, optional
        The outputs as expressions of the states and inputs (the plant's), needed with
        ``region``.

    Raises
    ------
    ValueError
        For an unknown Upsilon mode or a missing gamma.
    NoSolutionError
        If an algebraic loop of the inverted causality cannot be solved.
    """
    if not model.detectors:
        return None
    arrs = derive_arrs(model)
    form = residual_form(arrs)
    thresholds = adaptive_thresholds(model, arrs.arrs, [y.func.__name__ for y in arrs.outputs])
    warnings = list(arrs.warnings)
    warnings += [
        f"the ARR of '{a.detector}' has no adaptive threshold: {a.reason}"
        for a in thresholds
        if a.method == "none"
    ]
    for detector, problem in form.not_of_form.items():
        warnings.append(f"the ARR of '{detector}' is not of the form (8): {problem}")
    try:
        weights = upsilon(
            form,
            model.parameter_values,
            upsilon_mode,
            gamma,
            _enclosure(region, outputs or {}, model),
        )
    except NotLipschitzError as exc:
        warnings.append(f"no linear EARR or IEARR: {exc}")
        return Diagnosis(
            arrs, form, fault_signature(arrs), None, None, None, tuple(warnings), thresholds
        )
    errors = earr(form, weights)
    return Diagnosis(
        arrs,
        form,
        fault_signature(arrs),
        weights,
        errors,
        iearr(form, weights, errors),
        tuple(warnings),
        thresholds,
    )


def _enclosure(region: Region | None, outputs: Mapping[str, sympy.Expr], model: Model):
    """The region's enclosure over the residual forms' symbols: each output as the affine
    expression of the states it is (parameters at their values)."""
    if region is None:
        return None
    numbers = {p: sympy.Float(v) for p, v in model.parameter_values.items()}
    forms = {
        sympy.Symbol(name, real=True): sympy.expand(sympy.sympify(e).xreplace(numbers))
        for name, e in outputs.items()
    }
    return region.enclosure(forms)
