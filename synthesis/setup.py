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
    ``dp * d(x', y)/dp``, which must be one direction times one signal,
    ``d(x', y)/dp = q * s(x, u)``: the column is ``q`` and the fault signal is
    ``f = dp * s`` (for the viscous friction ``B`` of the example, ``s = p_I_m/Jm``, the motor
    speed, and ``q = -1`` in the ``p_I_m`` row).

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
from dataclasses import dataclass, replace

import numpy as np
import sympy

from bgc.bondgraph.causality import assign_causality
from bgc.bondgraph.elements import Family
from bgc.bondgraph.equations import state_equations
from bgc.bondgraph.errors import ModelError, NoSolutionError, Problem
from bgc.bondgraph.intervals import lipschitz_bound
from bgc.bondgraph.model import TIME
from bgc.bondgraph.plant import Plant, SparseMatrix
from bgc.bondgraph.sections import CHANNEL_MATRICES, Channels, Entry, ObserverSpec

from .lmi import PlantData
from .observer import Settings

#: Keys of the observer section -> Settings fields.
SETTING_FIELDS = {"form": "form", "objective": "objective", "beta": "beta", "lambda": "lam",
                  "margin": "margin", "strictness": "strictness", "gain_bound": "gain_bound",
                  "solver": "solver", "band": "band", "max_lmi_rows": "max_lmi_rows"}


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


def _numeric(matrix: SparseMatrix, values: Mapping[sympy.Symbol, float], what: str
             ) -> np.ndarray:
    out = np.zeros(matrix.shape)
    for (i, j), entry in matrix.entries.items():
        number = sympy.sympify(sympy.sympify(entry).xreplace(values))
        if not number.is_number:
            raise NoSolutionError(f"{what}[{i}, {j}] = {entry} is not a number once the "
                                  f"parameters have their values")
        out[i, j] = float(number)
    return out


def observer_setup(plant: Plant, overrides: Mapping[str, object] | None = None
                   ) -> ObserverSetup:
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

    nonlinear_outputs = [f"{name} = ... + {rest}" for name, rest in
                         zip(plant.outputs, plant.phi_y, strict=True) if rest != 0]
    if nonlinear_outputs:
        raise NoSolutionError(
            "the observer needs outputs linear in the states (y = C x + D u), but "
            + "; ".join(nonlinear_outputs) + " (phi_y != 0): measure a state-linear "
            "quantity or move the nonlinearity into the state equations")
    values = model.parameter_values
    A = _numeric(plant.A, values, "A")
    C = _numeric(plant.C, values, "C")
    n, p = A.shape[0], C.shape[0]
    faults = _channel_columns(plant, sections.faults, add)
    disturbances = _channel_columns(plant, sections.disturbances, add)
    uncertain, warnings = _uncertainty_columns(plant, spec, add)
    names = [*map(str, plant.states), *map(str, plant.inputs)]
    unknown = sorted(set(spec.ranges) - set(names))
    if unknown:
        add(spec.lines.get("ranges"), "observer.ranges",
            f"no state or input named {', '.join(unknown)}; expected some of {', '.join(names)}")
    disturbances = (*disturbances, *uncertain)
    x0 = x_hat0 = (0.0,) * n
    if sections.initial is not None:
        for key in ("x", "x_hat"):
            vector = getattr(sections.initial, key)
            if vector is not None and len(vector) != n:
                add(sections.initial.lines.get(key), f"initial.{key}",
                    f"expected {n} values, one per state ({', '.join(map(str, plant.states))}),"
                    f" found {len(vector)}")
        x0 = sections.initial.x or x0
        x_hat0 = sections.initial.x_hat or x_hat0
    given = {**spec.values, **(overrides or {})}
    if given.get("gain_bound") is not None and given.get("form", "dilated") not in (
            "direct", "structured"):
        add(spec.lines.get("gain_bound"), "observer.gain_bound",
            f"a gain bound applies to the direct and structured forms, not to "
            f"'{given.get('form', 'dilated')}'")
    if problems:
        raise ModelError(sorted(problems, key=lambda q: (q.line or 0, q.where)))
    settings = Settings(**{SETTING_FIELDS[k]: v for k, v in given.items()})
    nonlinearity = plant.nonlinearity
    G = _numeric(nonlinearity.G, values, "G")
    H = np.zeros((len(nonlinearity.reads), n))
    for row, state in enumerate(nonlinearity.reads):
        H[row, state] = 1.0
    psi_bound = lipschitz_bound(list(nonlinearity.psi),
                                [plant.states[i] for i in nonlinearity.reads], values).bound
    data = PlantData(
        A=A, C=C,
        D1=_stack([c.state for c in disturbances], n), D2=_stack([c.output for c in
                                                                  disturbances], p),
        Q1=_stack([c.state for c in faults], n), Q2=_stack([c.output for c in faults], p),
        G=G, H=H, lipschitz=plant.lipschitz.bound,
        psi_lipschitz=psi_bound if nonlinearity.psi else 0.0,
    )
    return ObserverSetup(data, settings, faults, disturbances, x0, x_hat0, tuple(warnings))


def _stack(columns: Sequence[tuple[float, ...]], rows: int) -> np.ndarray:
    if not columns:
        return np.zeros((rows, 0))
    return np.array(columns, dtype=float).T.reshape(rows, len(columns))


def _channel_columns(plant: Plant, channels: Channels | None, add) -> tuple[Column, ...]:
    if channels is None:
        return ()
    n, p = len(plant.states), len(plant.outputs)
    section = channels.section
    if channels.matrices:
        state_name, output_name = CHANNEL_MATRICES[section]
        state_m = channels.matrices.get(state_name)
        output_m = channels.matrices.get(output_name)
        ok = True
        for matrix, name, rows, what in ((state_m, state_name, n, "states"),
                                         (output_m, output_name, p, "outputs")):
            if matrix is not None and matrix.shape[0] != rows:
                listing = ", ".join(map(str, plant.states)) if what == "states" \
                    else ", ".join(plant.outputs)
                add(matrix.line, f"{section}.{name}", f"expected {rows} rows, one per "
                    f"{what[:-1]} ({listing}), found {matrix.shape[0]}")
                ok = False
        if not ok:
            return ()
        given = state_m or output_m
        assert given is not None
        width = given.shape[1]
        state_rows = np.array(state_m.rows) if state_m else np.zeros((n, width))
        output_rows = np.array(output_m.rows) if output_m else np.zeros((p, width))
        return tuple(Column(f"{section[0]}{j + 1}", "matrix", None,
                            f"{section[:-1]} {j + 1}", tuple(map(float, state_rows[:, j])),
                            tuple(map(float, output_rows[:, j]))) for j in range(width))
    at_sources = [e for e in channels.entries
                  if e.at is not None and plant.equations.model.by_id[e.at].family
                  is Family.SOURCE]
    source_columns = _source_columns(plant, at_sources, add) if at_sources else {}
    columns = []
    for entry in channels.entries:
        if entry.name in source_columns:
            columns.append(source_columns[entry.name])
        elif entry.at is not None and entry.at in plant.outputs:
            output = [0.0] * p
            output[plant.outputs.index(entry.at)] = 1.0
            columns.append(Column(entry.name, "at", entry.at, f"{entry.name} added to output "
                                  f"{entry.at}", (0.0,) * n, tuple(output)))
        elif entry.parameter is not None:
            column = _parameter_column(plant, entry, section, add)
            if column is not None:
                columns.append(column)
    return tuple(columns)


def _source_columns(plant: Plant, entries: list[Entry], add) -> dict[str, Column]:
    """Compile the graph again with ``value + f`` on each source and differentiate in f."""
    model = plant.equations.model
    symbols = {e.name: sympy.Symbol(e.name, real=True) for e in entries}
    elements = []
    for element in model.elements:
        hit = [e for e in entries if e.at == element.id]
        if hit:
            key = "effort" if "effort" in element.attrs else "flow"
            value = element.attrs[key]
            assert isinstance(value, sympy.Expr)
            attrs = {**element.attrs, key: value + sympy.Add(*(symbols[e.name] for e in hit))}
            element = replace(element, attrs=attrs)
        elements.append(element)
    perturbed = replace(model, elements=tuple(elements),
                        inputs=(*model.inputs, *symbols),
                        symbols={**model.symbols, **symbols})
    equations = state_equations(perturbed, assign_causality(perturbed))
    values = {**model.parameter_values, **{s: 0 for s in symbols.values()}}
    variables = {*plant.states, *plant.inputs, TIME, *symbols.values()}
    columns = {}
    for entry in entries:
        f = symbols[entry.name]
        state: list[float] = []
        output: list[float] = []
        varying: list[str] = []
        for where, expressions, out in (("x'", [equations.rates[s] for s in
                                                equations.state_symbols], state),
                                        ("y", list(equations.outputs.values()), output)):
            for i, expression in enumerate(expressions):
                derivative = sympy.diff(expression, f)
                if derivative.free_symbols & variables:
                    varying.append(f"{where}[{i}]: {derivative}")
                out.append(float(derivative.xreplace(values)) if not
                           derivative.free_symbols & variables else 0.0)
        if varying:
            add(entry.line, entry.name, f"an additive fault on '{entry.at}' enters the "
                f"equations nonlinearly ({'; '.join(varying)}); it has no constant column")
            continue
        columns[entry.name] = Column(entry.name, "at", entry.at,
                                   f"{entry.name} added to the value of {entry.at}",
                                   tuple(state), tuple(output))
    return columns


def _parameter_column(plant: Plant, entry: Entry, section: str, add) -> Column | None:
    model = plant.equations.model
    parameter = model.symbols[str(entry.parameter)]
    expressions = [*(plant.equations.rates[s] for s in plant.states),
                   *plant.equations.outputs.values()]
    derivatives = [sympy.diff(e, parameter) for e in expressions]
    nonzero = [(i, d) for i, d in enumerate(derivatives) if d != 0]
    if not nonzero:
        add(entry.line, entry.name, f"parameter '{entry.parameter}' does not enter the state "
                                    f"or output equations")
        return None
    _, signal = nonzero[0][1].as_coeff_Mul()
    variables = {*plant.states, *plant.inputs, TIME}
    values = model.parameter_values
    direction = []
    bad = []
    for i, d in enumerate(derivatives):
        ratio = sympy.cancel(d / signal)
        if ratio.free_symbols & variables:
            bad.append(f"{i}: {d}")
        number = sympy.sympify(ratio.xreplace(values))
        direction.append(float(number) if number.is_number else 0.0)
    if bad:
        add(entry.line, entry.name, f"parameter '{entry.parameter}' acts along a direction "
            f"that depends on the state (d/d{entry.parameter} of the equations: "
            f"{'; '.join(bad)}), not one column times one signal")
        return None
    n = len(plant.states)
    return Column(entry.name, "parameter", entry.parameter,
                  f"{entry.name} = d{entry.parameter} * ({signal})",
                  tuple(direction[:n]), tuple(direction[n:]))


def _uncertainty_columns(plant: Plant, spec: ObserverSpec, add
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
    for matrix, row0, col0 in ((plant.A, 0, 0), (plant.B, 0, n), (plant.C, n, 0),
                               (plant.D, n, n)):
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
            warnings.append(f"the uncertainty of '{parameter.name}' inside phi is not covered "
                            f"(the observer evaluates phi at the nominal value)")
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
            half = np.array([(spec.ranges.get(nm, (0, 0))[1] - spec.ranges.get(nm, (0, 0))[0])
                             / 2 for nm in names])
            sup = abs(v @ centre) + np.abs(v) @ half
            column = radius * sigma * sup * u_[:, k]
            sign = 1.0 if column[np.argmax(np.abs(column))] >= 0 else -1.0
            columns.append(Column(
                f"unc_{parameter.name}_{k + 1}", "uncertainty", parameter.name,
                f"(d{parameter.name}/{radius:.6g}) * ({_combination(v * sign, names)}) / "
                f"{sup:.6g}, |.| <= 1", tuple(map(float, sign * column[:n])),
                tuple(map(float, sign * column[n:]))))
    if missing:
        line = spec.line or model.sections.lines.get("observer")
        add(spec.lines.get("ranges", line), "observer.ranges",
            f"parameter uncertainty needs the ranges of {', '.join(sorted(missing))} "
            f"(observer: {{ranges: {{name: [lo, hi]}}}}); known states and inputs: "
            f"{', '.join(names)}")
        return (), warnings
    return tuple(columns), warnings


def _combination(vector: np.ndarray, names: Sequence[str]) -> str:
    terms = [f"{value:+.6g}*{name}" for value, name in zip(vector, names, strict=True)
             if abs(value) > 1e-12]
    text = " ".join(terms)
    return text[1:] if text.startswith("+") else text
