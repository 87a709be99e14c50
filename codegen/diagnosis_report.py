"""The fault-diagnosis sections of ``<name>.json`` and ``<name>.md``.

ARR-related expressions are written with signals as functions of time:
``Derivative(y1(t), (t, 2))``, ``u(t)``, ``e_y1(t)``. They parse back with
:func:`parse_back_functions`, which makes every name listed under
``"functions"`` a ``sympy.Function`` and every other name a real symbol.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import sympy

from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.residuals import SIGMA, TAU, WINDOW, WindowForm
from bgc.codegen.text import expression_text, latex, numeric

#: Above this many ARRs the report lists matrix sizes instead of printing matrices.
DENSE_LIMIT = 12

EARR_NOTE = (
    "The linear form (18) replaces Psi(y, u) - Psi(y_hat, u) by Upsilon e_y: it is a "
    "surrogate, not a bound, and can differ from the exact form (16) by up to "
    "2 Upsilon |e_y| with either sign."
)
FSM_NOTE = (
    "This is the fault signature of the ARRs (ARR-FSM): an entry is 1 when the ARR is "
    "sensitive to the element's own additive fault. Through the observer every fault "
    "reaches the output error e_y, so the EARRs and IEARRs do not inherit this "
    "structure."
)


def parse_back_functions(text: str, symbols: Mapping[str, str], functions: list[str]) -> sympy.Expr:
    """Parse an ARR-section expression: ``functions`` are functions of t, the rest symbols."""
    names: dict[str, Any] = {name: sympy.Symbol(name, real=True) for name in symbols}
    names.update({name: sympy.Function(name, real=True) for name in functions})
    names.update({"t": sympy.Symbol("t"), SIGMA.name: SIGMA, WINDOW.name: WINDOW, TAU.name: TAU})
    return sympy.sympify(text, locals=names)


def _sparse(matrix: sympy.MatrixBase, values: Mapping[sympy.Symbol, float]) -> dict[str, Any]:
    """Nonzero entries only, as the plant's matrices: shape, entries (row, col, expr, value)."""
    entries = sorted(sympy.SparseMatrix(matrix).todok().items())
    return {
        "shape": [matrix.rows, matrix.cols],
        "entries": [
            {"row": i, "col": j, "expr": expression_text(e), "value": numeric(e, values)}
            for (i, j), e in entries
            if e != 0
        ],
    }


def _window(form: WindowForm, kernel: sympy.Expr) -> dict[str, Any]:
    return {
        "order": form.order,
        "kernel": expression_text(kernel),
        "boundary": [expression_text(b) for b in form.boundary],
        "weights": [expression_text(w) for w in form.weights],
    }


ADAPTIVE_NOTE = (
    "a(t) >= |r(theta) - r(theta0)| for every theta in the declared uncertainty box, from the "
    "measured signals at each sample: exact (the supremum, attained at a vertex of the box) "
    "where the ARR is affine in the uncertain parameters, a = |sum_i c_i (thetac_i - theta0_i)| "
    "+ sum_i |c_i| w_i; interval (a guaranteed bound, sum_k M_k |g_k|, M_k >= sup |h_k(theta) - "
    "h_k(theta0)| by interval arithmetic) otherwise; none when no guaranteed bound is derived. "
    "Disturbances and the derivative estimator's error are not in a(t). The adaptive alarm is "
    "|r| > a(t) + m(t), m(t) = noise_k times the norm of the ARR's weights on the noisy samples."
)


def adaptive_document(diagnosis: Diagnosis) -> list[dict[str, Any]]:
    """The JSON ``adaptive_thresholds``: per ARR, how it is bounded and by what."""
    detection = diagnosis.arrs.model.sections.detection
    noise_k = detection.noise_k if detection is not None else 0.0
    sigma = dict(detection.sigma_y) if detection is not None else {}
    return [
        {
            "detector": a.detector,
            "method": a.method,
            "parameters": [
                {"name": p.name, "value": p.value, "lo": p.lo, "hi": p.hi} for p in a.parameters
            ],
            "coefficients": {
                p.name: expression_text(c)
                for p, c in zip(a.parameters, a.coefficients, strict=False)
            },
            "terms": [
                {
                    "factor": expression_text(t.factor),
                    "signal": expression_text(t.signal),
                    "bound": t.bound,
                }
                for t in a.terms
            ],
            "threshold": None if a.threshold is None else expression_text(a.threshold),
            "reason": a.reason or None,
            "noise_margin": {
                "noise_k": noise_k,
                "sigma_y": {name: sigma[name] for name in sorted(sigma)},
                "sensitivities": [
                    {"output": name, "order": order, "expression": expression_text(e)}
                    for name, order, e in a.sensitivities
                ],
            },
        }
        for a in diagnosis.thresholds
    ]


def diagnosis_document(
    diagnosis: Diagnosis | None, values: Mapping[sympy.Symbol, float]
) -> dict[str, Any]:
    """The JSON sections ``arrs`` ... ``fsm`` (empty ones when there is no detector)."""
    if diagnosis is None:
        empty = dict.fromkeys(("residual_form", "earr", "iearr", "fsm"))
        return {"arrs": [], "no_arr": {}, "functions": [], "adaptive_thresholds": [], **empty}
    arrs, form = diagnosis.arrs, diagnosis.form
    functions = [f.func.__name__ for f in (*arrs.outputs, *arrs.inputs)]
    functions += [e.id for e in arrs.model.elements if not e.attrs.get("known", True)]
    residual: dict[str, Any] = {
        "rows": list(form.rows),
        "outputs": [y.func.__name__ for y in form.outputs],
        "inputs": [u.func.__name__ for u in form.inputs],
        "row_orders": list(form.row_orders),
        "M": [_sparse(m, values) for m in form.M],
        "N": [_sparse(n, values) for n in form.N],
        "Psi": [expression_text(p) for p in form.Psi],
        "known": [expression_text(k) for k in form.known],
        "not_of_form": dict(form.not_of_form),
    }
    document: dict[str, Any] = {
        "arrs": [
            {
                "detector": a.detector,
                "expression": expression_text(a.expression),
                "kind": a.kind,
                "elements": list(a.elements),
                "integrals": a.integrals,
                "combined": list(a.combined),
            }
            for a in arrs.arrs
        ],
        "no_arr": dict(arrs.no_arr),
        "functions": functions,
        "adaptive_thresholds": adaptive_document(diagnosis),
        "residual_form": residual,
        "earr": None,
        "iearr": None,
    }
    weights = diagnosis.upsilon
    if weights is not None and diagnosis.earr is not None and diagnosis.iearr is not None:
        upsilon = {"mode": weights.mode, "gamma": weights.gamma}
        residual["Upsilon"] = {**upsilon, **_sparse(weights.matrix, values)}
        m3n = diagnosis.m3n
        assert m3n is not None
        residual["M3n"] = _sparse(m3n, values)
        errors = diagnosis.earr
        functions += [e.func.__name__ for e in errors.errors]
        document["earr"] = {
            "errors": [e.func.__name__ for e in errors.errors],
            "exact": [expression_text(e) for e in errors.exact],
            "linear": [expression_text(e) for e in errors.linear],
            "note": EARR_NOTE,
        }
        integral = diagnosis.iearr
        document["iearr"] = {
            "orders": list(integral.orders),
            "absolute": [
                {
                    "expression": expression_text(expr),
                    "terms": [
                        {
                            "output": t.output,
                            "coefficient": expression_text(t.coefficient),
                            "integrations": t.integrations,
                            "t_power": t.t_power,
                        }
                        for t in terms
                    ],
                }
                for expr, terms in zip(
                    integral.absolute_expressions, integral.absolute, strict=True
                )
            ],
            "window": [
                _window(w, k) for w, k in zip(integral.window, integral.kernels, strict=True)
            ],
            "exact": [
                {**_window(w, k), "nonlinear_integrand": expression_text(i)}
                for w, k, i in zip(
                    integral.exact_window, integral.kernels, integral.exact_integrand, strict=True
                )
            ],
            "note": (
                "absolute: the paper's form in time t from 0 (its weights grow with t); "
                "window: IEARR_T(t) = sum_j boundary_j e_j(t) + integral over s in "
                "[t - T, t] of weights_j(sigma) e_j(s), sigma = s - t + T; exact: the same "
                "with M[0] for M3n plus the window integral of nonlinear_integrand."
            ),
        }
    fsm = diagnosis.fsm
    document["fsm"] = {
        "rows": list(fsm.rows),
        "columns": list(fsm.columns),
        "ones": [list(r) for r in fsm.ones],
        "undecided": [list(r) for r in fsm.undecided],
        "Db": dict(fsm.detectable),
        "Ib": dict(fsm.isolable),
        "note": FSM_NOTE,
    }
    return document


def _entry(value: int | bool | None) -> str:
    """An FSM, Db or Ib cell: 1, 0, or ? when undecided."""
    return "?" if value is None else str(int(value))


def _adaptive_markdown(diagnosis: Diagnosis, show) -> list[str]:
    """The adaptive thresholds' section (none when no ARR reads an uncertain parameter)."""
    thresholds = diagnosis.thresholds
    if not any(a.parameters for a in thresholds):
        return []
    lines = ["", "### Adaptive thresholds", "", ADAPTIVE_NOTE, ""]
    lines += ["| ARR | bound | uncertain parameters |", "|---|---|---|"]
    for a in thresholds:
        names = ", ".join(f"`{p.name}` [{p.lo:.6g}, {p.hi:.6g}]" for p in a.parameters) or "none"
        lines.append(f"| `{a.detector}` | {a.method} | {names} |")
    lines.append("")
    for a in thresholds:
        if a.threshold is not None:
            lines += [f"a(t) of `{a.detector}` ({a.method}):", "", *show(a.threshold)]
        else:
            lines += [f"- `{a.detector}`: no adaptive threshold: {a.reason}", ""]
    return lines


def diagnosis_markdown(diagnosis: Diagnosis | None, error: str | None = None) -> list[str]:
    """The report's fault-diagnosis sections, as lines (LaTeX for small models)."""
    if diagnosis is None:
        why = f"No solution: {error}" if error else "No detectors: no ARRs."
        return ["## Analytical redundancy relations", "", why, ""]
    arrs, form = diagnosis.arrs, diagnosis.form
    small = len(arrs.arrs) <= DENSE_LIMIT

    def show(expression: sympy.Expr, suffix: str = "") -> list[str]:
        if small:
            return ["$$", latex(expression) + suffix, "$$", ""]
        return [f"`{expression_text(expression)}{suffix}`", ""]

    lines = [
        "## Analytical redundancy relations",
        "",
        "By causality inversion: each detector is dualised into a source of its "
        "measurement, storage takes derivative causality where it can, and the balance of "
        "the detector's junction is the ARR.",
        "",
    ]
    lines += [f"- warning: {w}" for w in diagnosis.warnings]
    lines += [""] if diagnosis.warnings else []
    for a in arrs.arrs:
        lines += [f"ARR of `{a.detector}` ({a.kind}):", "", *show(a.expression, " = 0")]
    for detector, reason in arrs.no_arr.items():
        lines.append(f"- `{detector}` gives no ARR: {reason}")
    for offset in arrs.offsets:
        how = "exact" if offset.exact else "keeps an integral: unknown initial condition"
        lines.append(
            f"- `{offset.state}` (of `{offset.element}`) = `{offset.combination}` + "
            f"`{offset.parameter}` ({how})"
        )
    lines += _adaptive_markdown(diagnosis, show)
    lines += ["", "## Residual form (8)", ""]
    for label, matrices in (("M", form.M), ("N", form.N)):
        for k, m in enumerate(matrices):
            lines += (
                [f"{label}[{k}]:", "", *show(m)]
                if small
                else [
                    f"- {label}[{k}]: {m.rows} x {m.cols}, {len(m.todok())} nonzero "
                    "entries (listed in the JSON)"
                ]
            )
    lines += (
        ["Psi:", "", *show(sympy.Matrix(form.Psi))]
        if small
        else ["", f"- Psi: {sum(p != 0 for p in form.Psi)} nonzero rows (in the JSON)", ""]
    )
    if any(k != 0 for k in form.known):
        lines += (
            [
                "Known functions of time k(t) (they cancel in the EARRs):",
                "",
                *show(sympy.Matrix(form.known)),
            ]
            if small
            else [f"- k(t): {sum(k != 0 for k in form.known)} nonzero rows (in the JSON)", ""]
        )
    for detector, problem in form.not_of_form.items():
        lines.append(f"- the ARR of `{detector}` is not of form (8): {problem}")
    if diagnosis.upsilon is not None and diagnosis.earr is not None and diagnosis.m3n is not None:
        weights = diagnosis.upsilon
        entries = sorted(sympy.SparseMatrix(weights.matrix).todok().items())
        lines += [
            f"Upsilon ({weights.mode}), nonzero entries (ARR, output): "
            + (
                ", ".join(
                    f"(`{form.rows[i]}`, `{form.outputs[j].func.__name__}`): `{v}`"
                    for (i, j), v in entries
                )
                or "none"
            ),
            "",
        ]
        if small:
            lines += ["M3n = M[0] + Upsilon:", "", *show(diagnosis.m3n)]
        lines += ["## EARRs", "", EARR_NOTE, ""]
        for row, exact, linear in zip(
            form.rows, diagnosis.earr.exact, diagnosis.earr.linear, strict=True
        ):
            lines += [f"`{row}`, exact (16):", "", *show(exact), "linear (18):", "", *show(linear)]
        assert diagnosis.iearr is not None
        lines += ["## IEARRs", ""]
        for row, expr, window, kernel in zip(
            form.rows,
            diagnosis.iearr.absolute_expressions,
            diagnosis.iearr.window,
            diagnosis.iearr.kernels,
            strict=True,
        ):
            lines += [
                f"`{row}`, absolute time (the paper's (47)):",
                "",
                *show(expr),
                f"sliding window of length T, kernel `{expression_text(kernel)}` in "
                "sigma = s - t + T:",
                "",
            ]
            for j, (b, w) in enumerate(zip(window.boundary, window.weights, strict=True)):
                if b != 0 or w != 0:
                    lines.append(
                        f"- `{form.outputs[j].func.__name__}`: boundary `{b}`, weight `{w}`"
                    )
            lines.append("")
    fsm = diagnosis.fsm
    lines += ["## Fault signature matrix (ARR-FSM)", "", FSM_NOTE, ""]
    if small and len(fsm.columns) <= 4 * DENSE_LIMIT:
        lines += ["| ARR | " + " | ".join(fsm.columns) + " |", "|---|" + "---|" * len(fsm.columns)]
        for row, values in zip(fsm.rows, fsm.matrix, strict=True):
            lines.append(f"| {row} | " + " | ".join(_entry(v) for v in values) + " |")
        lines.append("| Db | " + " | ".join(_entry(fsm.detectable[c]) for c in fsm.columns) + " |")
        lines.append("| Ib | " + " | ".join(_entry(fsm.isolable[c]) for c in fsm.columns) + " |")
        if any(fsm.undecided):
            lines += ["", "`?`: undecided (sensitivity could be neither proven nor disproven)."]
    else:
        for row, ones, maybe in zip(fsm.rows, fsm.ones, fsm.undecided, strict=True):
            lines.append(
                f"- `{row}`: "
                + ", ".join(fsm.columns[j] for j in ones)
                + (f" (undecided: {', '.join(fsm.columns[j] for j in maybe)})" if maybe else "")
            )
        lines.append(
            f"- detectable: {sum(v is True for v in fsm.detectable.values())} of "
            f"{len(fsm.columns)}; isolable: "
            f"{sum(v is True for v in fsm.isolable.values())}"
            + ("; some undecided" if any(fsm.undecided) else "")
        )
    lines.append("")
    return lines
