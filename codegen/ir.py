"""The code-generation IR: what a residual module computes, apart from how it is printed.

:func:`residual_kernels` turns the plant, the diagnosis and the certified gain into one frozen
:class:`ResidualKernels` of groups, each present or absent as a whole: the plant's kernels,
the ARR table, the EARR tables, the sliding-window IEARR (linear and exact forms), the
absolute-time IEARR, the module's names and tables (:class:`ModuleInfo`) and the certified
observer gain. Kernels are :class:`~bgc.codegen.kernels.Kernel` values (after ``sympy.cse``);
:class:`SlotTable` says what each kernel slot reads. The printers
(:mod:`bgc.codegen.python_module`, :mod:`bgc.codegen.c_module`) and the in-process route
(:mod:`bgc.codegen.lambdified`) read this IR only; none of them reaches into the model.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sympy

from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.errors import ModelError, Problem
from bgc.bondgraph.model import TIME
from bgc.bondgraph.plant import Plant, slot_units
from bgc.bondgraph.residuals import IEARR, SIGMA, WINDOW

from .kernels import Kernel, kernel, signal_atoms
from .runtime import derivative_weights

#: The runtime files pasted verbatim into generated modules; their text enters every digest.
RUNTIMES = (
    Path(__file__).with_name("runtime.py"),
    Path(__file__).parent / "c_runtime" / "bgc_runtime.h",
    Path(__file__).parent / "c_runtime" / "bgc_runtime.c",
)

#: The sample step dt in a slot table's expressions (the noise margins' derivative weights).
STEP = sympy.Symbol("dt_step", positive=True)

#: The rows of a matrix of floats.
Rows = tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class SlotTable:
    """A kernel over sampled signals, and what each of its slots holds."""

    kernel: Kernel
    #: per slot: ("signal", name, order) | ("integral", k, 0) | ("time", "t", 0)
    sources: tuple[tuple[str, str, int], ...]
    #: integrands (kernels over their own signal slots), integrated by cumulative trapezoid
    integrands: tuple[SlotTable, ...] = ()


@dataclass(frozen=True)
class PlantKernels:
    """The plant: dx/dt and y over the slots (states, inputs[, t]), and its linear part."""

    state_derivative: Kernel
    outputs: Kernel
    #: the nonzero entries of A, C, D as a kernel without slots, in the order of linear_index
    linear_part: Kernel
    #: per entry: (matrix "A" | "C" | "D", row, column)
    linear_index: tuple[tuple[str, int, int], ...]
    #: the same entries as expressions in the parameters (before cse)
    linear_entries: tuple[sympy.Expr, ...]
    #: whether phi reads a state: else dx/dt - A x = f(0, u, t), and the observer's forcing
    #: does not depend on its estimate
    phi_reads_state: bool = True


@dataclass(frozen=True)
class EarrTables:
    """The EARRs, exact (16) and linear (18), over signals y, u and e_<output>."""

    exact: SlotTable
    linear: SlotTable


@dataclass(frozen=True)
class WindowIearr:
    """The sliding-window IEARR, linear form: weights and boundary coefficients."""

    weights: Kernel  #: rows x outputs weights in (sigma, T), flattened
    boundary: Kernel  #: the boundary coefficients in T, flattened
    #: coefficients c[i, j, m] of the weights as polynomials in sigma (slot T), and their
    #: degree: weight_ij(sigma) = sum_m c[i, j, m] sigma^m
    poly: Kernel
    degree: int


@dataclass(frozen=True)
class ExactWindowIearr:
    """The exact sliding-window IEARR: weights and boundary of sum_k M[k] e^(k), the kernels
    K(sigma) of the nonlinear term and its integrand Psi(y) - Psi(y - e) (a signal table)."""

    weights: Kernel
    boundary: Kernel
    kernels: Kernel
    psi_difference: SlotTable
    #: for the streaming detectors: the coefficients c[i, j, m] over the columns
    #: z = (e, Psi(y) - Psi(y - e)) (outputs, then one per row) as polynomials in sigma, and
    #: their degree; None when a weight or kernel is not a polynomial in sigma or the
    #: nonlinear term holds an integral
    poly: Kernel | None
    degree: int


@dataclass(frozen=True)
class AbsoluteIearr:
    """The paper's absolute-time IEARR (47): coefficients and (row, output, p, m) terms."""

    coefficients: Kernel
    terms: tuple[tuple[int, int, int, int], ...]


@dataclass(frozen=True)
class ArrThresholds:
    """The ARRs' adaptive thresholds a(t) (one column per ARR, then one noise margin m(t) per
    ARR) over signal slots and the sample step (slot ``("step", "dt", 0)``), and how each
    threshold bounds (``exact``, ``interval`` or ``none``: a(t) = inf, never an alarm)."""

    table: SlotTable
    methods: tuple[str, ...]


@dataclass(frozen=True)
class CertifiedGain:
    """The certified observer gain L (rows), the parameters it was synthesised for, and its
    certificate: the Lyapunov matrix P (rows) and decay rate beta, when known. The generated
    detectors accept the gain at a sample step dt when ``Phi' P Phi < exp(-2 beta dt) P``."""

    L: Rows
    parameters: Mapping[str, float]
    P: Rows | None = None
    beta: float | None = None

    @property
    def digest(self) -> str | None:
        """:func:`gain_digest` of the parameters."""
        return gain_digest(self.parameters)


@dataclass(frozen=True)
class ModuleInfo:
    """The names and constant tables of a module: what it is about, not what it computes."""

    name: str
    #: parameter name -> default value, in the model's order
    parameters: Mapping[str, float]
    #: parameter name -> unit, for the parameters with one
    units: Mapping[str, str]
    states: tuple[str, ...]
    inputs: tuple[str, ...]  #: the plant's inputs (columns of u of the plant kernels)
    outputs: tuple[str, ...]
    signal_inputs: tuple[str, ...]  #: the signals u of the residual tables
    arr_rows: tuple[str, ...]
    rows: tuple[str, ...]  #: EARR/IEARR rows
    slot_units: Mapping[str, Mapping[str, str]]
    #: the detector's defaults: the detection section and x_hat0 of the initial section
    detection: Mapping[str, object]
    #: the operating region of the states (see :func:`region_constant`), or None
    region: Mapping[str, object] | None
    #: :func:`model_digest` of the plant with the runtimes' text: what the code computes
    digest: str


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
    if any(STEP in e.free_symbols for e in body):
        slots.append(STEP)
        sources.append(("step", "dt", 0))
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


def _plant_kernels(plant: Plant, parameters: Collection[sympy.Symbol]) -> PlantKernels:
    equations = plant.equations
    index = tuple(
        (label, i, j)
        for label, matrix in (("A", plant.A), ("C", plant.C), ("D", plant.D))
        for (i, j) in sorted(matrix.entries)
    )
    entries = tuple(getattr(plant, label).entries[i, j] for label, i, j in index)
    return PlantKernels(
        state_derivative=_plant_kernel(
            "state_derivative", [equations.rates[s] for s in plant.states], plant, parameters
        ),
        outputs=_plant_kernel(
            "outputs", [equations.outputs[y] for y in plant.outputs], plant, parameters
        ),
        linear_part=kernel("linear_part", list(entries), [], parameters),
        linear_index=index,
        linear_entries=entries,
        phi_reads_state=any(sympy.sympify(e).free_symbols & set(plant.states) for e in plant.phi),
    )


@dataclass(frozen=True)
class DiagnosisKernels:
    """The groups of the IR that come from the diagnosis (each None when it lacks them)."""

    arrs: SlotTable | None = None
    earrs: EarrTables | None = None
    window: WindowIearr | None = None
    exact_window: ExactWindowIearr | None = None
    absolute: AbsoluteIearr | None = None
    arr_thresholds: ArrThresholds | None = None


@dataclass(frozen=True, kw_only=True)
class ResidualKernels(DiagnosisKernels):
    """The IR of a residual module; a group is None when the model lacks it."""

    info: ModuleInfo
    plant: PlantKernels
    gain: CertifiedGain | None = None


def diagnosis_kernels(
    diagnosis: Diagnosis | None, parameters: Collection[sympy.Symbol] | None = None
) -> DiagnosisKernels:
    """The ARR table, the EARR tables and the IEARR kernels of a diagnosis, shared by the
    printers and the in-process route; ``parameters`` defaults to the symbols of the model's
    parameters (a set: one for every kernel, so that each costs what its expressions cost)."""
    if diagnosis is None:
        return DiagnosisKernels()
    if parameters is None:
        model = diagnosis.arrs.model
        parameters = frozenset(model.symbols[p.name] for p in model.parameters)

    def k(name: str, expressions, slots) -> Kernel:
        return kernel(name, list(expressions), slots, parameters)

    arrs = earrs = window = exact_window = absolute = None
    if diagnosis.arrs.arrs:
        arrs = _table("arrs", [a.expression for a in diagnosis.arrs.arrs], parameters)
    rows = bool(diagnosis.form.rows)
    if diagnosis.earr is not None and rows:
        earrs = EarrTables(
            exact=_table("earr_exact", diagnosis.earr.exact, parameters),
            linear=_table("earr_linear", diagnosis.earr.linear, parameters),
        )
    integral = diagnosis.iearr
    if integral is not None and rows:
        weights = [w for f in integral.window for w in f.weights]
        coefficients, degree = _sigma_coefficients(weights)
        window = WindowIearr(
            weights=k("window_weights", weights, [SIGMA, WINDOW]),
            boundary=k(
                "window_boundary", (b for f in integral.window for b in f.boundary), [WINDOW]
            ),
            poly=k("window_poly", coefficients, [WINDOW]),
            degree=degree,
        )
        flat = [(row, term) for row, terms in enumerate(integral.absolute) for term in terms]
        absolute = AbsoluteIearr(
            coefficients=k("absolute_coefficients", (t.coefficient for _, t in flat), []),
            terms=tuple((row, t.output, t.integrations, t.t_power) for row, t in flat),
        )
    if integral is not None and diagnosis.earr is not None and rows:
        difference = _table("psi_difference", list(diagnosis.earr.psi_difference), parameters)
        poly, degree = None, 0
        if not difference.integrands:
            poly, degree = _exact_poly(integral, parameters)
        exact = integral.exact_window
        exact_window = ExactWindowIearr(
            weights=k(
                "exact_window_weights", (w for f in exact for w in f.weights), [SIGMA, WINDOW]
            ),
            boundary=k("exact_window_boundary", (b for f in exact for b in f.boundary), [WINDOW]),
            kernels=k("nonlinear_kernels", integral.kernels, [SIGMA, WINDOW]),
            psi_difference=difference,
            poly=poly,
            degree=degree,
        )
    return DiagnosisKernels(
        arrs, earrs, window, exact_window, absolute, _arr_thresholds(diagnosis, parameters)
    )


def _arr_thresholds(
    diagnosis: Diagnosis, parameters: Collection[sympy.Symbol]
) -> ArrThresholds | None:
    """The ARRs' adaptive thresholds and noise margins, when the model declares an uncertainty
    that an ARR reads or a noise margin (``detection.noise_k`` with a ``sigma_y``)."""
    thresholds = diagnosis.thresholds
    detection = diagnosis.arrs.model.sections.detection
    noise = {} if detection is None or not detection.noise_k else dict(detection.sigma_y)
    if not thresholds or not (any(a.parameters for a in thresholds) or any(noise.values())):
        return None
    estimator = dict(detection.derivative) if detection is not None else None
    k = detection.noise_k if detection is not None else 0.0
    bounds = [sympy.oo if a.threshold is None else a.threshold for a in thresholds]
    margins = [_noise_margin(a.sensitivities, noise, k, estimator) for a in thresholds]
    return ArrThresholds(
        _table("arr_thresholds", [*bounds, *margins], parameters),
        tuple(a.method for a in thresholds),
    )


def _noise_margin(
    sensitivities: Sequence[tuple[str, int, sympy.Expr]],
    sigma: Mapping[str, float],
    k: float,
    estimator: dict | None,
) -> sympy.Expr:
    """m = k sqrt(sum_j sigma_j^2 sum_l (sum_o s_jo w_o[l] / dt^o)^2): k times the norm of the
    ARR's weights on the noisy samples y_j[n - l] (s_jo = dr/dy_j^(o), w_o the estimator's
    weights of order o, the sample itself for o = 0), each output's scaled by its sigma."""
    total = sympy.S.Zero
    for name in sorted({n for n, _, _ in sensitivities}):
        if not sigma.get(name):
            continue
        terms = [(s, _weights(o, estimator), o) for n, o, s in sensitivities if n == name]
        for lag in range(max(len(w) for _, w, _ in terms)):
            weight = sum(
                (
                    sympy.Float(w[lag]) * s / STEP**o
                    for s, w, o in terms
                    if lag < len(w) and w[lag] != 0
                ),
                sympy.S.Zero,
            )
            total += sympy.Float(sigma[name] ** 2) * weight**2
    return sympy.Float(k) * sympy.sqrt(total) if total != 0 else sympy.S.Zero


def _weights(order: int, estimator: dict | None) -> np.ndarray:
    """The derivative estimator's weights on the samples, newest first (1 for order 0)."""
    return np.array([1.0]) if order == 0 else derivative_weights(order, estimator)


def residual_kernels(
    plant: Plant, diagnosis: Diagnosis | None, gain: CertifiedGain | None = None
) -> ResidualKernels:
    """Build the IR of a compiled model, with the certified observer ``gain`` if any."""
    model = plant.equations.model
    # one set for every kernel: each kernel then costs what its own expressions cost
    parameters = frozenset(model.symbols[p.name] for p in model.parameters)
    groups = diagnosis_kernels(diagnosis, parameters)
    check_derivative_degree(plant, groups)
    return ResidualKernels(
        info=module_info(plant, diagnosis),
        plant=_plant_kernels(plant, parameters),
        gain=gain,
        **vars(groups),
    )


def derivative_orders(groups: DiagnosisKernels) -> dict[str, int]:
    """The highest derivative order of a sampled signal that each residual function reads
    (its slot tables and their integrands), for the functions that read one."""

    def highest(table: SlotTable | None) -> int:
        if table is None:
            return 0
        orders = [o for kind, _, o in table.sources if kind == "signal"]
        return max([*orders, *(highest(i) for i in table.integrands), 0])

    earrs, exact = groups.earrs, groups.exact_window
    found = {
        "the ARRs": highest(groups.arrs),
        "the linear EARRs": highest(earrs.linear if earrs else None),
        "the exact EARRs": highest(earrs.exact if earrs else None),
        "the exact IEARRs' nonlinear term": highest(exact.psi_difference if exact else None),
    }
    return {what: order for what, order in found.items() if order > 0}


def check_derivative_degree(plant: Plant, groups: DiagnosisKernels) -> None:
    """Raise ModelError when the Savitzky-Golay degree of ``detection.derivative`` is below
    a derivative order the residuals read (its estimate would be zero)."""
    detection = plant.equations.model.sections.detection
    if detection is None or detection.derivative.get("method") != "savitzky-golay":
        return
    degree = int(detection.derivative["degree"])
    short = {what: order for what, order in derivative_orders(groups).items() if order > degree}
    if short:
        order = max(short.values())
        readers = ", ".join(f"{what} order {o}" for what, o in short.items())
        raise ModelError(
            [
                Problem(
                    plant.equations.model.file,
                    detection.derivative_line,
                    "detection.derivative.degree",
                    f"expected a degree of at least {order}, the highest derivative order "
                    f"the residuals read ({readers}), found {degree}",
                )
            ]
        )


def module_info(plant: Plant, diagnosis: Diagnosis | None) -> ModuleInfo:
    """The names, defaults and digest of the module of a compiled model."""
    model = plant.equations.model
    detection = _detection_defaults(plant)
    return ModuleInfo(
        name=model.name,
        parameters={p.name: p.value for p in model.parameters},
        units={p.name: p.unit for p in model.parameters if p.unit},
        states=tuple(s.name for s in plant.states),
        inputs=tuple(u.name for u in plant.inputs),
        outputs=tuple(plant.outputs),
        signal_inputs=(
            tuple(u.func.__name__ for u in diagnosis.arrs.inputs)
            if diagnosis
            else tuple(model.inputs)
        ),
        arr_rows=tuple(a.detector for a in diagnosis.arrs.arrs) if diagnosis else (),
        rows=tuple(diagnosis.form.rows) if diagnosis and diagnosis.earr is not None else (),
        slot_units=slot_units(plant),
        detection=detection,
        region=region_constant(plant),
        # the derivative estimator and the input hold are part of what the code computes
        # (thresholds depend on them)
        digest=hashlib.sha256(
            f"{model_digest(plant)} {runtime_version()} "
            f"{json.dumps(detection['derivative'], sort_keys=True)} "
            f"{detection['input_hold']}".encode()
        ).hexdigest(),
    )


def _sigma_coefficients(weights: Sequence[sympy.Expr]) -> tuple[list[sympy.Expr], int]:
    """The coefficients of polynomials in sigma, weight by weight in powers 0 .. degree, and
    their common degree; raises sympy.PolynomialError if a weight is not a polynomial."""
    polys = [sympy.Poly(w, SIGMA) for w in weights]
    degree = max((q.degree() for q in polys if not q.is_zero), default=0)
    return [q.coeff_monomial(SIGMA**m) for q in polys for m in range(degree + 1)], degree


def _exact_poly(integral: IEARR, parameters: Collection[sympy.Symbol]) -> tuple[Kernel | None, int]:
    """The exact window weights and kernels as polynomials in sigma (see ExactWindowIearr)."""
    rows = len(integral.exact_window)
    outputs = len(integral.exact_window[0].weights) if rows else 0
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


def runtime_version() -> str:
    """SHA-256 of the runtime files' text (:data:`RUNTIMES`): a new runtime, a new digest."""
    digest = hashlib.sha256()
    for path in RUNTIMES:
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _detection_defaults(plant: Plant) -> dict[str, object]:
    sections = plant.equations.model.sections
    detection, initial = sections.detection, sections.initial
    values: dict[str, object] = {"dt": None, "t0": 0, "L_w": None, "T": None, "margin": 1.0}
    values["thresholds"] = {}
    values["derivative"] = {"method": "backward"}
    values["input_hold"] = "foh"
    if detection is not None:
        values.update({key: getattr(detection, key) for key in ("dt", "t0", "L_w", "T", "margin")})
        values["thresholds"] = {k: dict(v) for k, v in sorted(detection.thresholds.items())}
        values["derivative"] = dict(detection.derivative)
        values["input_hold"] = detection.input_hold
    values["x_hat0"] = list(initial.x_hat) if initial is not None and initial.x_hat else None
    return values


def region_constant(plant: Plant) -> dict[str, object] | None:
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
