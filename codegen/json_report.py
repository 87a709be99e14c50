"""The ``<name>.json`` output (format ``bgc-compiled/1``), documented in docs/json-format.md.

Expressions are written with sympy's string printer; they parse back with
``sympy.sympify(text, locals=symbols)`` where ``symbols`` maps every name listed
under ``"symbols"`` to a ``sympy.Symbol`` (see :func:`parse_back`). Matrices are
sparse: only nonzero entries, each with its expression and numeric value.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import sympy

import bgc
from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.elements import Family
from bgc.bondgraph.plant import Plant, SparseMatrix, slot_units
from bgc.codegen.diagnosis_report import diagnosis_document
from bgc.codegen.observer_report import observer_document
from bgc.codegen.text import expression_text, numeric
from bgc.synthesis.stage import ObserverResult

FORMAT = "bgc-compiled/1"


def _matrix(matrix: SparseMatrix, values: Mapping[sympy.Symbol, float]) -> dict[str, Any]:
    return {
        "shape": list(matrix.shape),
        "entries": [
            {"row": i, "col": j, "expr": expression_text(e), "value": numeric(e, values)}
            for (i, j), e in sorted(matrix.entries.items())
        ],
    }


def _symbols(plant: Plant) -> dict[str, str]:
    equations = plant.equations
    model = equations.model
    kinds: dict[str, str] = {}
    for p in model.parameters:
        kinds[p.name] = "parameter"
    for u in model.inputs:
        kinds[u] = "input"
    for d in equations.input_derivatives:
        kinds[d.symbol.name] = "input_derivative"
    for s in equations.states:
        kinds[s.name] = "state"
    for d in model.detectors:
        signal = d.attrs.get("signal")
        if isinstance(signal, str) and signal not in kinds:
            kinds[signal] = "signal"
    kinds["t"] = "time"
    return kinds


def parse_back(text: str, symbols: Mapping[str, str]) -> sympy.Expr:
    """Parse an expression string of the JSON output (the documented way).

    Examples
    --------
    >>> parse_back("K*q_C_s + I", {"K": "parameter", "q_C_s": "state", "I": "parameter"})
    I + K*q_C_s
    """
    names = {name: sympy.Symbol(name, real=True) for name in symbols}
    return sympy.sympify(text, locals=names)


def _bond_variable(variable: sympy.Symbol) -> str:
    """``e[3]`` -> ``"effort of bond 3"`` (internal names stay inside bgc)."""
    kind = {"e": "effort", "f": "flow"}.get(variable.name[:1], variable.name)
    return f"{kind} of bond {variable.name[2:-1]}" if variable.name[1:2] == "[" else kind


def compiled_document(
    plant: Plant,
    diagnosis: Diagnosis | None = None,
    diagnosis_error: str | None = None,
    observer: ObserverResult | None = None,
) -> dict[str, Any]:
    """The JSON document as plain data (with the diagnosis sections when given).

    ``diagnosis_error`` says why there is no diagnosis when the model has detectors;
    ``observer`` adds the ``observer`` record.
    """
    equations = plant.equations
    model = equations.model
    causality = equations.causality
    values = model.parameter_values
    text = expression_text
    bonds = []
    for bond in model.bonds:
        kind = "power" if bond.power else "signal"
        bonds.append({"bond": bond.index, "from": bond.tail, "to": bond.head, "kind": kind})
        if bond.power:
            effort_to = causality.effort_to[bond.index]
            bonds[-1].update(
                effort_to=effort_to,
                flow_to=bond.other(effort_to),
                stroke="head" if effort_to == bond.head else "tail",
                set_by=causality.origin[bond.index],
                effort=text(equations.efforts[bond.index]),
                flow=text(equations.flows[bond.index]),
            )
    elements = {}
    for element in model.elements:
        entry: dict[str, Any] = {"type": element.type.name}
        if element.family is Family.STORAGE:
            entry["causality"] = causality.storage[element.id]
        elif element.family is Family.RESISTOR:
            entry["causality"] = causality.resistors[element.id]
            entry["arbitrary"] = element.id in causality.arbitrary_resistors
        if element.family is Family.SOURCE:
            entry["known"] = bool(element.attrs.get("known", True))
        if "faultable" in element.type.fields:
            entry["faultable"] = bool(element.attrs.get("faultable", True))
        if element.family is Family.DETECTOR:
            (bond,) = model.bonds_of[element.id]
            entry.update(measures=element.attrs["measures"], junction=bond.other(element.id))
            if element.attrs.get("signal"):
                entry["signal"] = element.attrs["signal"]
        elements[element.id] = entry
    lipschitz = plant.lipschitz
    nonlinearity = plant.nonlinearity
    state_names = [s.name for s in plant.states]
    return {
        "format": FORMAT,
        "bgc_version": bgc.__version__,
        "name": model.name,
        "description": model.description,
        "parameters": {p.name: p.value for p in model.parameters},
        "units": {p.name: p.unit for p in model.parameters if p.unit},
        "slot_units": slot_units(plant),
        "inputs": list(model.inputs),
        "input_derivatives": [
            {"name": d.symbol.name, "input": d.input, "order": d.order}
            for d in equations.input_derivatives
        ],
        "outputs": list(plant.outputs),
        "signals": {name: text(e) for name, e in equations.signals.items()},
        "states": state_names,
        "state_info": [
            {"name": s.name, "kind": s.kind, "element": s.element, "description": s.physical}
            for s in equations.states
        ],
        "state_equations": {s.name: text(equations.rates[s]) for s in plant.states},
        "output_equations": {y: text(e) for y, e in equations.outputs.items()},
        "elements": elements,
        "causality": bonds,
        "dependent_storage": {element: text(e) for element, e in equations.dependent.items()},
        "offsets": [
            {
                "kind": "signal",
                "signal": o.signal,
                "detector": o.detector,
                "combination": text(o.combination),
                "parameter": o.parameter,
                "value": o.value,
            }
            for o in equations.offsets
        ]
        + [
            {
                "kind": "storage",
                "element": o.element,
                "state": o.state,
                "combination": text(o.combination),
                "parameter": o.parameter,
                "value": o.value,
                "exact": o.exact,
            }
            for o in (diagnosis.arrs.offsets if diagnosis else ())
        ],
        "algebraic_loops": [
            {
                "elements": list(loop.elements),
                "variables": [_bond_variable(v) for v in loop.variables],
            }
            for loop in equations.loops
        ],
        "plant": {
            "states": state_names,
            "inputs": [u.name for u in plant.inputs],
            "outputs": list(plant.outputs),
            "A": _matrix(plant.A, values),
            "B": _matrix(plant.B, values),
            "C": _matrix(plant.C, values),
            "D": _matrix(plant.D, values),
            "phi": {state_names[i]: text(f) for i, f in enumerate(plant.phi) if f != 0},
            "phi_y": {plant.outputs[i]: text(f) for i, f in enumerate(plant.phi_y) if f != 0},
            "psi": [text(p) for p in nonlinearity.psi],
            "G": _matrix(nonlinearity.G, values),
            "H": {
                "shape": [len(nonlinearity.reads), len(state_names)],
                "entries": [
                    {"row": k, "col": j, "expr": "1", "value": 1.0}
                    for k, j in enumerate(nonlinearity.reads)
                ],
            },
            "psi_inputs": [plant.inputs[j].name for j in nonlinearity.reads_inputs],
            "lipschitz": {
                "norm": "2",
                "variables": "states",
                "bound": lipschitz.bound if lipschitz.globally_lipschitz else None,
                "globally_lipschitz": lipschitz.globally_lipschitz,
                "jacobian_bounds": [
                    {"row": i, "col": j, "value": v if math.isfinite(v) else None}
                    for i, j, v in lipschitz.entries
                ],
                "unbounded": [{"row": i, "state": s} for i, s in lipschitz.unbounded],
                "local": lipschitz.local,
                "region": plant.region.describe() if plant.region is not None else None,
            },
        },
        "symbols": _symbols(plant),
        **diagnosis_document(diagnosis, values),
        **({"observer": observer_document(observer)} if observer is not None else {}),
        "warnings": list(
            (
                *model.warnings,
                *equations.warnings,
                *(f"ARRs: {w}" for w in _diagnosis_warnings(plant, diagnosis, diagnosis_error)),
                *(f"observer: {w}" for w in (observer.warnings if observer else ())),
            )
        ),
    }


def _diagnosis_warnings(
    plant: Plant, diagnosis: Diagnosis | None, error: str | None
) -> tuple[str, ...]:
    if diagnosis is not None:
        return diagnosis.warnings
    if error is not None:
        return (f"no solution: {error}",)
    if plant.equations.model.detectors:
        return ("not derived",)
    return ("no detectors: no ARRs",)


def compiled_json(
    plant: Plant,
    diagnosis: Diagnosis | None = None,
    diagnosis_error: str | None = None,
    observer: ObserverResult | None = None,
) -> str:
    """The JSON output as text (byte-identical for the same model)."""
    document = compiled_document(plant, diagnosis, diagnosis_error, observer)
    return json.dumps(document, indent=1, ensure_ascii=False, allow_nan=False) + "\n"
