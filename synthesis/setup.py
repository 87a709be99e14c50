"""Bind a model's observer-design sections to its compiled plant.

:func:`observer_setup` turns the plant's sparse symbolic matrices into numbers (parameters at
their values), builds the fault and disturbance channels (``Q1``/``Q2``, ``D1``/``D2``) from
matrices or named entries, adds the channel of parameter uncertainty, and checks every
dimension against the plant. Problems in the sections raise one
:class:`~bgc.bondgraph.errors.ModelError` with their lines (exit 2, nothing written); a valid
model whose plant the observer cannot handle (``phi_y != 0``) raises
:class:`~bgc.bondgraph.errors.NoSolutionError` (exit 3, everything else written).

Named entries
-------------
``at: <source>``
    ``f`` is added to the source's value; the columns are ``d(x')/df`` and ``d(y)/df``
    (derived by compiling the bond graph again with the source's value plus ``f``; they must
    be constant).
``at: <detector>``
    ``f`` is added to that output: a unit column of ``Q2``.
``parameter: <p>``
    A component fault: ``p`` becomes ``p + dp``. To first order the equations change by
    ``dp * d(x', y)/dp``. When that is one constant direction times one signal,
    ``d(x', y)/dp = q * s(x, u)``, the column is ``q`` and the fault signal is
    ``f = dp * s`` (for the viscous friction ``B`` of the example, ``s = p_I_m/Jm``, the motor
    speed, and ``q = -1`` in the ``p_I_m`` row). Otherwise the fault enters as
    ``G_f(x, u) f`` with ``G_f = d(x', y)/dp`` and ``f = dp`` (a motor constant on a gyrator
    acts on two states, each through another one); the fault-sensitivity figures of the
    design need a constant column, so ``G_f`` is evaluated at the operating point
    (``observer.operating_point``, by default the initial state with ``u = 0``), and a note
    says so. A disturbance needs a constant direction (its bound ``mu`` is for a constant
    ``D1``), so such an entry is an error for ``disturbances`` (declare the parameter's
    ``uncertainty`` instead). The same holds for ``at: <source>`` when the source's value
    enters the equations through the state.

Parameter uncertainty
---------------------
A parameter with ``uncertainty`` ranges over ``[lo, hi]``, ``dp = p - value`` with
``|dp| <= r = max(hi - value, value - lo)``. The linear part then changes by
``dp * J_p z`` with ``z = [x; u]`` and ``J_p = d[A B; C D]/dp``. With the singular value
decomposition ``J_p = sum_i s_i u_i v_i^T`` this is ``sum_i (r s_i m_i u_i) w_i`` where
``m_i = sup |v_i^T z|`` over the declared ranges of the states and inputs
(``observer.ranges``) and ``w_i = (dp / r)(v_i^T z) / m_i`` has ``|w_i| <= 1``: each term is
a disturbance column ``r s_i m_i u_i`` (split into its state rows for ``D1`` and output rows for
``D2``) driven by a bounded signal. This is the norm-bounded form ``dA = M F N`` of Lemma 2
treated as a disturbance (ERRATA 19), not as extra Lipschitz coverage.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy

from bgc.bondgraph.elements import Family
from bgc.bondgraph.equations import source_fault_equations
from bgc.bondgraph.errors import ModelError, NoSolutionError, Problem
from bgc.bondgraph.intervals import lipschitz_bound
from bgc.bondgraph.model import TIME
from bgc.bondgraph.plant import Plant, SparseMatrix
from bgc.bondgraph.region import operating_region
from bgc.bondgraph.sections import CHANNEL_MATRICES, Channels, Entry, ObserverSpec

from .lmi import PlantData
from .observer import Settings

#: Keys of the observer section -> Settings fields.
SETTING_FIELDS = {
    "form": "form",
    "objective": "objective",
    "beta": "beta",
    "lambda": "lam",
    "margin": "margin",
    "strictness": "strictness",
    "gain_bound": "gain_bound",
    "solver": "solver",
    "band": "band",
    "max_lmi_rows": "max_lmi_rows",
    "least_norm": "least_norm",
}


@dataclass(frozen=True)
class Column:
    """One fault or disturbance column and where it came from."""

    name: str
    #: "matrix", "at" or "parameter" or "uncertainty".
    kind: str
    target: str | None
    #: The signal the column multiplies, in words (``f_B = dB * (p_I_m/Jm)``).
    signal: str
    state: tuple[float, ...]
    output: tuple[float, ...]
    #: The column G_f(x, u) as written in the equations: one expression per state row, then
    #: one per output row; empty for a matrix or uncertainty column (its numbers are all).
    direction: tuple[sympy.Expr, ...] = ()
    #: Where a direction that depends on the state or the inputs was evaluated to give
    #: ``state`` and ``output``: ``(x, u)``; None for a constant direction.
    evaluated_at: tuple[tuple[float, ...], tuple[float, ...]] | None = None


@dataclass(frozen=True)
class OperatingPoint:
    """Where state-dependent fault directions are evaluated, and where the point came from."""

    x: tuple[float, ...]
    u: tuple[float, ...]
    #: "observer.operating_point", "initial.x" or "zeros" (for x; u is 0 unless declared).
    source: str


@dataclass(frozen=True)
class ObserverSetup:
    """Everything the synthesis needs, in numbers, with the channels described."""

    data: PlantData
    settings: Settings
    faults: tuple[Column, ...]
    disturbances: tuple[Column, ...]
    x0: tuple[float, ...]
    x_hat0: tuple[float, ...]
    warnings: tuple[str, ...]
    operating_point: OperatingPoint | None = None
    #: What the reader should know about how the channels were built (not warnings): a
    #: direction evaluated at the operating point.
    notes: tuple[str, ...] = ()
    #: What each row of a column is: ``d/dt <state>`` for the state rows, then the outputs.
    row_names: tuple[str, ...] = ()
    #: The operating region over which the Lipschitz bounds (hence the guarantee) hold, in
    #: words (:meth:`bgc.bondgraph.region.Region.describe`); empty: they hold globally.
    region: tuple[str, ...] = ()
    #: The detection sample time (``detection.dt``), when the model declares one.
    dt: float | None = None


def _numeric(
    matrix: SparseMatrix, values: Mapping[sympy.Symbol, float], what: str, plant: Plant
) -> np.ndarray:
    rows = [f"d/dt {s}" for s in plant.states] if what in ("A", "G") else list(plant.outputs)
    columns = {"A": plant.states, "C": plant.states, "G": None}[what]
    out = np.zeros(matrix.shape)
    for (i, j), entry in matrix.entries.items():
        number = sympy.sympify(sympy.sympify(entry).xreplace(values))
        if not number.is_number:
            column = f" of {columns[j]}" if columns is not None else ""
            raise NoSolutionError(
                f"{what}[{i}, {j}] (the coefficient{column} in {rows[i]}) = "
                f"{entry} is not a number once the parameters have their "
                f"values"
            )
        out[i, j] = float(number)
    return out


def observer_setup(plant: Plant, overrides: Mapping[str, object] | None = None) -> ObserverSetup:
    """Bind the model's observer sections to the plant.

    Parameters
    ----------
    plant : Plant
        The compiled plant (its model carries the sections).
    overrides : mapping, optional
        Settings given on the command line (observer section key -> value), applied over the
        section's.

    Returns
    -------
    ObserverSetup

    Raises
    ------
    ModelError
        Dimensions or names in the sections that do not fit the plant (all at once).
    NoSolutionError
        A plant the observer cannot take (an output that is nonlinear in x).
    """
    model = plant.equations.model
    sections = model.sections
    spec = sections.observer or ObserverSpec({}, {}, {}, None)
    problems: list[Problem] = []

    def add(line: int | None, where: str, message: str) -> None:
        problems.append(Problem(model.file, line, where, message))

    nonlinear_outputs = [
        f"{name} = ... + {rest}"
        for name, rest in zip(plant.outputs, plant.phi_y, strict=True)
        if rest != 0
    ]
    if nonlinear_outputs:
        raise NoSolutionError(
            "the observer needs outputs linear in the states (y = C x + D u), but "
            + "; ".join(nonlinear_outputs)
            + " (phi_y != 0): measure a state-linear "
            "quantity or move the nonlinearity into the state equations"
        )
    values = model.parameter_values
    A = _numeric(plant.A, values, "A", plant)
    C = _numeric(plant.C, values, "C", plant)
    n, p = A.shape[0], C.shape[0]
    x0 = x_hat0 = (0.0,) * n
    sized = True
    if sections.initial is not None:
        for key in ("x", "x_hat"):
            vector = getattr(sections.initial, key)
            if vector is not None and len(vector) != n:
                add(
                    sections.initial.lines.get(key),
                    f"initial.{key}",
                    f"expected {n} values, one per state ({', '.join(map(str, plant.states))}),"
                    f" found {len(vector)}",
                )
                sized = False
        x0 = sections.initial.x or x0
        x_hat0 = sections.initial.x_hat or x_hat0
    point = _operating_point(plant, spec, x0 if sized else (0.0,) * n, add)
    notes: list[str] = []
    warnings: list[str] = []
    faults = _channel_columns(plant, sections.faults, add, point, notes, warnings)
    disturbances = _channel_columns(plant, sections.disturbances, add, point, notes, warnings)
    uncertain, uncertainty_warnings = _uncertainty_columns(plant, spec, add)
    warnings += uncertainty_warnings
    names = [*map(str, plant.states), *map(str, plant.inputs)]
    unknown = sorted(set(spec.ranges) - set(names))
    if unknown:
        add(
            spec.lines.get("ranges"),
            "observer.ranges",
            f"no state or input named {', '.join(unknown)}; expected some of {', '.join(names)}",
        )
    _, region_problems = operating_region(
        plant.states, plant.inputs, plant.equations.outputs, sections.observer, values, model.file
    )
    problems += region_problems
    disturbances = (*disturbances, *uncertain)
    given = {**spec.values, **(overrides or {})}
    if given.get("gain_bound") is not None and given.get("form", "dilated") not in (
        "direct",
        "structured",
    ):
        add(
            spec.lines.get("gain_bound"),
            "observer.gain_bound",
            f"a gain bound applies to the direct and structured forms, not to "
            f"'{given.get('form', 'dilated')}'",
        )
    if problems:
        raise ModelError(sorted(problems, key=lambda q: (q.line or 0, q.where)))
    settings = Settings(**{SETTING_FIELDS[k]: v for k, v in given.items()})
    nonlinearity = plant.nonlinearity
    G = _numeric(nonlinearity.G, values, "G", plant)
    H = np.zeros((len(nonlinearity.reads), n))
    for row, state in enumerate(nonlinearity.reads):
        H[row, state] = 1.0
    region = plant.region
    psi_bound = lipschitz_bound(
        list(nonlinearity.psi),
        [plant.states[i] for i in nonlinearity.reads],
        values,
        enclose=region.enclosure() if region is not None else None,
    ).bound
    data = PlantData(
        A=A,
        C=C,
        D1=_stack([c.state for c in disturbances], n),
        D2=_stack([c.output for c in disturbances], p),
        Q1=_stack([c.state for c in faults], n),
        Q2=_stack([c.output for c in faults], p),
        G=G,
        H=H,
        lipschitz=plant.lipschitz.bound,
        psi_lipschitz=psi_bound if nonlinearity.psi else 0.0,
    )
    dt = sections.detection.dt if sections.detection is not None else None
    return ObserverSetup(
        data,
        settings,
        faults,
        disturbances,
        x0,
        x_hat0,
        tuple(warnings),
        point,
        tuple(notes),
        tuple(_row_names(plant)),
        tuple(region.describe()) if region is not None else (),
        dt,
    )


def _operating_point(
    plant: Plant, spec: ObserverSpec, x0: tuple[float, ...], add
) -> OperatingPoint:
    """``observer.operating_point``, its sizes checked; x defaults to the initial state and
    u to zeros."""
    n, m = len(plant.states), len(plant.inputs)
    declared = spec.operating_point
    x, u = x0, (0.0,) * m
    source = (
        "initial.x"
        if plant.equations.model.sections.initial is not None
        and plant.equations.model.sections.initial.x is not None
        else "zeros"
    )
    if declared is not None:
        for key, vector, size, names, what in (
            ("x", declared.x, n, plant.states, "state"),
            ("u", declared.u, m, plant.inputs, "plant input"),
        ):
            if vector is not None and len(vector) != size:
                listing = f" ({', '.join(map(str, names))})" if size else ""
                add(
                    declared.lines.get(key) or declared.line,
                    f"observer.operating_point.{key}",
                    f"expected {size} values, one per {what}{listing}, found {len(vector)}",
                )
        if declared.x is not None and len(declared.x) == n:
            x, source = declared.x, "observer.operating_point"
        if declared.u is not None and len(declared.u) == m:
            u = declared.u
    return OperatingPoint(tuple(x), tuple(u), source)


def _stack(columns: Sequence[tuple[float, ...]], rows: int) -> np.ndarray:
    if not columns:
        return np.zeros((rows, 0))
    return np.array(columns, dtype=float).T.reshape(rows, len(columns))


def _channel_columns(
    plant: Plant,
    channels: Channels | None,
    add,
    point: OperatingPoint,
    notes: list[str],
    warnings: list[str],
) -> tuple[Column, ...]:
    if channels is None:
        return ()
    n, p = len(plant.states), len(plant.outputs)
    section = channels.section
    if channels.matrices:
        state_name, output_name = CHANNEL_MATRICES[section]
        state_m = channels.matrices.get(state_name)
        output_m = channels.matrices.get(output_name)
        ok = True
        for matrix, name, rows, what in (
            (state_m, state_name, n, "states"),
            (output_m, output_name, p, "outputs"),
        ):
            if matrix is not None and matrix.shape[0] != rows:
                listing = (
                    ", ".join(map(str, plant.states))
                    if what == "states"
                    else ", ".join(plant.outputs)
                )
                add(
                    matrix.line,
                    f"{section}.{name}",
                    f"expected {rows} rows, one per "
                    f"{what[:-1]} ({listing}), found {matrix.shape[0]}",
                )
                ok = False
        if not ok:
            return ()
        given = state_m or output_m
        assert given is not None
        width = given.shape[1]
        state_rows = np.array(state_m.rows) if state_m else np.zeros((n, width))
        output_rows = np.array(output_m.rows) if output_m else np.zeros((p, width))
        return tuple(
            _constant_column(
                f"{section[0]}{j + 1}",
                "matrix",
                None,
                f"{section[:-1]} {j + 1}",
                state_rows[:, j],
                output_rows[:, j],
            )
            for j in range(width)
        )
    at_sources = [
        e
        for e in channels.entries
        if e.at is not None and plant.equations.model.by_id[e.at].family is Family.SOURCE
    ]
    source_columns = (
        _source_columns(plant, at_sources, section, add, point, notes, warnings)
        if at_sources
        else {}
    )
    columns = []
    for entry in channels.entries:
        if entry.name in source_columns:
            columns.append(source_columns[entry.name])
        elif entry.at is not None and entry.at in plant.outputs:
            unit = tuple(sympy.Integer(int(name == entry.at)) for name in plant.outputs)
            columns.append(
                Column(
                    entry.name,
                    "at",
                    entry.at,
                    f"{entry.name} added to output {entry.at}",
                    (0.0,) * n,
                    tuple(map(float, unit)),
                    (sympy.Integer(0),) * n + unit,
                )
            )
        elif entry.parameter is not None:
            column = _parameter_column(plant, entry, section, add, point, notes, warnings)
            if column is not None:
                columns.append(column)
    return tuple(columns)


def _constant_column(
    name: str, kind: str, target: str | None, signal: str, state, output
) -> Column:
    """A column given by its numbers (a matrix column, an uncertainty direction), which are
    also its direction: ``direction`` is left empty."""
    return Column(name, kind, target, signal, tuple(map(float, state)), tuple(map(float, output)))


def _row_names(plant: Plant) -> list[str]:
    """What each row of a column is, in words: ``d/dt p_La`` for a state, the output's name."""
    return [*(f"d/dt {s}" for s in plant.states), *plant.outputs]


def _point_text(plant: Plant, point: OperatingPoint) -> str:
    def listing(names, values) -> str:
        return ", ".join(f"{name} = {value:g}" for name, value in zip(names, values, strict=True))

    where = {
        "observer.operating_point": "observer.operating_point",
        "initial.x": "the initial state initial.x",
        "zeros": "the zero state (no initial.x)",
    }[point.source]
    inputs = f"u: {listing(plant.inputs, point.u)}" if plant.inputs else "no inputs"
    return f"x: {listing(plant.states, point.x)} ({where}); {inputs}"


def _directed_column(
    plant: Plant,
    entry: Entry,
    section: str,
    kind: str,
    signal: str,
    direction: Sequence[sympy.Expr],
    describe: str,
    add,
    point: OperatingPoint,
    notes: list[str],
    warnings: list[str],
) -> Column | None:
    """The column of ``direction`` (one expression per state, then per output) at the
    parameters' values; a direction that depends on the state, the inputs or t is evaluated
    at the operating point (faults only: a disturbance needs a constant direction)."""
    model = plant.equations.model
    n = len(plant.states)
    target = entry.at if kind == "at" else entry.parameter
    variables = {*plant.states, *plant.inputs, TIME}
    names = _row_names(plant)
    varying = [f"{names[i]}: {d}" for i, d in enumerate(direction) if d.free_symbols & variables]
    if varying and section != "faults":
        add(
            entry.line,
            entry.name,
            f"{describe} acts along a direction that depends on the "
            f"state or the inputs ({'; '.join(varying)}); a disturbance needs a constant "
            f"direction (the bound mu holds for a constant D1, D2)"
            + (f": declare the uncertainty of '{target}' instead" if kind == "parameter" else ""),
        )
        return None
    at = {
        **model.parameter_values,
        **dict(zip(plant.states, point.x, strict=True)),
        **dict(zip(plant.inputs, point.u, strict=True)),
        TIME: 0,
    }
    numbers: list[float] = []
    bad = []
    for i, d in enumerate(direction):
        value = sympy.sympify(d.xreplace(at if varying else model.parameter_values))
        number = complex(value) if value.is_number else None
        if number is None or number.imag != 0 or not np.isfinite(number.real):
            bad.append(f"{names[i]}: {d} = {value}")
            numbers.append(0.0)
        else:
            numbers.append(float(number.real))
    if bad:
        add(
            entry.line,
            entry.name,
            f"{describe}: its direction is not a finite number "
            + (
                f"at the operating point ({_point_text(plant, point)})"
                if varying
                else "once the parameters have their values"
            )
            + f": {'; '.join(bad)}",
        )
        return None
    evaluated = None
    if varying:
        evaluated = (point.x, point.u)
        time = " and t = 0" if any(TIME in d.free_symbols for d in direction) else ""
        notes.append(
            f"fault {entry.name}: direction G_f(x, u) evaluated at the operating "
            f"point, {_point_text(plant, point)}{time}, for the fault sensitivity "
            f"(it depends on the state or the inputs: {'; '.join(varying)})"
        )
        if not any(numbers):
            warnings.append(
                f"fault {entry.name}: its direction is zero at the operating point "
                f"({_point_text(plant, point)}), so the fault-sensitivity figures "
                f"do not see it; declare observer.operating_point"
            )
    return Column(
        entry.name,
        kind,
        target,
        signal,
        tuple(numbers[:n]),
        tuple(numbers[n:]),
        tuple(direction),
        evaluated,
    )


def _source_columns(
    plant: Plant,
    entries: list[Entry],
    section: str,
    add,
    point: OperatingPoint,
    notes: list[str],
    warnings: list[str],
) -> dict[str, Column]:
    """Derive the equations again with ``value + f`` on each source and differentiate in f."""
    equations = source_fault_equations(
        plant.equations.model, [(e.name, e.at) for e in entries if e.at is not None]
    )
    symbols = {e.name: equations.model.symbols[e.name] for e in entries}
    expressions = [
        *(equations.rates[s] for s in equations.state_symbols),
        *equations.outputs.values(),
    ]
    zero = {s: 0 for s in symbols.values()}
    columns = {}
    for entry in entries:
        direction = [sympy.diff(e, symbols[entry.name]).xreplace(zero) for e in expressions]
        column = _directed_column(
            plant,
            entry,
            section,
            "at",
            f"{entry.name} added to the value of {entry.at}",
            direction,
            f"an additive fault on '{entry.at}'",
            add,
            point,
            notes,
            warnings,
        )
        if column is not None:
            columns[entry.name] = column
    return columns


def _parameter_column(
    plant: Plant,
    entry: Entry,
    section: str,
    add,
    point: OperatingPoint,
    notes: list[str],
    warnings: list[str],
) -> Column | None:
    model = plant.equations.model
    parameter = model.symbols[str(entry.parameter)]
    expressions = [
        *(plant.equations.rates[s] for s in plant.states),
        *plant.equations.outputs.values(),
    ]
    derivatives = [sympy.diff(e, parameter) for e in expressions]
    nonzero = [d for d in derivatives if d != 0]
    if not nonzero:
        add(
            entry.line,
            entry.name,
            f"parameter '{entry.parameter}' does not enter the state or output equations",
        )
        return None
    # one constant direction times one signal: d(x', y)/dp = q * s(x, u), f = dp * s
    _, signal = nonzero[0].as_coeff_Mul()
    variables = {*plant.states, *plant.inputs, TIME}
    ratios = [sympy.cancel(d / signal) for d in derivatives]
    describe = f"parameter '{entry.parameter}'"
    if not any(r.free_symbols & variables for r in ratios):
        return _directed_column(
            plant,
            entry,
            section,
            "parameter",
            f"{entry.name} = d{entry.parameter} * ({signal})",
            ratios,
            describe,
            add,
            point,
            notes,
            warnings,
        )
    # G_f(x, u) = d(x', y)/dp, f = dp
    return _directed_column(
        plant,
        entry,
        section,
        "parameter",
        f"{entry.name} = d{entry.parameter}",
        derivatives,
        describe,
        add,
        point,
        notes,
        warnings,
    )


def _uncertainty_columns(
    plant: Plant, spec: ObserverSpec, add
) -> tuple[tuple[Column, ...], list[str]]:
    model = plant.equations.model
    uncertain = [p for p in model.parameters if p.uncertainty is not None]
    if not uncertain:
        return (), []
    values = model.parameter_values
    names = [*map(str, plant.states), *map(str, plant.inputs)]
    n, m = len(plant.states), len(plant.inputs)
    columns: list[Column] = []
    warnings = []
    missing: set[str] = set()
    # the entries of [A B; C D] by the symbols they read, and the symbols of phi: each
    # parameter then visits only its own entries
    reading: dict[sympy.Symbol, list[tuple[int, int, sympy.Expr]]] = {}
    for matrix, row0, col0 in ((plant.A, 0, 0), (plant.B, 0, n), (plant.C, n, 0), (plant.D, n, n)):
        for (i, j), entry in matrix.entries.items():
            for symbol in sympy.sympify(entry).free_symbols:
                reading.setdefault(symbol, []).append((row0 + i, col0 + j, entry))
    in_phi = set().union(*(sympy.sympify(f).free_symbols for f in plant.phi), set())
    for parameter in uncertain:
        symbol = model.symbols[parameter.name]
        assert parameter.uncertainty is not None
        lo, hi = parameter.uncertainty
        radius = max(hi - parameter.value, parameter.value - lo)
        if radius == 0:
            continue
        jacobian = np.zeros((n + len(plant.outputs), n + m))
        for row, col, entry in reading.get(symbol, ()):
            derivative = sympy.sympify(sympy.diff(entry, symbol).xreplace(values))
            if derivative != 0:
                jacobian[row, col] = float(derivative)
        if symbol in in_phi:
            warnings.append(
                f"the uncertainty of '{parameter.name}' inside phi is not covered "
                f"(the observer evaluates phi at the nominal value)"
            )
        u_, s_, vt = np.linalg.svd(jacobian)
        for k, sigma in enumerate(s_):
            if sigma <= 1e-12 * max(s_[0], 1e-300):
                continue
            v = vt[k]
            used = [names[i] for i in np.flatnonzero(np.abs(v) > 1e-12)]
            absent = [name for name in used if name not in spec.ranges]
            if absent:
                missing.update(absent)
                continue
            centre = np.array([sum(spec.ranges.get(nm, (0, 0))) / 2 for nm in names])
            half = np.array(
                [
                    (spec.ranges.get(nm, (0, 0))[1] - spec.ranges.get(nm, (0, 0))[0]) / 2
                    for nm in names
                ]
            )
            sup = abs(v @ centre) + np.abs(v) @ half
            column = radius * sigma * sup * u_[:, k]
            sign = 1.0 if column[np.argmax(np.abs(column))] >= 0 else -1.0
            columns.append(
                _constant_column(
                    f"unc_{parameter.name}_{k + 1}",
                    "uncertainty",
                    parameter.name,
                    f"(d{parameter.name}/{radius:.6g}) * ({_combination(v * sign, names)}) / "
                    f"{sup:.6g}, |.| <= 1",
                    sign * column[:n],
                    sign * column[n:],
                )
            )
    if missing:
        line = spec.line or model.sections.lines.get("observer")
        add(
            spec.lines.get("ranges", line),
            "observer.ranges",
            f"parameter uncertainty needs the ranges of {', '.join(sorted(missing))} "
            f"(observer: {{ranges: {{name: [lo, hi]}}}}); known states and inputs: "
            f"{', '.join(names)}",
        )
        return (), warnings
    return tuple(columns), warnings


def _combination(vector: np.ndarray, names: Sequence[str]) -> str:
    terms = [
        f"{value:+.6g}*{name}"
        for value, name in zip(vector, names, strict=True)
        if abs(value) > 1e-12
    ]
    text = " ".join(terms)
    return text[1:] if text.startswith("+") else text
