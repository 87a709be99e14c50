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


def _table(name: str, expressions: Sequence[sympy.Expr],
           parameters: Collection[sympy.Symbol]) -> SlotTable:
    """A kernel over signal slots (and integrals of signal expressions) of ``expressions``."""
    integrals = sorted({i for e in expressions for i in e.atoms(sympy.Integral)},
                       key=sympy.default_sort_key)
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
    integrands = tuple(_table(f"{name}_integrand{k}", [i.function], parameters)
                       for k, i in enumerate(integrals))
    return SlotTable(kernel(name, body, slots, parameters), tuple(sources), integrands)


def _plant_kernel(name: str, expressions: Sequence[sympy.Expr], plant: Plant,
                  parameters: Collection[sympy.Symbol]) -> Kernel:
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
    derivative = _plant_kernel("state_derivative", [equations.rates[s] for s in plant.states],
                               plant, parameters)
    outputs = _plant_kernel("outputs", [equations.outputs[y] for y in plant.outputs], plant,
                            parameters)
    arrs = exact = linear = weights = boundary = None
    if diagnosis is not None and diagnosis.arrs.arrs:
        arrs = _table("arrs", [a.expression for a in diagnosis.arrs.arrs], parameters)
    has_rows = diagnosis is not None and bool(diagnosis.form.rows)
    if diagnosis is not None and diagnosis.earr is not None and has_rows:
        exact = _table("earr_exact", diagnosis.earr.exact, parameters)
        linear = _table("earr_linear", diagnosis.earr.linear, parameters)
    if diagnosis is not None and diagnosis.iearr is not None and has_rows:
        forms = diagnosis.iearr.window
        weights = kernel("window_weights", [w for f in forms for w in f.weights],
                         [SIGMA, WINDOW], parameters)
        boundary = kernel("window_boundary", [b for f in forms for b in f.boundary],
                          [WINDOW], parameters)
    index = tuple((label, i, j) for label, matrix in (("A", plant.A), ("C", plant.C),
                                                       ("D", plant.D))
                  for (i, j) in sorted(matrix.entries))
    linear_part = kernel("linear_part", [getattr(plant, label).entries[i, j]
                                         for label, i, j in index], [], parameters)
    poly = None
    degree = 0
    if weights is not None and diagnosis is not None and diagnosis.iearr is not None:
        coefficients, degree = _sigma_coefficients(
            [w for f in diagnosis.iearr.window for w in f.weights])
        poly = kernel("window_poly", coefficients, [WINDOW], parameters)
    absolute = None
    terms: tuple[tuple[int, int, int, int], ...] = ()
    if diagnosis is not None and diagnosis.iearr is not None and has_rows:
        flat = [(row, term) for row, row_terms in enumerate(diagnosis.iearr.absolute)
                for term in row_terms]
        terms = tuple((row, t.output, t.integrations, t.t_power) for row, t in flat)
        absolute = kernel("absolute_coefficients", [t.coefficient for _, t in flat], [],
                          parameters)
    exact_weights = exact_boundary = nonlinear = difference = None
    if diagnosis is not None and diagnosis.iearr is not None and diagnosis.earr is not None \
            and has_rows:
        integral = diagnosis.iearr
        exact_weights = kernel("exact_window_weights", [w for f in integral.exact_window
                                                        for w in f.weights], [SIGMA, WINDOW],
                               parameters)
        exact_boundary = kernel("exact_window_boundary", [b for f in integral.exact_window
                                                          for b in f.boundary], [WINDOW],
                                parameters)
        nonlinear = kernel("nonlinear_kernels", list(integral.kernels), [SIGMA, WINDOW],
                           parameters)
        difference = _table("psi_difference", list(diagnosis.earr.psi_difference), parameters)
    exact_poly, exact_degree = None, 0
    if exact_weights is not None and difference is not None and not difference.integrands \
            and diagnosis is not None and diagnosis.iearr is not None:
        exact_poly, exact_degree = _exact_poly(diagnosis, len(plant.outputs), parameters)
    return ResidualKernels(plant, diagnosis, derivative, outputs, arrs, exact, linear,
                           weights, boundary, linear_part, index, poly, degree, absolute, terms,
                           exact_weights, exact_boundary, nonlinear, difference,
                           model_digest(plant), exact_poly, exact_degree)


def _sigma_coefficients(weights: Sequence[sympy.Expr]) -> tuple[list[sympy.Expr], int]:
    """The coefficients of polynomials in sigma, weight by weight in powers 0 .. degree, and
    their common degree; raises sympy.PolynomialError if a weight is not a polynomial."""
    polys = [sympy.Poly(w, SIGMA) for w in weights]
    degree = max((q.degree() for q in polys if not q.is_zero), default=0)
    return [q.coeff_monomial(SIGMA**m) for q in polys for m in range(degree + 1)], degree


def _exact_poly(diagnosis: Diagnosis, outputs: int, parameters: Collection[sympy.Symbol]
                ) -> tuple[Kernel | None, int]:
    """The exact window weights and kernels as polynomials in sigma (see ResidualKernels)."""
    integral = diagnosis.iearr
    assert integral is not None
    rows = len(integral.exact_window)
    weights = [w for i, f in enumerate(integral.exact_window)  # per (row, column of z)
               for w in (*f.weights, *(integral.kernels[i] if q == i else sympy.S.Zero
                                       for q in range(rows)))]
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
_PRINT = ExpressionPrinter("python", _Printer({"fully_qualified_modules": True,
                                               "allow_unknown_functions": False}).doprint)


def _kernel_source(k: Kernel) -> list[str]:
    rename = _names(k)
    lines = [f"def _{k.name}(S, P):",
             f'    """Kernel {k.name}: S is an (n, slots) array or a list of slot columns; P maps',
             '    parameter names."""',
             "    if isinstance(S, numpy.ndarray):",
             "        n, S = S.shape[0], S.T",
             "    else:",
             "        n = len(S[0]) if len(S) else 1"]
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


def _table_source(table: SlotTable) -> list[str]:
    lines: list[str] = []
    for integrand in table.integrands:
        lines += [*_table_source(integrand), ""]
    lines += _kernel_source(table.kernel)
    pairs = "".join(f"(_{i.kernel.name}, _{i.kernel.name.upper()}_SLOTS), "
                    for i in table.integrands)
    name = table.kernel.name.upper()
    lines += ["", f"_{name}_SLOTS = {table.sources!r}", f"_{name}_INTEGRANDS = ({pairs})"]
    return lines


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
    for expression in (*(equations.rates[s] for s in plant.states),
                       *(equations.outputs[y] for y in plant.outputs)):
        _structure(sympy.sympify(expression), text)
        text.append(";")
    parameters = json.dumps({p.name: p.value for p in equations.model.parameters},
                            sort_keys=True)
    content = f"{len(plant.states)} {len(plant.outputs)} {' '.join(text)} {parameters}"
    return hashlib.sha256(content.encode("utf-8")).hexdigest()


def _detection_defaults(plant: Plant) -> dict[str, object]:
    sections = plant.equations.model.sections
    detection = sections.detection
    initial = sections.initial
    values: dict[str, object] = {"dt": None, "t0": 0, "L_w": None, "T": None, "margin": 1.0,
                                 "thresholds": {}}
    if detection is not None:
        values.update(dt=detection.dt, t0=detection.t0, L_w=detection.L_w, T=detection.T,
                      margin=detection.margin,
                      thresholds={k: dict(v) for k, v in sorted(detection.thresholds.items())})
    values["x_hat0"] = list(initial.x_hat) if initial is not None and initial.x_hat else None
    return values


def python_module(ir: ResidualKernels, gain: Sequence[Sequence[float]] | None = None,
                  gain_parameters: Mapping[str, float] | None = None) -> str:
    """The text of ``<name>_residuals.py``."""
    plant = ir.plant
    model = plant.equations.model
    diagnosis = ir.diagnosis
    runtime = RUNTIME.read_text(encoding="utf-8")
    runtime = runtime[runtime.index("from collections.abc"):]  # drop its docstring and future
    parameters = {p.name: p.value for p in model.parameters}
    units = {p.name: p.unit for p in model.parameters if p.unit}
    slots = slot_units(plant)
    names = tuple(s.name for s in plant.states)
    arr_rows = tuple(a.detector for a in diagnosis.arrs.arrs) if diagnosis else ()
    rows = tuple(diagnosis.form.rows) if diagnosis and diagnosis.earr is not None else ()
    outputs = tuple(plant.outputs)
    inputs = tuple(u.name for u in plant.inputs)
    signal_inputs = tuple(u.func.__name__ for u in diagnosis.arrs.inputs) if diagnosis \
        else tuple(model.inputs)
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
        f"OBSERVER_GAIN = {tuple(tuple(float(v) for v in r) for r in gain) if gain else None!r}",
        f"GAIN_PARAMETERS = {dict(gain_parameters) if gain_parameters else None!r}",
        f"GAIN_DIGEST = {gain_digest(gain_parameters)!r}",
        f"WINDOW_DEGREE = {ir.window_degree}",
        f"EXACT_WINDOW_DEGREE = {ir.exact_degree}",
        f"DETECTION = {_detection_defaults(plant)!r}",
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
    for window_kernel in (ir.window_weights, ir.window_boundary, ir.linear_part,
                          ir.window_poly, ir.absolute, ir.exact_weights, ir.exact_boundary,
                          ir.nonlinear_kernels, ir.exact_poly):
        if window_kernel is not None:
            lines += [*_kernel_source(window_kernel), "", ""]
    if ir.psi_difference is not None:
        lines += [*_table_source(ir.psi_difference), "", ""]
    lines.append(WRAPPERS)
    return "\n".join(lines).rstrip() + "\n"


# The fixed part of every module: argument checks and the public functions. It reads the
# names defined above; a kernel that the model lacks is absent and its function says so.
WRAPPERS = '''# --- public functions ---

import warnings as _warnings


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


class Detector:
    """A streaming fault detector: feed one sample (y, u) at a time with `step`.

    The observer x_hat' = A x_hat + B u + phi(x_hat, u) + L (y - C x_hat - D u) advances over
    each sample period by the exact discretisation of its linear part A - L C, with u, y and
    phi held over the period (Phi = exp((A - L C) dt), Gamma = its integral): stable for any
    dt when A - L C is (the constructor checks the spectral radius of Phi). Each step returns
    the output error e = y - C x_hat - D u of the sample, the EARRs (same derivative estimator
    as the batch `earrs`), J_L of the EARRs over the last `samples` samples (from sample t0),
    the sliding-window IEARRs over `window` samples in the detector's form (the exact form
    adds the window integral of Psi(y) - Psi(y - e); constant work per sample: running
    moments, re-synchronised from the stored window every `window` samples) and the alarms
    J_L > thresholds.
    """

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
        self.Phi, self.Gamma = discretise(self.A - self.L @ self.C, dt)
        radius = float(numpy.abs(numpy.linalg.eigvals(self.Phi)).max()) if n else 0.0
        if radius >= 1:
            raise ValueError(f"the observer is not stable at dt = {dt}: spectral radius of "
                             f"exp((A - L C) dt) is {radius}")
        self.dt, self.samples, self.t0, self.form = dt, int(samples), int(t0), form
        self.x_hat = numpy.zeros(n) if x_hat0 is None else numpy.asarray(x_hat0, float).copy()
        name = "_earr_" + form
        self._kernel = globals()[name]
        self._slots = globals()[name.upper() + "_SLOTS"]
        streams_psi = form == "exact" and window is not None
        slots = self._slots + (_PSI_DIFFERENCE_SLOTS if streams_psi and
                               "_exact_window_poly" in globals() else ())
        self._depth = max([o for _, _, o in slots] + [0]) + 2
        self._weights = {o: backward_weights(o) for _, _, o in slots if o > 0}
        self._history = {}
        self.k = 0
        self._squares = numpy.zeros((max(self.samples, 1), len(ROWS)))
        self._sum = numpy.zeros(len(ROWS))
        self._nans = numpy.zeros(len(ROWS), dtype=int)
        self.thresholds = None if thresholds is None else numpy.asarray(thresholds, float)
        self.window = None if window is None else int(window)
        if self.window is not None:
            if self.window < 1 or "_window_poly" not in globals():
                raise ValueError("window needs at least 1 sample and a model with IEARRs")
            T = numpy.array([[self.window * dt]])
            if form == "exact":  # columns z = (e, Psi(y) - Psi(y - e) per row)
                if "_exact_window_poly" not in globals():
                    raise ValueError(f"model {MODEL!r}: the exact sliding IEARR cannot be "
                                     "streamed (a weight is not a polynomial in sigma or the "
                                     "nonlinear term holds an integral); use form='linear'")
                degree, width = EXACT_WINDOW_DEGREE, p + len(ROWS)
                c = _exact_window_poly(T, self.params)[0].reshape(len(ROWS), width, degree + 1)
                self._bound = _exact_window_boundary(T, self.params)[0].reshape(len(ROWS), p)
            else:  # columns z = e
                degree, width = WINDOW_DEGREE, p
                c = _window_poly(T, self.params)[0].reshape(len(ROWS), p, degree + 1)
                self._bound = _window_boundary(T, self.params)[0].reshape(len(ROWS), p)
            self._c = c * (dt ** numpy.arange(degree + 1))  # in powers of q = sigma / dt
            # row i reads every output's error and its own nonlinear term
            self._reads = numpy.hstack([numpy.ones((len(ROWS), p), dtype=bool),
                                        numpy.eye(len(ROWS), dtype=bool)])[:, :width]
            self._ring = numpy.zeros((self.window + 1, width))
            self._ring_nans = numpy.zeros(width, dtype=int)  # NaN samples per column
            self._moments = numpy.zeros((degree + 1, width))
            self._binomial = numpy.array([[_binomial(m, i) * (-1.0) ** (m - i)
                                           for i in range(degree + 1)]
                                          for m in range(degree + 1)])
            exponents = numpy.arange(degree + 1)
            self._powers = numpy.arange(self.window + 1)[:, None] ** exponents[None, :]
            self._top = (self.window + 1.0) ** exponents
            self._last = float(self.window) ** exponents
            self._first_only = exponents == 0

    def _push(self, name, value):
        buffer = self._history.get(name)
        if buffer is None:
            buffer = self._history[name] = numpy.full(self._depth, numpy.nan)
        buffer[1:] = buffer[:-1]
        buffer[0] = value

    def _slot(self, name, order, kind="signal"):
        if kind == "time":  # t = k dt from the first sample, as the observer's
            return self.k * self.dt
        buffer = self._history[name]
        if order == 0:
            return buffer[0]
        weights = self._weights[order]
        if self.k + 1 < len(weights):
            return numpy.nan
        return float(weights @ buffer[:len(weights)]) / self.dt**order

    def step(self, y, u=None):
        """Take one sample: y (len(OUTPUTS),), u (len(INPUTS),) -> a dict with e, r, J,
        alarm and (with a window) iearr."""
        n, p = len(STATES), len(OUTPUTS)
        y = numpy.asarray(y, dtype=float).reshape(p)
        u = numpy.zeros(0) if u is None else numpy.asarray(u, dtype=float).reshape(-1)
        if u.shape != (len(INPUTS),):
            raise ValueError(f"u needs {len(INPUTS)} values ({', '.join(INPUTS)})")
        if not (numpy.all(numpy.isfinite(y)) and numpy.all(numpy.isfinite(u))):
            raise ValueError("y and u must be finite")
        e = y - self.C @ self.x_hat - self.D @ u
        for j, name in enumerate(OUTPUTS):
            self._push(name, y[j])
            self._push("e_" + name, e[j])
        for j, name in enumerate(SIGNAL_INPUTS):
            self._push(name, u[j])
        S = numpy.array([[self._slot(name, order, kind) for kind, name, order in self._slots]])
        r = self._kernel(S.reshape(1, -1), self.params)[0]
        J = self._evaluation(r)
        result = {"e": e, "r": r, "J": J}
        if self.window is not None:
            z = e
            if self.form == "exact":
                D = numpy.array([[self._slot(name, order, kind)
                                  for kind, name, order in _PSI_DIFFERENCE_SLOTS]])
                z = numpy.concatenate([e, _psi_difference(D.reshape(1, -1), self.params)[0]])
            result["iearr"] = self._iearr(z, e)
        if self.thresholds is not None:
            result["alarm"] = numpy.nan_to_num(J, nan=-numpy.inf) > self.thresholds
        now = numpy.array([self.k * self.dt])  # time from the first sample, as in C
        rest = state_derivative(self.x_hat[None, :], u[None, :] if INPUTS else None,
                                self.params, t=now)[0] - self.A @ self.x_hat
        self.x_hat = self.Phi @ self.x_hat + self.Gamma @ (rest + self.L @ (y - self.D @ u))
        self.k += 1
        return result

    def _evaluation(self, r):
        k = self.k
        if k < self.t0:
            return numpy.full(len(ROWS), numpy.nan)
        slot = (k - self.t0) % self.samples
        square = r * r * self.dt
        new_nan, old_nan = numpy.isnan(square), numpy.isnan(self._squares[slot])
        self._sum += numpy.where(new_nan, 0.0, square) - numpy.where(
            old_nan, 0.0, self._squares[slot])
        self._nans += new_nan.astype(int) - old_nan.astype(int)  # NaN squares in the window
        self._squares[slot] = square
        if slot == self.samples - 1:  # re-synchronise: no drift from round-off
            self._sum = numpy.where(numpy.isnan(self._squares), 0.0, self._squares).sum(axis=0)
        if k - self.t0 + 1 < self.samples:
            return numpy.full(len(ROWS), numpy.nan)
        J = numpy.sqrt(numpy.maximum(self._sum, 0.0))
        J[self._nans > 0] = numpy.nan
        return J

    def _iearr(self, z, e):
        """The sliding IEARR from the window's columns z (e, then the nonlinear terms of
        the exact form): running moments S_m = sum_q q^m z[k - W + q], NaN samples counted
        (a row is NaN while its window holds one) and summed as zeros."""
        W, k = self.window, self.k
        oldest = self._ring[k % (W + 1)].copy()  # z[k - W - 1] once the ring is full
        self._ring[k % (W + 1)] = z
        self._ring_nans += numpy.isnan(z).astype(int) - numpy.isnan(oldest).astype(int)
        z, oldest = numpy.nan_to_num(z, nan=0.0), numpy.nan_to_num(oldest, nan=0.0)
        if k < W:
            return numpy.full(len(ROWS), numpy.nan)
        if k == W or (k - W) % W == 0:
            ordered = numpy.roll(self._ring, -((k + 1) % (W + 1)), axis=0)  # q = 0 .. W
            self._moments = self._powers.T @ numpy.nan_to_num(ordered, nan=0.0)
        else:
            # S_m(k) from S_i(k - 1): shift q by one, drop z[k - W - 1], add z[k]
            shifted = self._moments - numpy.outer(self._first_only, oldest) \
                + numpy.outer(self._top, z)
            self._moments = self._binomial @ shifted
        first = numpy.nan_to_num(self._ring[(k + 1) % (W + 1)], nan=0.0)  # z[k - W]
        ends = 0.5 * (numpy.outer(self._first_only, first) + numpy.outer(self._last, z))
        trapezoid = self._moments - ends  # sum_q tau_q q^m z[k - W + q]
        out = numpy.einsum("ijm,mj->i", self._c, trapezoid) * self.dt + self._bound @ e
        out[(self._reads & (self._ring_nans > 0)[None, :]).any(axis=1)] = numpy.nan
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
