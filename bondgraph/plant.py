"""The plant in the observer's form: x' = A x + B u + phi(x, u), y = C x + D u + phi_y(x, u).

:func:`plant_form` splits the state and output equations term by term: a term
that is a coefficient free of states, inputs and ``t`` times one state (input)
goes into A or C (B or D); every other term stays in phi or phi_y, with no
linearisation. The nonlinear part is described as ``phi = G · psi(H x, u)``
(where it enters, what it reads), with a Lipschitz bound in x.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass

import sympy

from .equations import Equations
from .intervals import LipschitzBound, lipschitz_bound
from .model import TIME
from .region import Region, operating_region


@dataclass(frozen=True)
class SparseMatrix:
    """A matrix kept as its nonzero entries ``(row, col) -> expression``."""

    shape: tuple[int, int]
    entries: Mapping[tuple[int, int], sympy.Expr]

    def to_sympy(self) -> sympy.Matrix:
        """A dense sympy matrix (only for small systems)."""
        matrix = sympy.zeros(*self.shape)
        for (i, j), value in self.entries.items():
            matrix[i, j] = value
        return matrix


@dataclass(frozen=True)
class Nonlinearity:
    """``phi = G · psi(H x, u)``.

    ``psi`` are the distinct nonlinear terms; ``G`` (n x len(psi)) says where they
    enter; ``reads`` are the indices of the states that psi reads (H selects them)
    and ``reads_inputs`` the inputs it reads.
    """

    psi: tuple[sympy.Expr, ...]
    G: SparseMatrix
    reads: tuple[int, ...]
    reads_inputs: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class Plant:
    """The split plant; ``inputs`` are the model's inputs, then any input derivatives."""

    equations: Equations
    states: tuple[sympy.Symbol, ...]
    inputs: tuple[sympy.Symbol, ...]
    outputs: tuple[str, ...]
    A: SparseMatrix
    B: SparseMatrix
    C: SparseMatrix
    D: SparseMatrix
    phi: tuple[sympy.Expr, ...]
    phi_y: tuple[sympy.Expr, ...]
    nonlinearity: Nonlinearity
    lipschitz: LipschitzBound
    #: The operating region (``observer.ranges`` and ``observer.region``) over which
    #: ``lipschitz`` holds; None: no region declared (or a region with problems, which the
    #: observer stage reports), the bound is global.
    region: Region | None = None


def slot_units(plant: Plant) -> dict[str, dict[str, str]]:
    """The declared units of the plant's states, inputs and outputs, by name.

    A storage state has its element's ``unit``, a signal state and an output the unit of
    their detector, an input the unit of its long form; names without one are left out.
    """
    model = plant.equations.model

    def unit(element: str) -> str | None:
        found = model.by_id.get(element)
        return found.unit if found is not None else None

    states = {s.name: u for s in plant.equations.states if (u := unit(s.element))}
    outputs = {y: u for y in plant.outputs if (u := unit(y))}
    return {"states": states, "inputs": dict(model.input_units), "outputs": outputs}


def split_linear(
    expression: sympy.Expr,
    states: Mapping[sympy.Symbol, int],
    inputs: Mapping[sympy.Symbol, int],
    variables: AbstractSet[sympy.Symbol] | None = None,
) -> tuple[dict[int, sympy.Expr], dict[int, sympy.Expr], sympy.Expr]:
    """Split an expression into linear state terms, linear input terms and the rest.

    ``variables``, the states, the inputs and ``t`` as one set, may be given by a caller
    that splits many expressions, so that the set is built once rather than per expression.

    Returns
    -------
    state_coefficients, input_coefficients : dict of int to Expr
        Coefficients by state (input) index, each free of states, inputs and t.
    rest : Expr
        Everything else.

    Examples
    --------
    >>> x, u, k = sympy.symbols("x u k")
    >>> split_linear(-k * x + 2 * u - sympy.sin(x), {x: 0}, {u: 0})
    ({0: -k}, {0: 2}, -sin(x))
    """
    if variables is None:
        variables = {*states, *inputs, TIME}
    state_terms: dict[int, sympy.Expr] = {}
    input_terms: dict[int, sympy.Expr] = {}
    rest = []
    for term, coefficient, factor in _terms(expression, variables):
        # a first coefficient is taken as it is (0 + c would build c anew, at a cost)
        if factor in states:
            index = states[factor]
            state_terms[index] = (
                state_terms[index] + coefficient if index in state_terms else coefficient
            )
        elif factor in inputs:
            index = inputs[factor]
            input_terms[index] = (
                input_terms[index] + coefficient if index in input_terms else coefficient
            )
        else:
            rest.append(term)
    return (
        {k: v for k, v in state_terms.items() if v != 0},
        {k: v for k, v in input_terms.items() if v != 0},
        sympy.Add(*rest),
    )


def _terms(
    expression: sympy.Expr, variables: AbstractSet[sympy.Symbol]
) -> list[tuple[sympy.Expr, sympy.Expr, sympy.Expr]]:
    """The additive terms of an expression, expanding only terms that need it, each as
    ``(term, coefficient, rest)`` of :func:`_separate` (computed once per term).

    A term is expanded when its variable-dependent part is not a single variable
    (so ``k*(x + u)`` gives ``k*x`` and ``k*u``); terms already of the form
    coefficient times variable are kept as they are, which keeps this linear in
    the size of the equations.
    """
    terms = []
    for term in sympy.Add.make_args(expression):
        coefficient, factor = _separate(term, variables)
        if factor == 1 or factor in variables or not factor.has(sympy.Add):
            terms.append((term, coefficient, factor))
        else:
            expanded = sympy.expand(term, power_base=False, power_exp=False, log=False)
            terms.extend((t, *_separate(t, variables)) for t in sympy.Add.make_args(expanded))
    return terms


def _separate(
    term: sympy.Expr, variables: AbstractSet[sympy.Symbol]
) -> tuple[sympy.Expr, sympy.Expr]:
    """(coefficient free of ``variables``, the rest) of a product."""
    if not (term.free_symbols & variables):
        return term, sympy.Integer(1)
    if term in variables:
        return sympy.Integer(1), term
    if term.is_Mul:
        free: list[sympy.Expr] = []
        dependent: list[sympy.Expr] = []
        for factor in term.args:
            (dependent if factor.free_symbols & variables else free).append(factor)
        return _part_of(term, free), _part_of(term, dependent)
    return sympy.Integer(1), term


def _part_of(product: sympy.Mul, factors: list[sympy.Expr]) -> sympy.Expr:
    """``sympy.Mul(*factors)`` for some of ``product``'s own factors, in their order.

    The factors of a canonical product, less some of them, are still a canonical product, so
    it is assembled from them as they are, without sympy's flatten: that is what a new
    product costs (one per entry of the matrices, all different when every element has its
    own parameter). The one product that flatten would change, a number times a sum (which
    it distributes), is left to ``sympy.Mul``, as are the trivial ones.

    Examples
    --------
    >>> a, b, x = sympy.symbols("a b x")
    >>> term = -3 * a * x / b
    >>> _part_of(term, [f for f in term.args if f != x])
    -3*a/b
    >>> term = 2 * (a + b) * x
    >>> _part_of(term, [f for f in term.args if f != x])
    2*a + 2*b
    """
    if len(factors) < 2 or not product.is_commutative or any(f.is_Add for f in factors):
        return sympy.Mul(*factors)
    return product._new_rawargs(*factors)


def _describe_nonlinearity(
    phi: Sequence[sympy.Expr],
    states: Mapping[sympy.Symbol, int],
    inputs: Mapping[sympy.Symbol, int],
) -> Nonlinearity:
    variables = {*states, *inputs, TIME}
    columns: dict[sympy.Expr, dict[int, sympy.Expr]] = {}
    for i, f in enumerate(phi):
        if f == 0:
            continue
        for term in sympy.Add.make_args(f):
            coefficient, factor = _separate(term, variables)
            column = columns.setdefault(factor, {})
            column[i] = column.get(i, sympy.Integer(0)) + coefficient
    psi = tuple(sorted(columns, key=sympy.default_sort_key))
    entries = {(i, k): c for k, p in enumerate(psi) for i, c in columns[p].items() if c != 0}
    read = set().union(*(p.free_symbols for p in psi), set())
    return Nonlinearity(
        psi=psi,
        G=SparseMatrix((len(phi), len(psi)), entries),
        reads=tuple(sorted(states[s] for s in read if s in states)),
        reads_inputs=tuple(sorted(inputs[s] for s in read if s in inputs)),
    )


def plant_form(equations: Equations) -> Plant:
    """Split the equations into linear matrices and nonlinear terms.

    Parameters
    ----------
    equations : Equations

    Returns
    -------
    Plant
    """
    states = {s: i for i, s in enumerate(equations.state_symbols)}
    input_symbols = equations.input_symbols  # walks every equation: once
    inputs = {u: i for i, u in enumerate(input_symbols)}
    outputs = tuple(equations.outputs)
    a_entries: dict[tuple[int, int], sympy.Expr] = {}
    b_entries: dict[tuple[int, int], sympy.Expr] = {}
    c_entries: dict[tuple[int, int], sympy.Expr] = {}
    d_entries: dict[tuple[int, int], sympy.Expr] = {}
    variables = {*states, *inputs, TIME}
    phi = []
    for i, state in enumerate(equations.state_symbols):
        linear_x, linear_u, rest = split_linear(equations.rates[state], states, inputs, variables)
        a_entries.update({(i, j): v for j, v in sorted(linear_x.items())})
        b_entries.update({(i, j): v for j, v in sorted(linear_u.items())})
        phi.append(rest)
    phi_y = []
    for i, name in enumerate(outputs):
        linear_x, linear_u, rest = split_linear(equations.outputs[name], states, inputs, variables)
        c_entries.update({(i, j): v for j, v in sorted(linear_x.items())})
        d_entries.update({(i, j): v for j, v in sorted(linear_u.items())})
        phi_y.append(rest)
    n, m, p = len(states), len(inputs), len(outputs)
    model = equations.model
    region, _ = operating_region(
        equations.state_symbols,
        input_symbols,
        equations.outputs,
        model.sections.observer,
        model.parameter_values,
        model.file,
    )
    lipschitz = lipschitz_bound(
        phi,
        list(equations.state_symbols),
        model.parameter_values,
        enclose=region.enclosure() if region is not None else None,
    )
    return Plant(
        equations=equations,
        states=equations.state_symbols,
        inputs=input_symbols,
        outputs=outputs,
        A=SparseMatrix((n, n), a_entries),
        B=SparseMatrix((n, m), b_entries),
        C=SparseMatrix((p, n), c_entries),
        D=SparseMatrix((p, m), d_entries),
        phi=tuple(phi),
        phi_y=tuple(phi_y),
        nonlinearity=_describe_nonlinearity(phi, states, inputs),
        lipschitz=lipschitz,
        region=region,
    )
