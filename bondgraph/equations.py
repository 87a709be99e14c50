"""Symbolic state equations of a causal bond graph.

:func:`state_equations` follows the causal order fixed by
:func:`~bgc.bondgraph.causality.assign_causality`: every element contributes its
constitutive relations oriented by causality, the relations are resolved by
substitution (:mod:`bgc.bondgraph.resolve`), dependent storage (derivative
causality) is eliminated by solving for the state derivatives, and the
displacement and momentum signals that are needed become states unless the
junction structure makes them a constant combination of other states.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import sympy

from .causality import CausalAssignment, assign_causality
from .elements import Assign, AssignRate, Family, NotInvertibleError, Port, Rate, Relation
from .errors import ModelError, NoSolutionError, Problem
from .model import TIME, Element, Model
from .resolve import Loop, resolve, solve_linear


@dataclass(frozen=True)
class Offset:
    """A signal that is a combination of states plus an integration constant."""

    signal: str
    detector: str
    combination: sympy.Expr
    parameter: str
    value: float


@dataclass(frozen=True)
class InputDerivative:
    """A derivative of an input that the equations need (from dependent storage)."""

    symbol: sympy.Symbol
    input: str
    order: int


@dataclass(frozen=True)
class StateInfo:
    """Where a state comes from."""

    name: str
    kind: str  # "p" (momentum of I), "q" (displacement of C) or "signal"
    element: str  # storage element, or the detector of the signal
    physical: str  # what it is, in words


@dataclass(frozen=True, eq=False)
class Equations:
    """The symbolic equations of a compiled bond graph.

    Attributes
    ----------
    model, causality
        The inputs of this stage.
    states : tuple of StateInfo
        Ordered: storage in integral causality (file order), then signal states.
    rates : mapping of Symbol to Expr
        ``d/dt state = rate`` in terms of states, inputs, input derivatives, ``t``.
    outputs : mapping of str to Expr
        Detector id -> the measured quantity, in the same terms.
    signals : mapping of str to Expr
        Named signal -> its expression in the same terms.
    efforts, flows : mapping of int to Expr
        Every power bond's effort and flow.
    dependent : mapping of str to Expr
        Storage in derivative causality -> its (eliminated) state as an expression.
    offsets : tuple of Offset
    input_derivatives : tuple of InputDerivative
        Every input derivative the equations use (states, outputs, bond variables).
    loops : tuple of Loop
        Algebraic loops that were solved.
    warnings : tuple of str
    """

    model: Model
    causality: CausalAssignment
    states: tuple[StateInfo, ...]
    state_symbols: tuple[sympy.Symbol, ...]
    rates: Mapping[sympy.Symbol, sympy.Expr]
    outputs: Mapping[str, sympy.Expr]
    signals: Mapping[str, sympy.Expr]
    efforts: Mapping[int, sympy.Expr]
    flows: Mapping[int, sympy.Expr]
    dependent: Mapping[str, sympy.Expr]
    offsets: tuple[Offset, ...]
    input_derivatives: tuple[InputDerivative, ...]
    loops: tuple[Loop, ...]
    warnings: tuple[str, ...]

    @property
    def input_symbols(self) -> tuple[sympy.Symbol, ...]:
        """The plant's inputs: the model's, then the input derivatives that the state or
        output equations use."""
        used = set().union(
            *(e.free_symbols for e in (*self.rates.values(), *self.outputs.values()))
        )
        return (
            *(self.model.symbols[u] for u in self.model.inputs),
            *(d.symbol for d in self.input_derivatives if d.symbol in used),
        )


def effort_symbol(bond: int) -> sympy.Symbol:
    """The internal symbol of a bond's effort (not a valid model name)."""
    return sympy.Symbol(f"e[{bond}]", real=True)


def flow_symbol(bond: int) -> sympy.Symbol:
    """The internal symbol of a bond's flow (not a valid model name)."""
    return sympy.Symbol(f"f[{bond}]", real=True)


def rate_symbol(state: sympy.Symbol) -> sympy.Symbol:
    """The internal symbol for ``d/dt state`` before the state derivatives are solved."""
    return sympy.Symbol(f"der({state.name})", real=True)


def state_symbol(element: Element) -> sympy.Symbol:
    """``p_<id>`` for an I, ``q_<id>`` for a C."""
    return sympy.Symbol(f"{element.type.state_prefix}_{element.id}", real=True)


def _ports(model: Model, causality: CausalAssignment, element: Element) -> list[Port]:
    return [
        Port(
            b.index,
            effort_symbol(b.index),
            flow_symbol(b.index),
            causality.effort_in(b.index, element.id),
            1 if b.head == element.id else -1,
        )
        for b in model.power_bonds_of(element.id)
    ]


def element_relations(model: Model, causality: CausalAssignment) -> list[Relation]:
    """Every element's constitutive relations, oriented by causality (file order).

    Raises
    ------
    ModelError
        When a law would have to be inverted and has no unique real inverse.
    """
    relations: list[Relation] = []
    problems = []
    for element in model.elements:
        if element.family is Family.DETECTOR or element.type.equations is None:
            continue
        state = state_symbol(element) if element.family is Family.STORAGE else None
        try:
            relations += element.type.equations(
                element.id, element.attrs, _ports(model, causality, element), state
            )
        except NotInvertibleError as exc:
            law = exc.law
            problems.append(
                Problem(
                    model.file,
                    element.line,
                    f"elements.{element.id}",
                    f"its causality needs {law.input} from {law.output}, but the law "
                    f"{law.output} = {_law_text(law)} has no unique real inverse"
                    + (
                        "; write it as the inverse law"
                        if element.family is Family.RESISTOR
                        else "; give a law with a unique inverse or change the causality"
                    ),
                )
            )
    if problems:
        raise ModelError(problems)
    return relations


def _law_text(law) -> str:
    return str(law.expression.xreplace({law.variable: sympy.Symbol(law.input)}))


def common_variable(model: Model, causality: CausalAssignment, junction: str) -> sympy.Symbol:
    """The common flow of a 1-junction or common effort of a 0-junction."""
    element = model.by_id[junction]
    bonds = model.power_bonds_of(junction)
    if element.type.name == "1":
        strong = next(b for b in bonds if not causality.effort_in(b.index, junction))
        return flow_symbol(strong.index)
    strong = next(b for b in bonds if causality.effort_in(b.index, junction))
    return effort_symbol(strong.index)


def _linear_terms(expression: sympy.Expr) -> dict[sympy.Symbol, sympy.Expr]:
    """A junction-structure expression as {bond symbol: coefficient}."""
    terms: dict[sympy.Symbol, sympy.Expr] = {}
    for term in sympy.Add.make_args(sympy.expand(expression)):
        bond_symbols = [s for s in term.free_symbols if s.name[:2] in ("e[", "f[")]
        if len(bond_symbols) != 1:
            return {}
        (symbol,) = bond_symbols
        coefficient = term / symbol
        if symbol in coefficient.free_symbols:
            return {}
        terms[symbol] = terms.get(symbol, sympy.Integer(0)) + coefficient
    return terms


def _combination(
    target: dict[sympy.Symbol, sympy.Expr],
    candidates: list[tuple[sympy.Symbol, dict[sympy.Symbol, sympy.Expr]]],
    constants: set[sympy.Symbol],
) -> sympy.Expr | None:
    """Constant coefficients c with sum(c_i * candidate_i) == target, as sum(c_i * state_i)."""
    if not target:
        return None
    support = set(target)
    chosen: list[tuple[sympy.Symbol, dict[sympy.Symbol, sympy.Expr]]] = []
    pending = list(candidates)
    grew = True
    while grew:
        grew = False
        for item in list(pending):
            if support & set(item[1]):
                chosen.append(item)
                support |= set(item[1])
                pending.remove(item)
                grew = True
    if not chosen:
        return None
    unknowns = sympy.symbols(f"c0:{len(chosen)}")
    equations = []
    for symbol in sorted(support, key=str):
        lhs = sympy.Add(
            *(c * form.get(symbol, 0) for c, (_, form) in zip(unknowns, chosen, strict=True))
        )
        equations.append(lhs - target.get(symbol, 0))
    solutions = sympy.linsolve(equations, unknowns)
    if not solutions:
        return None
    (solution,) = solutions
    free = set().union(*(s.free_symbols for s in solution)) & set(unknowns)
    solution = [sympy.simplify(s.xreplace({f: 0 for f in free})) for s in solution]
    if any(not s.free_symbols <= constants for s in solution):
        return None
    return sympy.Add(*(c * state for c, (state, _) in zip(solution, chosen, strict=True)))


class _InputRates:
    """Names the derivatives of inputs as dependent storage needs them (one derivation)."""

    def __init__(self, model: Model):
        self.model = model
        self.rate_of: dict[sympy.Symbol, sympy.Symbol] = {}
        self.derivatives: dict[sympy.Symbol, InputDerivative] = {}

    def __call__(self, symbol: sympy.Symbol) -> sympy.Symbol | None:
        """The symbol for d/dt ``symbol`` if it is an input or an input derivative."""
        if symbol in self.rate_of:
            return self.rate_of[symbol]
        base = self.derivatives.get(symbol)
        if symbol.name in self.model.inputs:
            name, order, source = f"d{symbol.name}_dt", 1, symbol.name
        elif base is not None:
            order, source = base.order + 1, base.input
            name = f"d{order}{source}_dt{order}"
        else:
            return None
        if name in self.model.symbols:
            raise ModelError(
                [
                    Problem(
                        self.model.file,
                        None,
                        "names",
                        f"bgc needs the name '{name}' for a derivative of input "
                        f"'{source}', but the model already uses it",
                    )
                ]
            )
        rate = sympy.Symbol(name, real=True)
        self.rate_of[symbol] = rate
        self.derivatives[rate] = InputDerivative(rate, source, order)
        return rate


def _total_derivative(
    expression: sympy.Expr,
    state_rates: Mapping[sympy.Symbol, sympy.Symbol],
    input_rates: _InputRates,
) -> sympy.Expr:
    """d/dt of an expression of states, inputs (and their derivatives) and t."""
    total = sympy.diff(expression, TIME)
    for symbol in sorted(expression.free_symbols, key=str):
        rate = state_rates.get(symbol) or input_rates(symbol)
        if rate is not None:
            total += sympy.diff(expression, symbol) * rate
    return total


def _storage_states(
    model: Model, relations: list[Relation]
) -> tuple[list[StateInfo], dict[sympy.Symbol, sympy.Symbol]]:
    """States of storage in integral causality (file order) and the variable of each rate."""
    order = {e.id: i for i, e in enumerate(model.elements)}
    states: list[StateInfo] = []
    rate_of: dict[sympy.Symbol, sympy.Symbol] = {}
    for relation in relations:
        if isinstance(relation, Rate):
            element = model.by_id[relation.element]
            kind = element.type.state_prefix
            states.append(
                StateInfo(
                    relation.state.name,
                    kind,
                    element.id,
                    f"{'momentum' if kind == 'p' else 'displacement'} of {element.type.name} "
                    f"'{element.id}'",
                )
            )
            rate_of[relation.state] = relation.variable
    states.sort(key=lambda s: order[s.element])
    return states, rate_of


@dataclass(frozen=True)
class _SignalChoice:
    states: tuple[StateInfo, ...]
    rates: Mapping[sympy.Symbol, sympy.Symbol]
    combinations: Mapping[str, sympy.Expr]
    offsets: tuple[Offset, ...]


def _signal_name(detector: Element) -> str:
    return detector.signal or f"{detector.id}_signal"


def _signal_states(
    model: Model,
    relations: list[Relation],
    storage_rates: Mapping[sympy.Symbol, sympy.Symbol],
    junction_of: Mapping[str, sympy.Symbol],
) -> _SignalChoice:
    """Which displacement/momentum signals are states, and which are state combinations.

    Signals read by expressions are decided first, then signals only measured, each
    in file order. A signal whose derivative is, through the junction structure alone,
    a constant combination of the derivatives of the states chosen so far is that
    combination plus an offset; otherwise it becomes a state.
    """
    order = {e.id: i for i, e in enumerate(model.elements)}
    used: set[str] = set()
    for element in model.elements:
        for value in element.attrs.values():
            expression = getattr(value, "expression", value)
            if isinstance(expression, sympy.Basic):
                used |= {s.name for s in expression.free_symbols}
    integrating = sorted(
        (d for d in model.detectors if d.measures in ("displacement", "momentum")),
        key=lambda d: (d.signal not in used, order[d.id]),
    )
    if not integrating:
        return _SignalChoice((), {}, {}, ())
    structure = [
        r
        for r in relations
        if isinstance(r, Assign)
        and model.by_id[r.element].family in (Family.JUNCTION, Family.TWO_PORT)
    ]
    structure_values = resolve(
        {r.target: r.expression for r in structure}, {r.target: r.element for r in structure}
    ).values

    def structural_form(variable: sympy.Symbol) -> dict[sympy.Symbol, sympy.Expr]:
        return _linear_terms(structure_values.get(variable, variable))

    constants = {model.symbols[p.name] for p in model.parameters}
    parameters = {p.name: p for p in model.parameters}
    candidates = [(state, structural_form(variable)) for state, variable in storage_rates.items()]
    states: list[StateInfo] = []
    rates: dict[sympy.Symbol, sympy.Symbol] = {}
    combinations: dict[str, sympy.Expr] = {}
    offsets: list[Offset] = []
    for detector in integrating:
        name = _signal_name(detector)
        derivative = junction_of[detector.id]
        form = structural_form(derivative)
        combination = _combination(form, candidates, constants)
        if combination is not None:
            declared = parameters.get(f"{name}_offset")
            offsets.append(
                Offset(
                    name,
                    detector.id,
                    combination,
                    f"{name}_offset",
                    declared.value if declared else 0.0,
                )
            )
            combinations[name] = combination + (model.symbols[declared.name] if declared else 0)
            continue
        symbol = sympy.Symbol(name, real=True)
        states.append(
            StateInfo(
                name, "signal", detector.id, f"{detector.measures} measured by '{detector.id}'"
            )
        )
        rates[symbol] = derivative
        candidates.append((symbol, form))
    return _SignalChoice(tuple(states), rates, combinations, tuple(offsets))


def _loop_warning(model: Model, loop: Loop) -> str:
    kinds: dict[bool, list[str]] = {True: [], False: []}
    for owner in loop.elements:
        kinds[model.by_id[owner].family is Family.RESISTOR].append(owner)
    return (
        f"algebraic loop through {', '.join(kinds[True]) or 'the junction structure'}"
        + (f" (junctions/two-ports {', '.join(kinds[False])})" if kinds[False] else "")
        + " solved symbolically"
    )


def state_equations(model: Model, causality: CausalAssignment) -> Equations:
    """Derive the state and output equations of a causal bond graph.

    Parameters
    ----------
    model : Model
    causality : CausalAssignment
        From :func:`~bgc.bondgraph.causality.assign_causality` (integral preference).

    Returns
    -------
    Equations

    Raises
    ------
    ModelError
        When a law would have to be inverted and cannot be.
    NoSolutionError
        When an algebraic loop is nonlinear or singular, or dependent storage
        cannot be eliminated.
    """
    relations = element_relations(model, causality)
    order = {e.id: i for i, e in enumerate(model.elements)}
    junction_of = {}
    for detector in model.detectors:
        (bond,) = model.bonds_of[detector.id]
        junction_of[detector.id] = common_variable(model, causality, bond.other(detector.id))
    storage, rate_of = _storage_states(model, relations)
    signals_choice = _signal_states(model, relations, rate_of, junction_of)
    rate_of.update(signals_choice.rates)
    combinations = signals_choice.combinations
    states = (*storage, *signals_choice.states)
    state_syms = tuple(sympy.Symbol(s.name, real=True) for s in states)

    # Every causal relation as an assignment; storage in derivative causality assigns the
    # total time derivative of its (resolved) state, with der(x) symbols for state rates.
    assignments: dict[sympy.Symbol, sympy.Expr] = {}
    owners: dict[sympy.Symbol, str] = {}
    special = {}
    rates = {s: rate_symbol(s) for s in state_syms}
    input_rates = _InputRates(model)
    dependent_values: dict[str, sympy.Expr] = {}
    for relation in relations:
        if isinstance(relation, Assign | AssignRate):
            assignments[relation.target] = relation.expression
            owners[relation.target] = relation.element
        if isinstance(relation, AssignRate):

            def derivative(value: sympy.Expr, element: str = relation.element) -> sympy.Expr:
                if any(s.name.startswith("der(") for s in value.free_symbols):
                    raise NoSolutionError(
                        f"'{element}' is in derivative causality and its state depends on "
                        "another eliminated derivative; bgc does not eliminate second-order "
                        "dependencies"
                    )
                dependent_values[element] = value
                return _total_derivative(value, rates, input_rates)

            special[relation.target] = derivative
    for detector in model.detectors:
        if detector.signal is None:
            continue
        signal = model.symbols[detector.signal]
        if detector.measures in ("flow", "effort"):
            assignments[signal] = junction_of[detector.id]
            owners[signal] = detector.id
        elif detector.signal in combinations:
            assignments[signal] = combinations[detector.signal]
            owners[signal] = detector.id
    resolution = resolve(assignments, owners, special)
    values = resolution.values
    warnings = [_loop_warning(model, loop) for loop in resolution.loops]

    def value_of(variable: sympy.Expr) -> sympy.Expr:
        return variable.xreplace({s: values[s] for s in variable.free_symbols if s in values})

    raw_rates = {s: value_of(rate_of[s]) for s in state_syms}
    solved = _solve_state_derivatives(raw_rates, rates)
    final_rates = {s: solved.get(rates[s], raw_rates[s]) for s in state_syms}

    def final(expression: sympy.Expr) -> sympy.Expr:
        expression = value_of(expression)
        return expression.xreplace(solved) if solved else expression

    outputs = {}
    for detector in model.detectors:
        name = _signal_name(detector)
        if detector.measures in ("flow", "effort"):
            outputs[detector.id] = final(junction_of[detector.id])
        elif name in combinations:
            outputs[detector.id] = final(combinations[name])
        else:
            outputs[detector.id] = sympy.Symbol(name, real=True)
    power = [b for b in model.bonds if b.power]
    derivatives = sorted(input_rates.derivatives.values(), key=lambda d: (d.input, d.order))
    for d in derivatives:
        used_in = [s.name for s in state_syms if d.symbol in final_rates[s].free_symbols]
        used_in += [k for k, v in outputs.items() if d.symbol in v.free_symbols]
        if used_in:
            warnings.append(
                f"derivative {d.symbol} of input '{d.input}' appears in the "
                f"equations of {', '.join(used_in)} (from dependent storage)"
            )
    efforts = {b.index: final(effort_symbol(b.index)) for b in power}
    flows = {b.index: final(flow_symbol(b.index)) for b in power}
    dependent = {
        element: final(value)
        for element, value in sorted(dependent_values.items(), key=lambda kv: order[kv[0]])
    }
    needed = set().union(
        *(
            v.free_symbols
            for v in (
                *final_rates.values(),
                *outputs.values(),
                *efforts.values(),
                *flows.values(),
                *dependent.values(),
            )
        )
    )
    return Equations(
        model=model,
        causality=causality,
        states=states,
        state_symbols=state_syms,
        rates=final_rates,
        outputs=outputs,
        signals={d.signal: outputs[d.id] for d in model.detectors if d.signal is not None},
        efforts=efforts,
        flows=flows,
        dependent=dependent,
        offsets=signals_choice.offsets,
        input_derivatives=tuple(d for d in derivatives if d.symbol in needed),
        loops=resolution.loops,
        warnings=(*causality.warnings, *warnings),
    )


def _solve_state_derivatives(
    raw_rates: Mapping[sympy.Symbol, sympy.Expr], rates: Mapping[sympy.Symbol, sympy.Symbol]
) -> dict[sympy.Symbol, sympy.Expr]:
    """Solve the linear equations that dependent storage makes between state derivatives."""
    by_rate = {r: s for s, r in rates.items()}
    involved: set[sympy.Symbol] = set()
    # The rates that appear, and the rates of the states whose equations they appear in:
    # all are solved together, so every coupled state's rate comes out of one elimination.
    frontier = {r for v in raw_rates.values() for r in v.free_symbols if r in by_rate}
    frontier |= {rates[s] for s, v in raw_rates.items() if v.free_symbols & frontier}
    while frontier:
        involved |= frontier
        frontier = {
            r for rate in frontier for r in raw_rates[by_rate[rate]].free_symbols if r in by_rate
        } - involved
    if not involved:
        return {}
    unknowns = sorted(involved, key=str)
    equations = [r - raw_rates[by_rate[r]] for r in unknowns]
    solution = solve_linear(equations, unknowns)
    if solution is None:
        raise NoSolutionError(
            "the state derivatives coupled by dependent storage are not determined "
            f"({', '.join(by_rate[r].name for r in unknowns)})"
        )
    return solution


def source_fault_equations(model: Model, faults: Sequence[tuple[str, str]]) -> Equations:
    """The state and output equations of ``model`` with fault signals added to sources.

    Each ``(signal, source)`` adds the new input ``signal`` to the value of the source
    element ``source`` (to its effort or its flow, whichever it imposes); causality is
    assigned again and the equations derived again, so the signals enter as the bond graph
    carries them. Differentiating in a signal at 0 gives its fault direction.

    Parameters
    ----------
    model : Model
    faults : sequence of (str, str)
        The signals' names (new, real) and the ids of the sources they are added to.

    Returns
    -------
    Equations
        Of the model with the signals as inputs (``equations.model.symbols[signal]``).

    Raises
    ------
    ValueError
        If a ``source`` is not a source element of the model.
    ModelError
        As :func:`state_equations`.
    NoSolutionError
        As :func:`state_equations`.

    Examples
    --------
    >>> from bgc.bondgraph.loader import load_model_text
    >>> model = load_model_text('''
    ... bgc: 1
    ... name: r
    ... parameters: {R: 2.0}
    ... elements:
    ...   src: {type: Sf, flow: "sin(t)"}
    ...   r: {type: R, resistance: R}
    ...   y: {type: De, measures: effort}
    ...   j: {type: "0"}
    ... bonds: [src -> j, j -> r, j -> y]
    ... ''')
    >>> source_fault_equations(model, [("f", "src")]).outputs["y"]
    R*(f + sin(t))
    """
    symbols = {name: sympy.Symbol(name, real=True) for name, _ in faults}
    sources = {e.id for e in model.elements if "effort" in e.attrs or "flow" in e.attrs}
    for _, source in faults:
        if source not in sources:
            raise ValueError(
                f"expected a source element (Se, Sf, MSe, MSf), found {source!r}; "
                f"the sources are {', '.join(sorted(sources))}"
            )
    elements = []
    for element in model.elements:
        hit = [name for name, source in faults if source == element.id]
        if hit:
            key = "effort" if "effort" in element.attrs else "flow"
            value = element.attrs[key]
            assert isinstance(value, sympy.Expr)
            attrs = {**element.attrs, key: value + sympy.Add(*(symbols[n] for n in hit))}
            element = replace(element, attrs=attrs)
        elements.append(element)
    perturbed = replace(
        model,
        elements=tuple(elements),
        inputs=(*model.inputs, *symbols),
        symbols={**model.symbols, **symbols},
    )
    return state_equations(perturbed, assign_causality(perturbed))
