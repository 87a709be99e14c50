"""The generated ``<name>_residuals.py``: a standalone numpy module of the compiled model.

:func:`residual_kernels` turns the plant and the diagnosis into :class:`Kernel` values (the
IR); :func:`python_module` prints them (:mod:`bgc.codegen.printing`), beside the numeric helpers
of :mod:`bgc.codegen.runtime` (copied verbatim) and small fixed wrappers that check shapes
and estimate derivatives. The module needs numpy only. The same model gives the same bytes.

The generated functions are documented in ``docs/generated-code.md``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sympy
from sympy.printing.numpy import NumPyPrinter

import bgc
from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.model import TIME
from bgc.bondgraph.plant import Plant, slot_units
from bgc.bondgraph.residuals import SIGMA, WINDOW

from .kernels import Kernel, kernel, signal_atoms
from .printing import ExpressionPrinter
from .text import with_units

RUNTIME = Path(__file__).with_name("runtime.py")


@dataclass(frozen=True)
class SlotTable:
    """What each kernel slot holds: ``(signal, derivative order)`` or an integral's index."""

    kernel: Kernel
    #: per slot: ("signal", name, order) | ("integral", k, 0) | ("time", "t", 0)
    sources: tuple[tuple[str, str, int], ...]
    #: integrands (kernels over their own signal slots), integrated by cumulative trapezoid
    integrands: tuple[SlotTable, ...] = ()


def _table(
    name: str, expressions: Sequence[sympy.Expr], parameters: Collection[sympy.Symbol]
) -> SlotTable:
    """A kernel over signal slots (and integrals of signal expressions) of ``expressions``."""
    integrals = sorted(
        {i for e in expressions for i in e.atoms(sympy.Integral)}, key=sympy.default_sort_key
    )
    integral_slots = {i: sympy.Symbol(f"i{k}", real=True) for k, i in enumerate(integrals)}
    body = [e.xreplace(integral_slots) for e in expressions]
    atoms: dict[tuple[str, int], sympy.Expr] = {}
    for e in body:
        atoms.update(signal_atoms(e))
    keys = sorted(atoms)
    symbols = [sympy.Symbol(f"x{k}", real=True) for k in range(len(keys))]
    renaming = {atoms[key]: s for key, s in zip(keys, symbols, strict=True)}
    body = [e.xreplace(renaming) for e in body]
    slots = list(symbols)
    sources: list[tuple[str, str, int]] = [("signal", n, k) for n, k in keys]
    if any(TIME in e.free_symbols for e in body):
        slots.append(TIME)
        sources.append(("time", "t", 0))
    slots += list(integral_slots.values())
    sources += [("integral", str(k), 0) for k in range(len(integrals))]
    integrands = tuple(
        _table(f"{name}_integrand{k}", [i.function], parameters) for k, i in enumerate(integrals)
    )
    return SlotTable(kernel(name, body, slots, parameters), tuple(sources), integrands)


def _plant_kernel(
    name: str, expressions: Sequence[sympy.Expr], plant: Plant, parameters: Collection[sympy.Symbol]
) -> Kernel:
    slots = [*plant.states, *plant.inputs]
    if any(TIME in sympy.sympify(e).free_symbols for e in expressions):
        slots.append(TIME)
    return kernel(name, expressions, slots, parameters)


@dataclass(frozen=True)
class ResidualKernels:
    """The IR of a residual module."""

    plant: Plant
    diagnosis: Diagnosis | None
    state_derivative: Kernel
    outputs: Kernel
    arrs: SlotTable | None
    earr_exact: SlotTable | None
    earr_linear: SlotTable | None
    window_weights: Kernel | None  # rows x outputs weights in (sigma, T), flattened
    window_boundary: Kernel | None  # the boundary coefficients in T, flattened
    linear_part: Kernel | None = None  # the nonzero entries of A, C, D (see linear_index)
    linear_index: tuple[tuple[str, int, int], ...] = ()
    #: coefficients c[i, j, m] of the window weights as polynomials in sigma (slot T), and
    #: their degree: weight_ij(sigma) = sum_m c[i, j, m] sigma^m
    window_poly: Kernel | None = None
    window_degree: int = 0
    #: the paper's absolute-time IEARR (47): coefficient kernel and (row, output, p, m) terms
    absolute: Kernel | None = None
    absolute_terms: tuple[tuple[int, int, int, int], ...] = ()
    #: the exact window IEARR: weights and boundary of sum_k M[k] e^(k), the kernels K(sigma)
    #: of the nonlinear term and its integrand Psi(y) - Psi(y - e) (a signal table)
    exact_weights: Kernel | None = None
    exact_boundary: Kernel | None = None
    nonlinear_kernels: Kernel | None = None
    psi_difference: SlotTable | None = None
    #: :func:`model_digest` of the plant (computed once: it prints every equation)
    digest: str = ""
    #: the exact window IEARR as polynomials in sigma, for the streaming detectors: the
    #: coefficients c[i, j, m] over the columns z = (e, Psi(y) - Psi(y - e)) (outputs, then
    #: one per row), and their degree; None when a weight or kernel is not a polynomial in
    #: sigma or the nonlinear term holds an integral
    exact_poly: Kernel | None = None
    exact_degree: int = 0


def residual_kernels(plant: Plant, diagnosis: Diagnosis | None) -> ResidualKernels:
    """Build the kernels of a compiled model."""
    equations = plant.equations
    model = equations.model
    # one set for every kernel: each kernel then costs what its own expressions cost
    parameters = frozenset(model.symbols[p.name] for p in model.parameters)
    derivative = _plant_kernel(
        "state_derivative", [equations.rates[s] for s in plant.states], plant, parameters
    )
    outputs = _plant_kernel(
        "outputs", [equations.outputs[y] for y in plant.outputs], plant, parameters
    )
    arrs = exact = linear = weights = boundary = None
    if diagnosis is not None and diagnosis.arrs.arrs:
        arrs = _table("arrs", [a.expression for a in diagnosis.arrs.arrs], parameters)
    has_rows = diagnosis is not None and bool(diagnosis.form.rows)
    if diagnosis is not None and diagnosis.earr is not None and has_rows:
        exact = _table("earr_exact", diagnosis.earr.exact, parameters)
        linear = _table("earr_linear", diagnosis.earr.linear, parameters)
    if diagnosis is not None and diagnosis.iearr is not None and has_rows:
        forms = diagnosis.iearr.window
        weights = kernel(
            "window_weights", [w for f in forms for w in f.weights], [SIGMA, WINDOW], parameters
        )
        boundary = kernel(
            "window_boundary", [b for f in forms for b in f.boundary], [WINDOW], parameters
        )
    index = tuple(
        (label, i, j)
        for label, matrix in (("A", plant.A), ("C", plant.C), ("D", plant.D))
        for (i, j) in sorted(matrix.entries)
    )
    linear_part = kernel(
        "linear_part",
        [getattr(plant, label).entries[i, j] for label, i, j in index],
        [],
        parameters,
    )
    poly = None
    degree = 0
    if weights is not None and diagnosis is not None and diagnosis.iearr is not None:
        coefficients, degree = _sigma_coefficients(
            [w for f in diagnosis.iearr.window for w in f.weights]
        )
        poly = kernel("window_poly", coefficients, [WINDOW], parameters)
    absolute = None
    terms: tuple[tuple[int, int, int, int], ...] = ()
    if diagnosis is not None and diagnosis.iearr is not None and has_rows:
        flat = [
            (row, term)
            for row, row_terms in enumerate(diagnosis.iearr.absolute)
            for term in row_terms
        ]
        terms = tuple((row, t.output, t.integrations, t.t_power) for row, t in flat)
        absolute = kernel("absolute_coefficients", [t.coefficient for _, t in flat], [], parameters)
    exact_weights = exact_boundary = nonlinear = difference = None
    if (
        diagnosis is not None
        and diagnosis.iearr is not None
        and diagnosis.earr is not None
        and has_rows
    ):
        integral = diagnosis.iearr
        exact_weights = kernel(
            "exact_window_weights",
            [w for f in integral.exact_window for w in f.weights],
            [SIGMA, WINDOW],
            parameters,
        )
        exact_boundary = kernel(
            "exact_window_boundary",
            [b for f in integral.exact_window for b in f.boundary],
            [WINDOW],
            parameters,
        )
        nonlinear = kernel("nonlinear_kernels", list(integral.kernels), [SIGMA, WINDOW], parameters)
        difference = _table("psi_difference", list(diagnosis.earr.psi_difference), parameters)
    exact_poly, exact_degree = None, 0
    if (
        exact_weights is not None
        and difference is not None
        and not difference.integrands
        and diagnosis is not None
        and diagnosis.iearr is not None
    ):
        exact_poly, exact_degree = _exact_poly(diagnosis, len(plant.outputs), parameters)
    return ResidualKernels(
        plant,
        diagnosis,
        derivative,
        outputs,
        arrs,
        exact,
        linear,
        weights,
        boundary,
        linear_part,
        index,
        poly,
        degree,
        absolute,
        terms,
        exact_weights,
        exact_boundary,
        nonlinear,
        difference,
        model_digest(plant),
        exact_poly,
        exact_degree,
    )


def _sigma_coefficients(weights: Sequence[sympy.Expr]) -> tuple[list[sympy.Expr], int]:
    """The coefficients of polynomials in sigma, weight by weight in powers 0 .. degree, and
    their common degree; raises sympy.PolynomialError if a weight is not a polynomial."""
    polys = [sympy.Poly(w, SIGMA) for w in weights]
    degree = max((q.degree() for q in polys if not q.is_zero), default=0)
    return [q.coeff_monomial(SIGMA**m) for q in polys for m in range(degree + 1)], degree


def _exact_poly(
    diagnosis: Diagnosis, outputs: int, parameters: Collection[sympy.Symbol]
) -> tuple[Kernel | None, int]:
    """The exact window weights and kernels as polynomials in sigma (see ResidualKernels)."""
    integral = diagnosis.iearr
    assert integral is not None
    rows = len(integral.exact_window)
    weights = [
        w
        for i, f in enumerate(integral.exact_window)  # per (row, column of z)
        for w in (
            *f.weights,
            *(integral.kernels[i] if q == i else sympy.S.Zero for q in range(rows)),
        )
    ]
    try:
        coefficients, degree = _sigma_coefficients(weights)
    except sympy.PolynomialError:
        return None, 0
    assert len(coefficients) == rows * (outputs + rows) * (degree + 1)
    return kernel("exact_window_poly", coefficients, [WINDOW], parameters), degree


class _Printer(NumPyPrinter):
    """NumPy printer with numbers written as exact Python literals."""

    def _print_Rational(self, expr: sympy.Rational) -> str:
        return f"({expr.p}/{expr.q})"


def _names(k: Kernel) -> dict[sympy.Symbol, str]:
    rename = {s: f"s{j}" for j, s in enumerate(k.slots)}
    rename.update({p: f"p_{p.name}" for p in k.parameters})
    return rename


#: The expression printer (the NumPy printer above only for what it does not print itself).
_PRINT = ExpressionPrinter(
    "python", _Printer({"fully_qualified_modules": True, "allow_unknown_functions": False}).doprint
)


def _kernel_source(k: Kernel) -> list[str]:
    rename = _names(k)
    lines = [
        f"def _{k.name}(S, P):",
        f'    """Kernel {k.name}: S is an (n, slots) array or a list of slot columns; P maps',
        '    parameter names."""',
        "    if isinstance(S, numpy.ndarray):",
        "        n, S = S.shape[0], S.T",
        "    else:",
        "        n = len(S[0]) if len(S) else 1",
    ]
    lines += [f"    {rename[p]} = P[{p.name!r}]" for p in k.parameters]
    for symbol, value in k.hoisted:
        lines.append(f"    {symbol} = {_PRINT(value, rename)}")
    lines += [f"    {rename[s]} = S[{j}]" for j, s in enumerate(k.slots)]
    for symbol, value in k.shared:
        lines.append(f"    {symbol} = {_PRINT(value, rename)}")
    lines.append(f"    out = numpy.empty((n, {len(k.outputs)}), order='F')  # contiguous columns")
    for j, value in enumerate(k.outputs):
        lines.append(f"    out[:, {j}] = {_PRINT(value, rename)}")
    lines.append("    return out")
    return lines


def _complex_prone(k: Kernel) -> bool:
    """True when a power in ``k`` that reads a slot has an exponent other than an integer or
    +-1/2: Python floats raise such a power of a negative number to a complex number where
    numpy gives NaN."""
    parameter_only = {s for s, _ in k.hoisted} | set(k.parameters)
    expressions = [v for _, v in k.shared] + list(k.outputs)
    return any(
        not p.exp.is_Integer
        and abs(p.exp) != sympy.Rational(1, 2)
        and not p.free_symbols <= parameter_only
        for e in expressions
        for p in sympy.sympify(e).atoms(sympy.Pow)
    )


def _point_source(k: Kernel) -> list[str]:
    """``_<name>_point(P)``: the kernel at one sample, for the streaming Detector.

    Bound once to the parameters P (their subexpressions are computed then), it returns a
    function of the slot values (floats; extra trailing values are ignored, as extra
    columns are by the array kernel) that returns the outputs as a tuple. The expressions
    are those of the array kernel, printed the same way; a division by zero raises
    ZeroDivisionError on floats (the Detector then evaluates the array kernel, with numpy's
    rules), and when a non-integer power could make a complex number the slot values are
    converted to numpy.float64 first.
    """
    rename = _names(k)
    arguments = ", ".join([*(rename[s] for s in k.slots), "*unused"])
    lines = [
        f"def _{k.name}_point(P):",
        f'    """Kernel {k.name} at one sample: a function of the slot values (floats) with',
        '    the parameters P bound, returning a tuple."""',
    ]
    lines += [f"    {rename[p]} = P[{p.name!r}]" for p in k.parameters]
    for symbol, value in k.hoisted:
        lines.append(f"    {symbol} = {_PRINT(value, rename)}")
    lines.append("")
    lines.append(f"    def point({arguments}):")
    if _complex_prone(k) and k.slots:
        names = [rename[s] for s in k.slots]
        lines.append(
            f"        {', '.join(names)}, = {', '.join(f'numpy.float64({n})' for n in names)},"
        )
    for symbol, value in k.shared:
        lines.append(f"        {symbol} = {_PRINT(value, rename)}")
    values = ", ".join(_PRINT(v, rename) for v in k.outputs)
    lines += [
        f"        return ({values}{',' if len(k.outputs) == 1 else ''})",
        "",
        "    return point",
    ]
    return lines


def _table_source(table: SlotTable) -> list[str]:
    lines: list[str] = []
    for integrand in table.integrands:
        lines += [*_table_source(integrand), ""]
    lines += _kernel_source(table.kernel)
    pairs = "".join(
        f"(_{i.kernel.name}, _{i.kernel.name.upper()}_SLOTS), " for i in table.integrands
    )
    name = table.kernel.name.upper()
    lines += ["", f"_{name}_SLOTS = {table.sources!r}", f"_{name}_INTEGRANDS = ({pairs})"]
    return lines


def _rows(matrix: Sequence[Sequence[float]]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in matrix)


def gain_digest(gain_parameters: Mapping[str, float] | None) -> str | None:
    """SHA-256 of the parameter values the observer gain was synthesised for."""
    if not gain_parameters:
        return None
    text = json.dumps(dict(sorted(gain_parameters.items())), sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _structure(expression: sympy.Basic, out: list[str]) -> None:
    """Append a prefix text of an expression tree (operator names, symbol names, numbers).

    The arguments of sympy's expressions are stored in its canonical order, so the text is
    the same in every run; walking the tree is much cheaper than printing it.
    """
    if isinstance(expression, sympy.Symbol):
        out.append(f"S:{expression.name}")
    elif expression.is_Atom:
        out.append(f"{type(expression).__name__}:{expression}")
    else:
        out.append(f"{type(expression).__name__}(")
        for argument in expression.args:
            _structure(argument, out)
        out.append(")")


def model_digest(plant: Plant) -> str:
    """SHA-256 of the model's equations and parameters: what the generated code computes."""
    equations = plant.equations
    text: list[str] = []
    for expression in (
        *(equations.rates[s] for s in plant.states),
        *(equations.outputs[y] for y in plant.outputs),
    ):
        _structure(sympy.sympify(expression), text)
        text.append(";")
    parameters = json.dumps({p.name: p.value for p in equations.model.parameters}, sort_keys=True)
    content = f"{len(plant.states)} {len(plant.outputs)} {' '.join(text)} {parameters}"
    return hashlib.sha256(content.encode("utf-8")).hexdigest()


def _detection_defaults(plant: Plant) -> dict[str, object]:
    sections = plant.equations.model.sections
    detection = sections.detection
    initial = sections.initial
    values: dict[str, object] = {
        "dt": None,
        "t0": 0,
        "L_w": None,
        "T": None,
        "margin": 1.0,
        "thresholds": {},
    }
    if detection is not None:
        values.update(
            dt=detection.dt,
            t0=detection.t0,
            L_w=detection.L_w,
            T=detection.T,
            margin=detection.margin,
            thresholds={k: dict(v) for k, v in sorted(detection.thresholds.items())},
        )
    values["x_hat0"] = list(initial.x_hat) if initial is not None and initial.x_hat else None
    return values


def _region_constant(plant: Plant) -> dict[str, object] | None:
    """The operating region of the generated detector: rows G x >= h of the states (the
    declared box, then the constraints, with their texts) and the rows the outputs decide
    (row, w: w . (y - D u) >= h); None without a region on the states."""
    region = plant.region
    if region is None or not region.restricts_states:
        return None
    G, h, texts = region.rows()
    C = np.zeros((len(plant.outputs), len(plant.states)))
    for (i, j), v in plant.C.entries.items():
        C[i, j] = float(sympy.sympify(v).xreplace(plant.equations.model.parameter_values))
    return {
        "G": [list(map(float, row)) for row in G],
        "h": list(map(float, h)),
        "rows": list(texts),
        "measured": [[k, list(w)] for k, w in region.measured_rows(C)],
    }


#: The certified observer's Lyapunov matrix P (rows) and decay rate beta: the generated
#: detectors accept a gain at a sample step dt when ``Phi' P Phi < exp(-2 beta dt) P``.
Lyapunov = tuple[Sequence[Sequence[float]], float]


def python_module(
    ir: ResidualKernels,
    gain: Sequence[Sequence[float]] | None = None,
    gain_parameters: Mapping[str, float] | None = None,
    lyapunov: Lyapunov | None = None,
) -> str:
    """The text of ``<name>_residuals.py``; ``gain`` the certified observer gain (rows of L)
    and ``lyapunov`` its certificate (P, beta), or None."""
    plant = ir.plant
    model = plant.equations.model
    diagnosis = ir.diagnosis
    runtime = RUNTIME.read_text(encoding="utf-8")
    runtime = runtime[runtime.index("from collections.abc") :]  # drop its docstring and future
    parameters = {p.name: p.value for p in model.parameters}
    units = {p.name: p.unit for p in model.parameters if p.unit}
    slots = slot_units(plant)
    names = tuple(s.name for s in plant.states)
    arr_rows = tuple(a.detector for a in diagnosis.arrs.arrs) if diagnosis else ()
    rows = tuple(diagnosis.form.rows) if diagnosis and diagnosis.earr is not None else ()
    outputs = tuple(plant.outputs)
    inputs = tuple(u.name for u in plant.inputs)
    signal_inputs = (
        tuple(u.func.__name__ for u in diagnosis.arrs.inputs) if diagnosis else tuple(model.inputs)
    )
    lines = [
        f'"""Residuals of the model {model.name!r}, generated by bgc {bgc.__version__}.',
        "",
        "Do not edit: regenerate with `bgc compile`. Needs numpy only. See docs/generated-code.md",
        "of bgc for the functions and their arguments. Every array has one row per sample and",
        "the columns named below, with the units the model declares in brackets (UNITS has the",
        "parameters', SLOT_UNITS those of states, inputs and outputs; values are in the model's",
        "units).",
        "",
        f"States (columns of x): {with_units(names, slots['states'], 'python')}.",
        f"Inputs (columns of u): {with_units(inputs, slots['inputs'], 'python')}.",
        f"Outputs (columns of y and e): {with_units(outputs, slots['outputs'], 'python')}.",
        f"ARR rows: {', '.join(arr_rows) or 'none'}; EARR/IEARR rows: {', '.join(rows) or 'none'}.",
        '"""',
        "",
        "import numpy",
        "",
        f"MODEL = {model.name!r}",
        f"DIGEST = {ir.digest!r}",
        f"STATES = {tuple(s.name for s in plant.states)!r}",
        f"INPUTS = {inputs!r}",
        f"OUTPUTS = {outputs!r}",
        f"ARR_ROWS = {arr_rows!r}",
        f"ROWS = {rows!r}",
        f"SIGNAL_INPUTS = {signal_inputs!r}",
        f"PARAMETERS = {parameters!r}",
        f"UNITS = {units!r}",
        f"SLOT_UNITS = {slots!r}",
        f"OBSERVER_GAIN = {_rows(gain) if gain else None!r}",
        f"OBSERVER_P = {_rows(lyapunov[0]) if lyapunov else None!r}",
        f"OBSERVER_BETA = {float(lyapunov[1]) if lyapunov else None!r}",
        f"GAIN_PARAMETERS = {dict(gain_parameters) if gain_parameters else None!r}",
        f"GAIN_DIGEST = {gain_digest(gain_parameters)!r}",
        f"WINDOW_DEGREE = {ir.window_degree}",
        f"EXACT_WINDOW_DEGREE = {ir.exact_degree}",
        f"DETECTION = {_detection_defaults(plant)!r}",
        f"REGION = {_region_constant(plant)!r}",
        f"_LINEAR_INDEX = {ir.linear_index!r}",
        f"_ABSOLUTE_TERMS = {ir.absolute_terms!r}",
        "",
        "# --- numeric helpers (bgc.codegen.runtime, verbatim) ---",
        "",
        runtime.rstrip(),
        "",
        "",
        "# --- kernels (generated from the symbolic IR) ---",
        "",
    ]
    for plant_kernel in (ir.state_derivative, ir.outputs):
        lines += [*_kernel_source(plant_kernel), "", ""]
    for table in (ir.arrs, ir.earr_exact, ir.earr_linear):
        if table is not None:
            lines += [*_table_source(table), "", ""]
    for window_kernel in (
        ir.window_weights,
        ir.window_boundary,
        ir.linear_part,
        ir.window_poly,
        ir.absolute,
        ir.exact_weights,
        ir.exact_boundary,
        ir.nonlinear_kernels,
        ir.exact_poly,
    ):
        if window_kernel is not None:
            lines += [*_kernel_source(window_kernel), "", ""]
    if ir.psi_difference is not None:
        lines += [*_table_source(ir.psi_difference), "", ""]
    if ir.earr_linear is not None:  # what the streaming Detector evaluates sample by sample
        lines += ["# --- the Detector's kernels at one sample (floats) ---", ""]
        for table in (ir.earr_exact, ir.earr_linear, ir.psi_difference):
            if table is not None:
                lines += [*_point_source(table.kernel), "", ""]
        lines += [*_point_source(ir.state_derivative), "", ""]
    lines.append(WRAPPERS)
    return "\n".join(lines).rstrip() + "\n"


# The fixed part of every module: argument checks and the public functions. It reads the
# names defined above; a kernel that the model lacks is absent and its function says so.
WRAPPERS = '''# --- public functions ---

import math as _math
import warnings as _warnings
from collections import deque as _deque
from operator import add as _add, mul as _mul


def _params(params):
    values = dict(PARAMETERS)
    for name, value in (params or {}).items():
        if name not in PARAMETERS:
            raise ValueError(f"unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
        value = float(value)
        if not numpy.isfinite(value):
            raise ValueError(f"parameter {name!r} must be finite, found {value}")
        if GAIN_PARAMETERS and name in GAIN_PARAMETERS and value != GAIN_PARAMETERS[name]:
            _warnings.warn(f"parameter {name!r} differs from the value the observer gain was "
                           f"synthesised for ({GAIN_PARAMETERS[name]})", stacklevel=3)
        values[name] = value
    return values


def _columns(a, width, what, names, n=None):
    a = numpy.asarray(a, dtype=float)
    if a.ndim == 1 and width == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{what} needs shape (n, {width}) with columns {', '.join(names)}, "
                         f"found {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{what} needs {n} rows like the other arguments, found {a.shape[0]}")
    if a.shape[0] == 0:
        raise ValueError(f"{what} has no samples")
    if not numpy.all(numpy.isfinite(a)):
        raise ValueError(f"{what} contains NaN or infinity")
    return a


def _plant_slots(x, u, t):
    x = _columns(x, len(STATES), "x", STATES)
    n = x.shape[0]
    if INPUTS:
        if u is None:
            raise ValueError(f"u needs columns {', '.join(INPUTS)}")
        u = _columns(u, len(INPUTS), "u", INPUTS, n)
    else:
        u = numpy.zeros((n, 0))
    columns = [x, u]
    if t is not None:
        columns.append(_columns(t, 1, "t", ("t",), n))
    return numpy.hstack(columns)


def state_derivative(x, u=None, params=None, t=None):
    """dx/dt at n samples: x (n, len(STATES)), u (n, len(INPUTS)) -> (n, len(STATES))."""
    return _state_derivative(_plant_slots(x, u, t), _params(params))


def outputs(x, u=None, params=None, t=None):
    """y at n samples: x (n, len(STATES)), u (n, len(INPUTS)) -> (n, len(OUTPUTS))."""
    return _outputs(_plant_slots(x, u, t), _params(params))


def _signals(y, u, e=None):
    y = _columns(y, len(OUTPUTS), "y", OUTPUTS)
    signals = {name: y[:, j] for j, name in enumerate(OUTPUTS)}
    names = SIGNAL_INPUTS
    if names:
        if u is None:
            raise ValueError(f"u needs columns {', '.join(names)}")
        u = _columns(u, len(names), "u", names, len(y))
        signals.update({name: u[:, j] for j, name in enumerate(names)})
    if e is not None:
        e = _columns(e, len(OUTPUTS), "e", OUTPUTS, len(y))
        signals.update({f"e_{name}": e[:, j] for j, name in enumerate(OUTPUTS)})
    return signals


def _evaluate(kernel, slots, integrands, t, signals, dt, params):
    cache = {}

    def value(source):
        kind, name, order = source
        if kind == "time":
            return t
        if kind == "integral":
            integrand, inner = integrands[int(name)]
            return cumulative_integral(_evaluate(integrand, inner, (), t, signals, dt,
                                                 params)[:, 0], dt)
        if (name, order) not in cache:
            if name not in signals:
                raise ValueError(f"signal {name!r} is needed but was not given")
            if (name, 0) not in cache:  # one contiguous copy of the column per signal
                cache[name, 0] = causal_derivative(numpy.ascontiguousarray(signals[name]), dt, 0)
            cache[name, order] = causal_derivative(cache[name, 0], dt, order)
        return cache[name, order]

    columns = [value(s) for s in slots]
    return kernel(columns if columns else numpy.zeros((len(t), 0)), params)


def _time(t):
    t = numpy.asarray(t, dtype=float)
    if t.ndim != 1 or not numpy.all(numpy.isfinite(t)):
        raise ValueError("t must be a 1-D array of finite sample times")
    return t, sample_step(t)


def arrs(t, y, u=None, params=None):
    """ARR residuals (n, len(ARR_ROWS)) from sampled outputs y (n, len(OUTPUTS)) and inputs
    u (n, len(SIGNAL_INPUTS)); the first samples are NaN until the derivative estimator has seen
    enough of them."""
    if "_arrs" not in globals():
        raise ValueError(f"model {MODEL!r} has no ARRs")
    t, dt = _time(t)
    return _evaluate(_arrs, _ARRS_SLOTS, _ARRS_INTEGRANDS, t, _signals(y, u), dt,
                     _params(params))


def earrs(t, e, y, u=None, form="linear", params=None):
    """EARR residuals (n, len(ROWS)) from the output estimation error e = y - y_hat
    (n, len(OUTPUTS)), y and u: form "linear" (18) or "exact" (16)."""
    name = {"linear": "_earr_linear", "exact": "_earr_exact"}.get(form)
    if name is None:
        raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
    if name not in globals():
        raise ValueError(f"model {MODEL!r} has no {form} EARRs")
    t, dt = _time(t)
    slots = globals()[name.upper() + "_SLOTS"]
    integrands = globals()[name.upper() + "_INTEGRANDS"]
    return _evaluate(globals()[name], slots, integrands, t, _signals(y, u, e), dt,
                     _params(params))


def iearrs_window(t, e, window, params=None, y=None, u=None, form="linear"):
    """Sliding-window IEARRs over `window` samples (T = window * dt), from e
    (n, len(OUTPUTS)) -> (n, len(ROWS)); NaN until the window is full. form "linear" uses
    M3n (the linear EARR); "exact" uses M[0] and adds the window integral of the nonlinear
    term Psi(y) - Psi(y - e), so it needs y (and u)."""
    if "_window_weights" not in globals():
        raise ValueError(f"model {MODEL!r} has no IEARRs")
    if form not in ("linear", "exact"):
        raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
    t, dt = _time(t)
    e = _columns(e, len(OUTPUTS), "e", OUTPUTS, len(t))
    window = int(window)
    if window < 1:
        raise ValueError(f"window must be at least 1 sample, found {window}")
    P = _params(params)
    T = window * dt
    sigma = numpy.arange(window + 1) * dt
    grid = numpy.column_stack([sigma, numpy.full_like(sigma, T)])
    weight_kernel, boundary_kernel = (_window_weights, _window_boundary) if form == "linear" \
        else (_exact_window_weights, _exact_window_boundary)
    weights = weight_kernel(grid, P)
    boundary = boundary_kernel(numpy.array([[T]]), P)[0]
    out = numpy.zeros((len(t), len(ROWS)))
    for i in range(len(ROWS)):
        for j in range(len(OUTPUTS)):
            k = i * len(OUTPUTS) + j
            out[:, i] += window_integral(e[:, j], weights[:, k], dt) + boundary[k] * e[:, j]
    if form == "exact":
        if y is None:
            raise ValueError("the exact IEARR needs y")
        difference = _evaluate(_psi_difference, _PSI_DIFFERENCE_SLOTS,
                               _PSI_DIFFERENCE_INTEGRANDS, t, _signals(y, u, e), dt, P)
        kernels = _nonlinear_kernels(grid, P)
        for i in range(len(ROWS)):
            out[:, i] += window_integral(difference[:, i], kernels[:, i], dt)
    out[:window] = numpy.nan
    return out


def linear_part(params=None):
    """A (n, n), C (p, n), D (p, m) of the plant at the parameters."""
    values = _linear_part(numpy.zeros((1, 0)), _params(params))[0]
    n, p, m = len(STATES), len(OUTPUTS), len(INPUTS)
    matrices = {"A": numpy.zeros((n, n)), "C": numpy.zeros((p, n)), "D": numpy.zeros((p, m))}
    for (label, i, j), value in zip(_LINEAR_INDEX, values):
        matrices[label][i, j] = value
    return matrices["A"], matrices["C"], matrices["D"]


_NAN = float("nan")
_FLOAT = numpy.dtype(float)


def _blocks(x, width):
    """x (n, ...) cut into blocks of `width` rows, the last one padded with zeros:
    (blocks, width, ...)."""
    blocks = -(-len(x) // width)
    padded = numpy.zeros((blocks * width,) + x.shape[1:])
    padded[:len(x)] = x
    return padded.reshape((blocks, width) + x.shape[1:])


def _suffix_sums(blocks, axis):
    """Sums within each block from position s to the block's end along `axis`, added from
    the end, for s = 0 .. width - 1, and a last position of zeros (s = width)."""
    suffix = numpy.flip(numpy.cumsum(numpy.flip(blocks, axis), axis=axis), axis)
    shape = list(suffix.shape)
    shape[axis] = 1
    return numpy.concatenate([suffix, numpy.zeros(shape)], axis=axis)


def _dots(a, b, acc=0.0):
    """acc + sum_f a[f] b[f] over the first axis, added in order (as sum(map(mul, a, b))
    adds floats from zero in CPython 3.11; later versions compensate the round-off of
    sum(), which then differs from this in the last digits)."""
    for f in range(len(b)):
        acc = acc + a[f] * b[f]
    return acc


def _floats(values, shape):
    """A sample as a list of floats (a 1-D float array of the expected shape directly)."""
    if values.__class__ is numpy.ndarray and values.shape == shape and values.dtype is _FLOAT:
        return values.tolist()
    return numpy.asarray(values, dtype=float).reshape(-1).tolist()


def _point_or_array(point, kernel, values, params):
    """A kernel at one sample: floats first; a division by zero or an overflow of the floats
    is evaluated again by the array kernel, with numpy's rules (inf, NaN and a warning)."""
    try:
        return point(*values)
    except (ZeroDivisionError, OverflowError):
        return tuple(kernel(numpy.array([values], dtype=float).reshape(1, -1), params)[0])


def _region_rows():
    """REGION's rows as tuples of floats, with the containment tolerance of each."""
    if REGION is None:
        return None
    rows = [(tuple(g), b, 1e-9 * (abs(b) + sum(map(abs, g)) + 1e-300))
            for g, b in zip(REGION["G"], REGION["h"])]
    measured = [(tuple(w), rows[k][1], rows[k][2]) for k, w in REGION["measured"]]
    return rows, measured, numpy.array(REGION["G"]), numpy.array(REGION["h"])


def _in_region(x, yd, rows):
    """Whether the estimate x lies in the region (the projection then leaves it) and whether
    the measured outputs y - D u satisfy the rows they decide."""
    state_rows, measured, _, _ = rows
    scale = max(map(abs, x), default=0.0)
    inside = all(sum(map(_mul, g, x)) - b >= -t * (1.0 + scale) for g, b, t in state_rows)
    seen = all(sum(map(_mul, w, yd)) - b >= -t * (1.0 + max(map(abs, yd), default=0.0))
               for w, b, t in measured)
    return inside, seen


def _projected(x, rows):
    """x projected onto the region (the Euclidean projection: a clamp for a box)."""
    return project_polyhedron(x, rows[2], rows[3]).tolist()


class Detector:
    """A streaming fault detector: feed one sample (y, u) at a time with `step`, or a block of
    recorded samples with `run` (the same numbers; the two may be mixed).

    The observer x_hat' = A x_hat + B u + phi(x_hat, u) + L (y - C x_hat - D u) advances over
    each sample period by the exact discretisation of its linear part A - L C, with u, y and
    phi held over the period (Phi = exp((A - L C) dt), Gamma = its integral): stable for any
    dt when A - L C is (the constructor checks it: see `stability_problem`). Each step returns
    the output error e = y - C x_hat - D u of the sample, the EARRs (same derivative estimator
    as the batch `earrs`), J_L of the EARRs over the last `samples` samples (from sample t0),
    the sliding-window IEARRs over `window` samples in the detector's form (the exact form
    adds the window integral of Psi(y) - Psi(y - e)) and the alarms J_L > thresholds. J_L and
    the IEARR cost constant work per sample: each window is the end of one block of samples
    plus the start of the next, both summed within their block (the scheme of the batch
    `evaluation_function`), so nothing drifts however long the run. Per sample the detector
    computes with Python floats (numpy's per-call overhead dominates on a few values).
    """

    _chunk = 1 << 15  # samples `run` takes at a time (bounded memory; each continues the state)

    def __init__(self, dt=None, gain=None, params=None, x_hat0=None, samples=None, t0=None,
                 window=None, thresholds=None, form=None, calibration=None):
        if "_earr_linear" not in globals():
            raise ValueError(f"model {MODEL!r} has no EARRs")
        if form not in (None, "linear", "exact"):
            raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
        # defaults: the arguments, then a calibration file, then the model's detection section
        settings = dict(DETECTION, form="linear")
        if calibration is not None:
            record = load_calibration(calibration)
            settings.update({k: v for k, v in record.items()
                             if k in ("dt", "t0", "L_w", "T", "thresholds", "form")})
            if form is not None and form != settings["form"] and thresholds is None:
                raise ValueError(f"{calibration}: thresholds for the {settings['form']} form, "
                                 f"not the {form} form (calibrate with --form {form})")
        form = settings["form"] if form is None else form
        dt = settings["dt"] if dt is None else dt
        if dt is None:
            raise ValueError("dt is needed (argument, calibration or detection.dt)")
        samples = settings["L_w"] or 1000 if samples is None else samples
        t0 = settings["t0"] if t0 is None else t0
        if window is None and settings["T"]:
            window = int(round(settings["T"] / float(dt)))
        if x_hat0 is None:
            x_hat0 = settings.get("x_hat0")
        if thresholds is None:
            by_row = settings["thresholds"].get("earrs", {})
            if by_row:
                thresholds = [by_row.get(row, numpy.inf) for row in ROWS]
        dt = float(dt)
        if not (dt > 0 and numpy.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, found {dt}")
        self.params = _params(params)
        n, p = len(STATES), len(OUTPUTS)
        gain = OBSERVER_GAIN if gain is None else gain
        if gain is None:
            raise ValueError("no observer gain: give gain= or compile with an observer section")
        self.L = numpy.asarray(gain, dtype=float).reshape(n, p)
        self.A, self.C, self.D = linear_part(params)
        lyapunov = None if OBSERVER_P is None else numpy.array(OBSERVER_P, dtype=float)
        self.Phi, self.Gamma, unstable = stability_problem(self.A - self.L @ self.C, dt,
                                                           lyapunov, OBSERVER_BETA)
        if unstable is not None:
            raise ValueError(unstable)
        self.dt, self.samples, self.t0, self.form = dt, int(samples), int(t0), form
        self.k = 0  # samples taken
        self.x_hat = numpy.zeros(n) if x_hat0 is None else x_hat0
        # the observer in floats, one row per state over (x_hat, f(x_hat, u, t), y - D u):
        # x_hat <- (Phi - Gamma A) x_hat + Gamma f + Gamma L (y - D u), which is the update
        # Phi x_hat + Gamma (f - A x_hat + L (y - D u)) above
        self._advance = numpy.hstack([self.Phi - self.Gamma @ self.A, self.Gamma,
                                      self.Gamma @ self.L]).tolist()
        self._region_setup()
        self._outputs = self.C.tolist()
        self._feedthrough = self.D.tolist() if self.D.any() else None  # None: D u = 0
        self._f = _state_derivative_point(self.params)
        self._y_shape, self._u_shape = (p,), (len(INPUTS),)
        name = "_earr_" + form
        self._kernel = globals()[name]
        self._point = globals()[name + "_point"](self.params)
        self._slots = globals()[name.upper() + "_SLOTS"]
        self.thresholds = None if thresholds is None else numpy.asarray(thresholds, float)
        self.window = None if window is None else int(window)
        self._psi_slots, self._psi_point = (), None
        if self.window is not None:
            self._window_setup(form, dt, p)
        slots = self._slots + self._psi_slots
        if any(kind == "integral" for kind, _, _ in slots):
            raise ValueError(f"model {MODEL!r}: the detector cannot stream an EARR that holds "
                             "an integral")
        # the derivative estimator: the last `depth` samples of each signal, newest first
        self._depth = max([o for _, _, o in slots] + [0]) + 2
        sources = {**{name: (0, j) for j, name in enumerate(OUTPUTS)},
                   **{"e_" + name: (1, j) for j, name in enumerate(OUTPUTS)},
                   **{name: (2, j) for j, name in enumerate(SIGNAL_INPUTS)}}
        used = sorted({name for kind, name, _ in slots if kind == "signal"})
        unknown = [name for name in used if name not in sources]
        if unknown:
            raise ValueError(f"signal {unknown[0]!r} is needed but was not given")
        self._history = {name: _deque(maxlen=self._depth) for name in used}
        self._sources = [(name, self._history[name]) + sources[name] for name in used]
        self._clock = _deque([0.0], maxlen=1)  # the time slot: t = k dt, as the observer's
        self._plans = [self._plan(self._slots), self._plan(self._psi_slots)]
        # J_L: blocks of `samples` squares from sample t0 (values and NaN flags per row)
        rows = len(ROWS)
        self._j_block = []  # this block's rows: squares (NaN as 0), then NaN flags (0 or 1)
        self._j_prefix = [0.0] * (2 * rows)
        self._j_suffix = [(0.0,) * (2 * rows)] * (self.samples + 1)  # of the previous block
        self._j_previous = None  # the previous block's rows (an array), None before one
        self._j_clean = [0.0] * rows  # the flags of a row without NaN

    def _region_setup(self):
        """With an operating region (REGION), phi is evaluated at the estimate projected
        into it: x_hat <- Phi x_hat + Gamma (f(P x_hat) - A P x_hat + L (y - D u)), over
        (x_hat, f(P x_hat, u, t), P x_hat, y - D u); `outside` counts the samples whose
        estimate, or the measured outputs, left the region."""
        self._region = _region_rows()
        self.outside = 0
        if self._region is not None:
            self._advance = numpy.hstack([self.Phi, self.Gamma, -self.Gamma @ self.A,
                                          self.Gamma @ self.L]).tolist()

    def _window_setup(self, form, dt, p):
        """The sliding IEARR's tables: the weights w(q) = sum_m c[i, j, m] q^m (q = sigma / dt)
        of each window column, rewritten for the two parts of a window that starts in one
        block of W + 1 samples and ends in the next."""
        rows = len(ROWS)
        if self.window < 1 or "_window_poly" not in globals():
            raise ValueError("window needs at least 1 sample and a model with IEARRs")
        T = numpy.array([[self.window * dt]])
        if form == "exact":  # columns z = (e, Psi(y) - Psi(y - e) per row)
            if "_exact_window_poly" not in globals():
                raise ValueError(f"model {MODEL!r}: the exact sliding IEARR cannot be "
                                 "streamed (a weight is not a polynomial in sigma or the "
                                 "nonlinear term holds an integral); use form='linear'")
            degree, width = EXACT_WINDOW_DEGREE, p + rows
            c = _exact_window_poly(T, self.params)[0].reshape(rows, width, degree + 1)
            bound = _exact_window_boundary(T, self.params)[0].reshape(rows, p)
            self._psi_slots = _PSI_DIFFERENCE_SLOTS
            self._psi_point = _psi_difference_point(self.params)
            constant = () if self._psi_slots else _point_or_array(
                self._psi_point, _psi_difference, (), self.params)
            if constant and all(v == 0 for v in constant):  # a linear plant: Psi = 0
                width, c, self._psi_point = p, c[:, :p], None  # columns of zeros dropped
        else:  # columns z = e
            degree, width = WINDOW_DEGREE, p
            c = _window_poly(T, self.params)[0].reshape(rows, p, degree + 1)
            bound = _window_boundary(T, self.params)[0].reshape(rows, p)
        W = self.window
        powers = numpy.arange(degree + 1)
        c = c * (dt ** powers)  # in powers of q
        local = numpy.arange(W + 1, dtype=float)
        # the window ending at local index j of a block: local 0 .. j of this block, at
        # q = l + W - j, and l = j + 1 .. W of the previous one, at q = (W - j - 1) - (W - l)
        ahead, behind = W - local, W - local - 1
        binomial = [[float(_binomial(m, i)) for i in range(degree + 1)]
                    for m in range(degree + 1)]
        prefix = numpy.zeros((W + 1, degree + 1, degree + 1))
        suffix = numpy.zeros((W + 1, degree + 1, degree + 1))
        for m in range(degree + 1):
            for i in range(m + 1):
                prefix[:, m, i] = binomial[m][i] * ahead ** (m - i)
                suffix[:W, m, i] = binomial[m][i] * behind[:W] ** (m - i) * (-1.0) ** i
        # w(q) = sum_i H[j, row, i, column] l^i over each part; moments are flattened as
        # (i, column), index f = i * width + column
        Hp = numpy.einsum("rcm,jmi->jric", c, prefix).reshape(W + 1, rows, -1)
        Hs = numpy.einsum("rcm,jmi->jric", c, suffix).reshape(W + 1, rows, -1)
        self._Hp = numpy.ascontiguousarray(Hp.transpose(2, 1, 0))  # (f, row, j)
        self._Hs = numpy.ascontiguousarray(Hs.transpose(2, 1, 0))
        # the trapezoid's ends: -w(0) z[k - W] / 2 and -w(W) z[k] / 2, per row over
        # (z[k - W], z[k]); with dt and the boundary terms in e (the first p columns of z[k])
        last = 0.0
        for m in range(degree + 1):
            last = last + c[:, :, m] * float(W) ** m
        ends = numpy.hstack([-0.5 * c[:, :, 0], -0.5 * last])
        self._ends = dt * ends
        self._ends[:, width:width + p] += bound
        # per position j and row: the weights of (prefix moments, z[k - W], z[k])
        self._coefficients = numpy.concatenate(
            [dt * Hp, numpy.broadcast_to(self._ends, (W + 1, rows, 2 * width))],
            axis=2).tolist()
        # l^i for the prefix moments and (W - l)^i for the suffix ones, per (f, l)
        self._powers = numpy.repeat(local[None, :] ** powers[:, None], width, axis=0)
        self._reversed = numpy.repeat(ahead[None, :] ** powers[:, None], width, axis=0)
        self._power_rows = self._powers.T.tolist()
        # row i reads every output's error and its own nonlinear term
        self._reads = [tuple(range(p)) + ((p + i,) if width > p else ()) for i in range(rows)]
        self._width, self._degree1 = width, degree + 1
        self._z_block = [None] * (W + 1)  # raw columns z of this block
        self._z_flags = [False] * (W + 1)  # whether each holds a NaN
        self._z_previous = self._z_previous_flags = None  # of the previous block
        self._z_prefix = [0.0] * (width * (degree + 1))
        self._z_behind = [[0.0] * rows] * (W + 1)  # the previous block's part, by position
        self._dt_Hp, self._dt_Hs = dt * self._Hp, dt * self._Hs
        self._z_nans = [0] * width  # NaN samples per column in the last W + 1
        self._z_holds = False  # any of them

    @property
    def x_hat(self):
        """The observer's state estimate for the next sample."""
        return numpy.array(self._x)

    @x_hat.setter
    def x_hat(self, value):
        self._x = numpy.asarray(value, dtype=float).reshape(len(STATES)).tolist()

    def _plan(self, slots):
        """Per slot: (history, weights or None for the sample itself, the samples the
        estimate needs, dt^order)."""
        plan = []
        for kind, name, order in slots:
            if kind == "time":
                plan.append((self._clock, None, 1, 1.0))
            else:
                weights = tuple(backward_weights(order).tolist()) if order > 0 else None
                plan.append((self._history[name], weights, order + 2, self.dt ** order))
        return plan

    def _values(self, plan):
        """The slot values of this sample (the batch estimator's sums, in the order of the
        weights)."""
        if self.k + 1 >= self._depth:  # every estimate has its samples
            return [history[0] if weights is None else sum(map(_mul, history, weights)) / scale
                    for history, weights, _, scale in plan]
        k = self.k
        return [history[0] if weights is None else
                _NAN if k + 1 < span else sum(map(_mul, history, weights)) / scale
                for history, weights, span, scale in plan]

    def step(self, y, u=None):
        """Take one sample: y (len(OUTPUTS),), u (len(INPUTS),) -> a dict with e, r, J,
        alarm and (with a window) iearr."""
        y = _floats(y, self._y_shape)
        u = [] if u is None else _floats(u, self._u_shape)
        if len(y) != len(OUTPUTS):
            raise ValueError(f"y needs {len(OUTPUTS)} values ({', '.join(OUTPUTS)})")
        if len(u) != len(INPUTS):
            raise ValueError(f"u needs {len(INPUTS)} values ({', '.join(INPUTS)})")
        if not all(map(_math.isfinite, y + u)):
            raise ValueError("y and u must be finite")
        x, t = self._x, self.k * self.dt
        if self._feedthrough is None:
            e = [v - sum(map(_mul, row, x)) for v, row in zip(y, self._outputs)]
            yd = y
        else:
            du = [sum(map(_mul, row, u)) for row in self._feedthrough]
            e = [(v - sum(map(_mul, row, x))) - d for v, row, d in zip(y, self._outputs, du)]
            yd = [v - d for v, d in zip(y, du)]
        signals = (y, e, u)
        for _, history, source, j in self._sources:
            history.appendleft(signals[source][j])
        self._clock.append(t)
        values = self._values(self._plans[0])
        try:
            r = self._point(*values)
        except (ZeroDivisionError, OverflowError):
            r = _point_or_array(self._point, self._kernel, values, self.params)
        J = self._evaluation(r)
        result = {"e": numpy.array(e), "r": numpy.array(r, dtype=float), "J": numpy.array(J)}
        if self.window is not None:
            z = e
            if self._psi_point is not None:
                z = e + list(_point_or_array(self._psi_point, _psi_difference,
                                             self._values(self._plans[1]), self.params))
            result["iearr"] = numpy.array(self._iearr(z))
        if self.thresholds is not None:
            result["alarm"] = result["J"] > self.thresholds
        px = x
        if self._region is not None:  # phi at the estimate projected into the region
            inside, seen = _in_region(x, yd, self._region)
            result["outside"] = not (inside and seen)
            self.outside += result["outside"]
            px = x if inside else _projected(x, self._region)
        try:
            f = self._f(*px, *u, t)
        except (ZeroDivisionError, OverflowError):
            f = _point_or_array(self._f, _state_derivative, (*px, *u, t), self.params)
        state = (*x, *f, *yd) if self._region is None else (*x, *f, *px, *yd)
        self._x = [sum(map(_mul, row, state)) for row in self._advance]
        self.k += 1
        return result

    def _evaluation(self, r):
        """J_L of this sample: this block's sum so far plus the previous block's from the
        window's start."""
        k, L, rows = self.k, self.samples, len(ROWS)
        if k < self.t0:
            return [_NAN] * rows
        j = (k - self.t0) % L
        squares = [v * v * self.dt for v in r]
        total = sum(squares)
        if total == total:  # no NaN
            values = squares + self._j_clean
        else:
            values = [0.0 if s != s else s for s in squares] + [float(s != s) for s in squares]
        self._j_prefix = values if j == 0 else list(map(_add, self._j_prefix, values))
        self._j_block.append(values)
        J = [_NAN] * rows
        if k - self.t0 + 1 >= L:
            whole = list(map(_add, self._j_prefix, self._j_suffix[j + 1]))
            if any(whole[rows:]):
                J = [_math.sqrt(s) if m == 0 else _NAN for s, m in zip(whole, whole[rows:])]
            else:
                J = list(map(_math.sqrt, whole[:rows]))
        if j == L - 1:  # the block is complete: its suffix sums serve the next block
            self._j_previous = numpy.array(self._j_block)
            self._j_suffix = _suffix_sums(self._j_previous[None], 1)[0].tolist()
            self._j_block = []
        return J

    def _iearr(self, z):
        """The sliding IEARR from the window's columns z (e, then the nonlinear terms of the
        exact form): moments sum_l l^i z[l] of this block so far and sum_l (W - l)^i z[l] of
        the previous block from the window's start, weighted; NaN samples are counted (a
        row is NaN while its window holds one) and summed as zeros."""
        W, k, rows = self.window, self.k, len(ROWS)
        j = k % (W + 1)
        total = sum(z)
        nan = total != total and any(v != v for v in z)
        leaving = self._z_previous is not None and self._z_previous_flags[j]
        if nan or leaving:
            nans = self._z_nans
            for column, v in enumerate(z):
                nans[column] += v != v
            for column, v in enumerate(self._z_previous[j] if leaving else ()):
                nans[column] -= v != v
            self._z_holds = any(nans)
        self._z_block[j], self._z_flags[j] = z, nan
        z0 = [0.0 if v != v else v for v in z] if nan else z
        terms = map(_mul, self._power_rows[j], z0 * self._degree1)
        self._z_prefix = list(terms) if j == 0 else list(map(_add, self._z_prefix, terms))
        out = [_NAN] * rows
        if k >= W:
            first = self._z_block[0] if j == W else self._z_previous[j + 1]  # z[k - W]
            if self._z_holds:
                first = [0.0 if v != v else v for v in first]
            vector = self._z_prefix + first + z0
            for i, (weights, behind) in enumerate(zip(self._coefficients[j],
                                                      self._z_behind[j])):
                if self._z_holds and any(self._z_nans[c] for c in self._reads[i]):
                    continue
                out[i] = sum(map(_mul, weights, vector)) + behind
        if j == W:  # the block is complete: its suffix moments serve the next block
            self._z_previous, self._z_block = self._z_block, [None] * (W + 1)
            self._z_previous_flags, self._z_flags = self._z_flags, [False] * (W + 1)
            block = numpy.nan_to_num(numpy.array(self._z_previous, dtype=float), nan=0.0)
            self._z_behind = self._behind(self._suffix_moments(block.T[:, None, :])[:, 0])
        return out

    def _suffix_moments(self, blocks):
        """sum over l >= s of (W - l)^i z[l], s = 0 .. W + 1, for blocks (column, block, l)
        of the window columns (NaN as zero) -> (f, block, s)."""
        repeated = numpy.tile(blocks, (self._degree1, 1, 1))
        return _suffix_sums(repeated * self._reversed[:, None, :], 2)

    def _behind(self, suffix):
        """The previous block's part of each row's window integral at each position j of
        this block, from its suffix moments (f, s): dt sum_f Hs[f, row, j] suffix[f, j + 1]."""
        return [list(v) for v in zip(*(_dots(self._dt_Hs[:, i], suffix[:, 1:]).tolist()
                                       for i in range(len(ROWS))))]

    def run(self, y, u=None):
        """Take a block of recorded samples: y (n, len(OUTPUTS)), u (n, len(INPUTS)) -> a dict
        of arrays with one row per sample: e, r, J, alarm and (with a window) iearr, the
        numbers `step` gives sample by sample. Only the observer runs sample by sample; the
        rest is vectorised over the block. The detector continues from its state and keeps
        it: run(block1) then run(block2) is stepping through both."""
        y = _columns(y, len(OUTPUTS), "y", OUTPUTS)
        if INPUTS:
            if u is None:
                raise ValueError(f"u needs columns {', '.join(INPUTS)}")
            u = _columns(u, len(INPUTS), "u", INPUTS, len(y))
        else:
            u = numpy.zeros((len(y), 0))
        chunk = self._chunk
        parts = [self._run(y[s:s + chunk], u[s:s + chunk]) for s in range(0, len(y), chunk)]
        return {key: numpy.concatenate([part[key] for part in parts]) for key in parts[0]}

    def _run(self, y, u):
        n, K = len(y), self.k
        t = (K + numpy.arange(n)) * self.dt
        # what does not depend on x_hat first, over the block; then the observer, sample by
        # sample, keeping x_hat before each sample
        du, yd = None, y
        if self._feedthrough is not None:
            du = [_dots(row, u.T) for row in self._feedthrough]
            yd = numpy.column_stack([y[:, j] - d for j, d in enumerate(du)])
        states, x = self._trajectory(list(zip(*u.T.tolist(), t.tolist())),
                                     list(zip(*yd.T.tolist())))
        states = numpy.array(states).reshape(n, len(STATES)).T
        e = numpy.column_stack([y[:, j] - _dots(row, states)
                                for j, row in enumerate(self._outputs)])
        if self._feedthrough is not None:
            e = e - numpy.column_stack(du)
        # each signal with the samples before the block that the estimator needs
        signals = {}
        for name, history, source, j in self._sources:
            past = list(history)[::-1]
            signals[name] = (len(past), numpy.concatenate([past, (y, e, u)[source][:, j]]))
        r = self._kernel(self._block_columns(self._slots, signals, t, n), self.params)
        result = {"e": e, "r": r, "J": self._evaluation_block(r)}
        if self.window is not None:
            z = e
            if self._psi_point is not None:
                z = numpy.hstack([e, _psi_difference(
                    self._block_columns(self._psi_slots, signals, t, n), self.params)])
            result["iearr"] = self._iearr_block(z)
        if self.thresholds is not None:
            result["alarm"] = result["J"] > self.thresholds
        if self._region is not None:
            result["outside"] = numpy.array(self._flags, dtype=bool)
        # the state after the block
        self._x = x
        for name, history, _, _ in self._sources:
            history.extendleft(signals[name][1][-self._depth:].tolist())
        self.k += n
        return result

    def _trajectory(self, inputs, outputs):
        """x_hat before each sample of a block (flat) and after it, from (u, t) and y - D u
        per sample (tuples of floats: no containers for the garbage collector to track)."""
        if self._region is not None:
            return self._region_trajectory(inputs, outputs)
        x, f, advance, states = self._x, self._f, self._advance, []
        keep = states.extend
        try:
            for uk, yk in zip(inputs, outputs):
                state = (*x, *f(*x, *uk), *yk)
                keep(x)
                x = [sum(map(_mul, row, state)) for row in advance]
        except (ZeroDivisionError, OverflowError):  # from that sample on, with numpy's rules
            done = len(states) // max(len(x), 1)
            for uk, yk in zip(inputs[done:], outputs[done:]):
                state = (*x, *_point_or_array(f, _state_derivative, (*x, *uk), self.params),
                         *yk)
                keep(x)
                x = [sum(map(_mul, row, state)) for row in advance]
        return states, x

    def _region_trajectory(self, inputs, outputs):
        """`_trajectory` with phi at the projected estimate; the flags of the samples that
        left the region go to self._flags."""
        x, advance, states, flags = self._x, self._advance, [], []
        for uk, yk in zip(inputs, outputs):
            inside, seen = _in_region(x, yk, self._region)
            flags.append(not (inside and seen))
            px = x if inside else _projected(x, self._region)
            try:
                f = self._f(*px, *uk)
            except (ZeroDivisionError, OverflowError):
                f = _point_or_array(self._f, _state_derivative, (*px, *uk), self.params)
            states.extend(x)
            state = (*x, *f, *px, *yk)
            x = [sum(map(_mul, row, state)) for row in advance]
        self._flags = flags
        self.outside += sum(flags)
        return states, x

    def _block_columns(self, slots, signals, t, n):
        columns = []
        for kind, name, order in slots:
            if kind == "time":
                columns.append(t)
            else:
                before, values = signals[name]
                columns.append(causal_derivative(values, self.dt, order)[before:])
        return columns if columns else numpy.zeros((n, 0))

    def _evaluation_block(self, r):
        """J_L of a block (as `_evaluation` sample by sample), and the state after it."""
        n, K, L, rows = len(r), self.k, self.samples, len(ROWS)
        J = numpy.full((n, rows), numpy.nan)
        first = max(self.t0 - K, 0)  # the block's first row from t0 on
        if first >= n:
            return J
        squares = r[first:] * r[first:] * self.dt
        missing = numpy.isnan(squares)
        values = numpy.hstack([numpy.where(missing, 0.0, squares), missing.astype(float)])
        past = [] if self._j_previous is None else [self._j_previous]
        past.append(numpy.array(self._j_block, dtype=float).reshape(-1, 2 * rows))
        stored = numpy.concatenate(past + [values])  # from the start of a block
        before = len(stored) - len(values)
        blocks = _blocks(stored, L)
        prefix, suffix = numpy.cumsum(blocks, axis=1), _suffix_sums(blocks, 1)
        previous = numpy.concatenate([numpy.zeros_like(suffix[:1]), suffix[:-1]])
        b, j = numpy.divmod(before + numpy.arange(len(values)), L)
        whole = prefix[b, j] + previous[b, j + 1]
        full = (K + first + numpy.arange(len(values)) - self.t0 + 1 >= L)[:, None]
        with numpy.errstate(invalid="ignore"):
            J[first:] = numpy.where(full & (whole[:, rows:] == 0),
                                    numpy.sqrt(whole[:, :rows]), numpy.nan)
        complete, rest = divmod(len(stored), L)
        self._j_block = stored[complete * L:].tolist()
        if rest:
            self._j_prefix = prefix[complete, rest - 1].tolist()
        if complete:
            self._j_previous = stored[(complete - 1) * L:complete * L]
            self._j_suffix = suffix[complete - 1].tolist()
        return J

    def _iearr_block(self, z):
        """The sliding IEARR of a block (as `_iearr` sample by sample), and the state after."""
        n, K, W, rows = len(z), self.k, self.window, len(ROWS)
        B, width = W + 1, self._width
        past = [] if self._z_previous is None else list(self._z_previous)
        past += self._z_block[:K % B]
        raw = numpy.concatenate([numpy.array(past, dtype=float).reshape(-1, width), z])
        before = len(past)  # raw starts at the start of a block
        zeros = numpy.nan_to_num(raw, nan=0.0)
        blocks = numpy.ascontiguousarray(_blocks(zeros, B).transpose(2, 0, 1))  # (col, b, l)
        prefix = numpy.cumsum(numpy.tile(blocks, (self._degree1, 1, 1))
                              * self._powers[:, None, :], axis=2)  # (f, b, l)
        suffix = self._suffix_moments(blocks)  # (f, b, s)
        behind = numpy.zeros_like(prefix)  # at l: the previous block's from s = l + 1
        behind[:, 1:] = suffix[:, :-1, 1:]
        span = slice(before, before + n)
        first = numpy.concatenate([numpy.zeros((W, width)), zeros])[span].T  # z[k - W]
        last = zeros[span].T
        nans = numpy.concatenate([numpy.zeros((W + 1, width)),
                                  numpy.cumsum(numpy.isnan(raw), axis=0)])
        holds = nans[before + W + 1:before + W + 1 + n] - nans[span] > 0  # in the window
        ends = numpy.vstack([first, last])
        out = numpy.full((n, rows), numpy.nan)
        for i in range(rows):  # the sums of `_iearr`, in its order
            inside = _dots(self._dt_Hp[:, i], prefix).reshape(-1)[span]
            value = _dots(self._ends[i], ends, inside) + _dots(self._dt_Hs[:, i],
                                                                behind).reshape(-1)[span]
            valid = (K + numpy.arange(n) >= W) & ~holds[:, list(self._reads[i])].any(axis=1)
            out[valid, i] = value[valid]
        complete, rest = divmod(len(raw), B)
        flags = numpy.isnan(raw).any(axis=1).tolist()
        self._z_block = raw[complete * B:].tolist() + [None] * (B - rest)
        self._z_flags = flags[complete * B:] + [False] * (B - rest)
        if rest:
            self._z_prefix = prefix[:, complete, rest - 1].tolist()
        if complete:
            self._z_previous = raw[(complete - 1) * B:complete * B].tolist()
            self._z_previous_flags = flags[(complete - 1) * B:complete * B]
            self._z_behind = self._behind(suffix[:, complete - 1])
        self._z_nans = numpy.isnan(raw[-B:]).sum(axis=0).tolist()
        self._z_holds = any(self._z_nans)
        return out


def load_calibration(path):
    """Read a calibration file written by `bgc calibrate` for this model (same DIGEST)."""
    import json

    with open(path, encoding="utf-8") as handle:
        calibration = json.load(handle)
    if calibration.get("format") != "bgc-calibration/1":
        raise ValueError(f"{path}: not a bgc calibration file")
    if calibration.get("digest") != DIGEST:
        raise ValueError(f"{path}: calibrated for another model or version (digest "
                         f"{calibration.get('digest')}, this module {DIGEST})")
    return calibration


def _binomial(m, i):
    result = 1
    for j in range(i):
        result = result * (m - j) // (j + 1)
    return result


def iearrs_absolute(t, e, params=None):
    """The paper's IEARRs (47) in time from the first sample (linear form): e (n,
    len(OUTPUTS)) -> (n, len(ROWS)); each term is a coefficient times a repeated cumulative
    trapezoid integral of (t - t[0])^m e_j."""
    if "_absolute_coefficients" not in globals():
        raise ValueError(f"model {MODEL!r} has no IEARRs")
    t, dt = _time(t)
    e = _columns(e, len(OUTPUTS), "e", OUTPUTS, len(t))
    coefficients = _absolute_coefficients(numpy.zeros((1, 0)), _params(params))[0]
    local = t - t[0]
    out = numpy.zeros((len(t), len(ROWS)))
    for (row, output, integrations, power), coefficient in zip(_ABSOLUTE_TERMS, coefficients):
        values = local**power * e[:, output]
        for _ in range(integrations):
            values = cumulative_integral(values, dt)
        out[:, row] += coefficient * values
    return out


def alarms(J, thresholds):
    """Alarm flags: J_L (n, k) above the thresholds (k,); NaN samples raise no alarm."""
    J = numpy.asarray(J, dtype=float)
    thresholds = numpy.asarray(thresholds, dtype=float)
    if J.ndim != 2 or thresholds.shape != (J.shape[1],):
        raise ValueError(f"thresholds need shape ({J.shape[-1]},), found {thresholds.shape}")
    with numpy.errstate(invalid="ignore"):
        return numpy.nan_to_num(J, nan=-numpy.inf) > thresholds
'''
