"""The ``observer`` record of the JSON output and the observer section of the report.

See docs/json-format.md (section ``observer``). Matrices are dense lists of rows in the
compiled state order; complex eigenvalues are ``[re, im]`` pairs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bgc.codegen.text import expression_text
from bgc.synthesis.setup import Column
from bgc.synthesis.stage import ObserverResult


def _rows(matrix: np.ndarray | None) -> list[list[float]] | None:
    if matrix is None:
        return None
    return [[float(v) for v in row] for row in np.asarray(matrix, dtype=float)]


def _number(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _column(column: Column, state_key: str, output_key: str) -> dict[str, Any]:
    n = len(column.state)
    direction = (
        None
        if not column.direction
        else {
            "states": [expression_text(e) for e in column.direction[:n]],
            "outputs": [expression_text(e) for e in column.direction[n:]],
        }
    )
    evaluated = (
        None
        if column.evaluated_at is None
        else {"x": list(column.evaluated_at[0]), "u": list(column.evaluated_at[1])}
    )
    return {
        "name": column.name,
        "kind": column.kind,
        "target": column.target,
        "signal": column.signal,
        state_key: list(column.state),
        output_key: list(column.output),
        "direction": direction,
        "evaluated_at": evaluated,
    }


_NORMS = ("hinf_disturbance", "hinf_fault", "hminus_fault", "hminus_band", "hminus_at")


def observer_document(result: ObserverResult) -> dict[str, Any]:
    """The ``observer`` record as plain data."""
    setup, found = result.setup, result.design
    if setup is None or found is None:
        return {"status": "refused", "certified": False, "reason": result.refused}
    s = found.settings
    data = setup.data
    variables: dict[str, Any] = {}
    for name, value in found.variables.items():
        variables[name] = float(value) if np.ndim(value) == 0 else _rows(value)
    eigenvalues = (
        None
        if found.eigenvalues is None
        else [[float(z.real), float(z.imag)] for z in found.eigenvalues]
    )
    return {
        "status": found.status,
        "certified": found.certified,
        "reason": found.reason,
        "form": s.form,
        "objective": s.objective,
        "beta": s.beta,
        "lambda": s.lam,
        "margin": s.margin,
        "strictness": s.strictness,
        "gain_bound": s.gain_bound,
        "solver": {k: v for k, v in found.solver.items() if not k.endswith("_s")}
        or {"name": s.solver},
        "lipschitz": _number(found.lipschitz),
        "region": {"local": bool(setup.region), "constraints": list(setup.region)},
        "gamma": found.gamma,
        "mu": found.mu,
        "L": _rows(found.L),
        "variables": variables,
        "eigenvalues": eigenvalues,
        "lmi_max_eigenvalue": found.lmi_max_eigenvalue,
        "norms": {key: _number(getattr(found, key)) for key in _NORMS},
        "checks": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in found.checks],
        "unobservable_modes": [
            [float(m.eigenvalue.real), float(m.eigenvalue.imag)] for m in found.unobservable
        ],
        "faults": [_column(c, "Q1", "Q2") for c in setup.faults],
        "disturbances": [_column(c, "D1", "D2") for c in setup.disturbances],
        "matrices": {
            key: _rows(getattr(data, key)) for key in ("A", "C", "D1", "D2", "Q1", "Q2", "G", "H")
        },
        "psi_lipschitz": _number(data.psi_lipschitz),
        "initial": {"x": list(setup.x0), "x_hat": list(setup.x_hat0)},
        "operating_point": None
        if setup.operating_point is None
        else {
            "x": list(setup.operating_point.x),
            "u": list(setup.operating_point.u),
            "from": setup.operating_point.source,
        },
        "scaling": None
        if found.scaling is None
        else {
            "states": list(found.scaling.states),
            "outputs": list(found.scaling.outputs),
            "disturbances": list(found.scaling.disturbances),
        },
        "least_norm": _least_norm(found.least_norm),
        "sampling": None if found.sampling is None else dict(found.sampling),
        "notes": list(setup.notes),
        "warnings": list(result.warnings),
    }


def _least_norm(record: dict[str, Any]) -> dict[str, Any] | None:
    """The least-norm step's record (the timing is in timings.json, not here)."""
    if not record:
        return None
    norms = ("norm_solved", "norm", "balanced_norm_solved", "balanced_norm")
    return {
        "applied": bool(record["applied"]),
        **{key: float(record[key]) for key in norms},
        "steps": dict(record["steps"]),
        "routes": dict(record["routes"]),
    }


def _matrix_text(matrix: np.ndarray) -> list[str]:
    return ["    " + "  ".join(f"{v: .6g}" for v in row) for row in matrix]


def _evaluated_text(column: Column, rows: list[str]) -> str:
    """`` (G_f(x, u): d/dt p_La: -p_Jm/J_m; ...; evaluated at the operating point)`` for a
    direction that depends on the state (its nonzero rows, named)."""
    if column.evaluated_at is None:
        return ""
    named = "; ".join(
        f"{row}: {expression_text(e)}"
        for row, e in zip(rows, column.direction, strict=True)
        if e != 0
    )
    return f" (G_f(x, u): {named}; evaluated at the operating point)"


def observer_markdown(result: ObserverResult) -> list[str]:
    """The report's ``## Observer`` section, as lines."""
    lines = ["## Observer", ""]
    setup, found = result.setup, result.design
    if setup is None or found is None:
        return [*lines, f"Refused: {result.refused}", ""]
    s = found.settings
    lines += [
        f"- status: **{found.status}**" + (f" ({found.reason})" if found.reason else ""),
        f"- form: {s.form}, objective: {s.objective}, beta = {s.beta:g}, "
        f"lambda = {s.lam:g}, solver: {found.solver.get('name', s.solver)}",
        f"- gamma = {found.gamma if found.gamma is not None else '-'}, "
        f"mu = {found.mu if found.mu is not None else '-'}, Lipschitz bound "
        f"{found.lipschitz:g}",
        "",
    ]
    if setup.region:
        lines += [
            "The Lipschitz bounds, hence the guarantee, are **local to the operating "
            "region** " + ", ".join(f"`{c}`" for c in setup.region) + ": the detector "
            "projects x_hat into it before evaluating phi and flags the samples whose "
            "estimate or measured outputs leave it.",
            "",
        ]
    if found.L is not None:
        lines += ["Gain L (states x outputs):", "", "```", *_matrix_text(found.L), "```", ""]
    if found.eigenvalues is not None:
        text = ", ".join(
            f"{z.real:.6g}" + (f"{z.imag:+.6g}j" if abs(z.imag) > 0 else "")
            for z in found.eigenvalues
        )
        lines += [f"Eigenvalues of A - L C: {text}", ""]
    if found.least_norm:
        r = found.least_norm
        lines += [
            f"Least-norm gain: {'applied' if r['applied'] else 'not applied'}; ||L||_2 "
            f"{r['norm_solved']:.6g} -> {r['norm']:.6g} (balanced coordinates "
            f"{r['balanced_norm_solved']:.6g} -> {r['balanced_norm']:.6g}); steps: "
            + ", ".join(f"{k} {v}" for k, v in r["steps"].items()),
            "",
        ]
    if found.sampling is not None:
        lines += [
            f"Sampling: max|eig(A - L C)| * dt = {found.sampling['max_abs_eig_dt']:.3g} at "
            f"dt = {found.sampling['dt']:g}",
            "",
        ]
    if found.scaling is not None and not found.scaling.identity:
        lines += [
            f"Balanced coordinates (powers of two): states {list(found.scaling.states)}, "
            f"outputs {list(found.scaling.outputs)}, disturbances "
            f"{list(found.scaling.disturbances)}",
            "",
        ]
    if found.checks:
        lines += ["| check | passed | detail |", "|---|---|---|"]
        lines += [
            f"| {c.name} | {'yes' if c.passed else 'NO'} | {c.detail} |" for c in found.checks
        ]
        lines.append("")
    if found.hinf_fault is not None:
        lines += [
            f"Fault sensitivity: H-infinity {found.hinf_fault:.6g}, H-minus "
            f"{found.hminus_fault:.6g} over [0, {found.hminus_band:.6g}] rad/s",
            "",
        ]
    rows = list(setup.row_names)
    for title, columns in (("Faults", setup.faults), ("Disturbances", setup.disturbances)):
        if columns:
            lines += [f"{title}:", ""]
            lines += [
                f"- {c.name} ({c.kind}{' ' + c.target if c.target else ''}): {c.signal}; "
                f"states {list(c.state)}, outputs {list(c.output)}" + _evaluated_text(c, rows)
                for c in columns
            ]
            lines.append("")
    lines += [f"- note: {note}" for note in setup.notes]
    lines += [f"- warning: {w}" for w in result.warnings]
    return lines
