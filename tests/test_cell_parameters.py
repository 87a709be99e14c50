"""Models with a parameter per element: the per-cell chain, and stages whose cost must not
grow with the number of parameters.

The chain's references are written from the physics (Newton for each mass, Hooke for each
spring), not from bgc's output. The other tests give a stage a parameter mapping that
answers only for the symbols it is asked about: a stage that walks every parameter of the
model for each expression (the cost that made 3N-parameter models compile in quadratic
time) fails them, whatever the machine's speed.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from collections.abc import Set as AbstractSet

import pytest
import sympy
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bgc.bondgraph.arr import _normalise, signal
from bgc.bondgraph.diagnosis import diagnose
from bgc.bondgraph.generators import chain_model_text
from bgc.bondgraph.intervals import lipschitz_bound
from bgc.bondgraph.loader import load_model_text
from bgc.bondgraph.model import TIME
from bgc.bondgraph.plant import _part_of
from bgc.codegen.kernels import kernel
from bgc.codegen.text import numeric
from bgc.synthesis.setup import observer_setup

from .conftest import compile_text, same, symbols_of
from .profiles import examples


class LookupOnly(Mapping):
    """A parameter mapping that can be asked about a symbol but not walked."""

    def __init__(self, values: Mapping[sympy.Symbol, float]):
        self.table = dict(values)

    def __getitem__(self, key):
        return self.table[key]

    def __contains__(self, key) -> bool:
        return key in self.table

    def __iter__(self) -> Iterator:
        raise AssertionError("walked every parameter")

    def __len__(self) -> int:
        raise AssertionError("walked every parameter")


class MembershipOnly(AbstractSet):
    """A set of parameters that can be asked whether it holds a symbol but not walked."""

    def __init__(self, symbols):
        self.symbols = frozenset(symbols)

    def __contains__(self, symbol) -> bool:
        return symbol in self.symbols

    def __iter__(self) -> Iterator:
        raise AssertionError("walked every parameter")

    def __len__(self) -> int:
        raise AssertionError("walked every parameter")


def test_generated_chain_with_cell_parameters_has_one_parameter_set_per_cell():
    text = chain_model_text(4, cell_parameters=True)
    model = load_model_text(text, "chain.yaml")
    assert [p.name for p in model.parameters] == [
        f"{name}_{k}" for k in range(1, 5) for name in ("m", "b", "k_s")
    ]
    assert [p.value for p in model.parameters] == [1.0, 0.5, 2.0] * 4
    assert not model.warnings  # every parameter is used
    shared = chain_model_text(4)
    assert "cell_parameters" not in shared and "m_1" not in shared


def test_chain_with_cell_parameters_is_newton_and_hooke_per_cell():
    # Mass k: m_k v_k' = k_s_(k-1) x_(k-1) - k_s_k x_k - b_k v_k (+ F for the first), with
    # p = m v and q the spring's compression; spring k: x_k' = v_k - v_(k+1), the last tied
    # to a wall. Velocity sensors read v_k = p_k/m_k.
    cells = 4
    plant = compile_text(chain_model_text(cells, velocity_sensors=True, cell_parameters=True))
    equations = plant.equations
    names = symbols_of(equations)
    expected = {}
    for k in range(1, cells + 1):
        force = "F" if k == 1 else f"k_s_{k - 1}*q_C_{k - 1}"
        expected[f"p_I_{k}"] = f"{force} - k_s_{k}*q_C_{k} - b_{k}*p_I_{k}/m_{k}"
        expected[f"q_C_{k}"] = f"p_I_{k}/m_{k}" + (f" - p_I_{k + 1}/m_{k + 1}" if k < cells else "")
    assert sorted(s.name for s in equations.states) == sorted(expected)
    for state, reference in expected.items():
        assert same(equations.rates[names[state]], sympy.sympify(reference, locals=names)), state
    for k in range(1, cells + 1):
        assert same(equations.outputs[f"v{k}"], sympy.sympify(f"p_I_{k}/m_{k}", locals=names)), k
    # A holds 3N distinct parameter expressions; each value is the shared chain's
    assert plant.A.entries[0, 0] == -names["b_1"] / names["m_1"]


def test_arrs_of_the_chain_with_cell_parameters_are_each_cells_balance():
    # Mass k in terms of its measured velocity v_k: m_k v_k' + b_k v_k plus the spring
    # forces k_s ∫(v_k - v_(k+1)) on either side, minus F for the first.
    cells = 3
    model = load_model_text(
        chain_model_text(cells, velocity_sensors=True, cell_parameters=True), "chain.yaml"
    )
    diagnosis = diagnose(model)
    s = {p.name: model.symbols[p.name] for p in model.parameters}
    v = {k: signal(f"v{k}") for k in range(1, cells + 1)}
    v[cells + 1] = sympy.Integer(0)  # the wall

    def spring(k: int) -> sympy.Expr:
        return s[f"k_s_{k}"] * sympy.Integral(v[k] - v[k + 1], TIME)

    for arr in diagnosis.arrs.arrs:
        k = int(arr.detector[1:])
        expected = s[f"m_{k}"] * sympy.Derivative(v[k], TIME) + s[f"b_{k}"] * v[k] + spring(k)
        expected += -signal("F") if k == 1 else -spring(k - 1)
        assert same(arr.expression, expected), arr.detector
    assert [a.detector for a in diagnosis.arrs.arrs] == ["v1", "v2", "v3"]


def test_numeric_looks_up_only_the_expressions_own_parameters():
    a, b, c = sympy.symbols("a b c", real=True)
    values = LookupOnly({a: 1.0, b: 4.0, c: 0.0})
    assert numeric(a / b, values) == 0.25
    assert numeric(a / c, values) is None  # 1/0 is not a finite number
    assert numeric(a + sympy.Symbol("d"), values) is None  # d has no value


def test_kernel_only_asks_the_parameter_set_about_its_own_symbols():
    x, k1, k2, unused = sympy.symbols("x k1 k2 unused", real=True)
    expressions = [sympy.sin(x) * k1**2 + k2, sympy.cos(x) * k1**2]
    by_list = kernel("f", expressions, [x], [k1, k2, unused])
    by_set = kernel("f", expressions, [x], MembershipOnly({k1, k2, unused}))
    assert by_set == by_list
    assert by_set.parameters == (k1, k2)  # the parameters it reads, by name
    assert [value for _, value in by_set.hoisted] == [k1**2]
    with pytest.raises(ValueError, match="neither slots nor parameters"):
        kernel("g", [x * sympy.Symbol("z")], [x], MembershipOnly({k1}))


def test_lipschitz_bound_looks_up_only_the_functions_own_parameters():
    x1, x2, a, c = sympy.symbols("x1 x2 a c", real=True)
    values = LookupOnly({a: 0.5, c: 2.0, sympy.Symbol("other", real=True): 1.0})
    result = lipschitz_bound([-a * sympy.tanh(x1), 0, c * sympy.cos(x2)], [x1, x2], values)
    # |d/dx1 (-a tanh x1)| <= a, |d/dx2 (c cos x2)| <= c, in different rows: 2-norm max(a, c)
    assert sorted(m for _, _, m in result.entries) == [0.5, 2.0]
    assert result.bound == pytest.approx(2.0)


def test_the_arr_sign_check_looks_up_only_the_coefficients_parameters():
    m, b = sympy.symbols("m b", real=True)
    y = signal("y")
    expression = -m * sympy.Derivative(y, TIME) - b * y
    values = LookupOnly({m: 2.0, b: 0.5})
    # the highest derivative of the own output gets a positive coefficient (m > 0)
    assert _normalise(expression, y, values) == -expression
    assert _normalise(-expression, y, values) == -expression


def test_each_uncertain_parameter_visits_only_the_matrix_entries_that_read_it(monkeypatch):
    # Every one of the 3N parameters is uncertain: the observer's uncertainty columns take
    # d[A B; C D]/d parameter. Each parameter is differentiated only in the entries that
    # read it, not in every entry of the plant (N^2 derivatives for the chain).
    cells = 3
    text = chain_model_text(cells, velocity_sensors=True, cell_parameters=True)
    for k in range(1, cells + 1):
        for name, value in (("m", "1.0"), ("b", "0.5"), ("k_s", "2.0")):
            text = text.replace(
                f"  {name}_{k}: {value}\n", f"  {name}_{k}: {{value: {value}, uncertainty: 10%}}\n"
            )
    states = [f"p_I_{k}" for k in range(1, cells + 1)] + [f"q_C_{k}" for k in range(1, cells + 1)]
    ranges = ", ".join(f"{name}: [-1, 1]" for name in (*states, "F"))
    plant = compile_text(text + f"observer: {{form: direct, ranges: {{{ranges}}}}}\n")
    reads = sum(
        len(sympy.sympify(e).free_symbols)
        for matrix in (plant.A, plant.B, plant.C, plant.D)
        for e in matrix.entries.values()
    )
    entries = sum(len(matrix.entries) for matrix in (plant.A, plant.B, plant.C, plant.D))
    calls = []
    diff = sympy.diff

    def counted(*args, **kw):
        calls.append(args)
        return diff(*args, **kw)

    monkeypatch.setattr(sympy, "diff", counted)
    setup = observer_setup(plant)
    assert len(calls) == reads < 3 * cells * entries
    uncertainty = [c for c in setup.disturbances if c.kind == "uncertainty"]
    assert uncertainty  # the columns are still there


_x, _y, _a, _b = sympy.symbols("x y a b", real=True)
_c = sympy.Symbol("c", positive=True)
FACTORS = [
    sympy.Integer(-1),
    sympy.Integer(2),
    sympy.Integer(-3),
    sympy.Rational(1, 2),
    sympy.Rational(-2, 3),
    sympy.Float(1.0),
    sympy.Float(0.5),
    sympy.sqrt(2),
    sympy.sqrt(3),
    sympy.Integer(2) ** _a,
    _x,
    _y,
    _a,
    _b,
    _c,
    1 / _a,
    _b**2,
    _x**-2,
    sympy.sqrt(_c),
    _c ** sympy.Rational(1, 3),
    sympy.sin(_x),
    sympy.exp(_a),
    sympy.exp(_x),
    _a + _b,
    _x + _y,
    1 / (_a + _b),
    sympy.pi,
    sympy.E,
]


def _check_part_of(term: sympy.Expr, mask: int) -> None:
    part = [f for i, f in enumerate(term.args) if mask >> i & 1]
    expected = sympy.Mul(*part)
    got = _part_of(term, part)
    assert got == expected and sympy.srepr(got) == sympy.srepr(expected), (term, part)


def test_part_of_a_product_is_sympys_own_product_for_every_triple_of_factors():
    # The plant's split builds coefficients from a term's own factors without sympy's
    # flatten; the reference is sympy.Mul of the same factors, for every product of three
    # factors of the pool and every subset of its factors (a number times a sum among them,
    # which sympy distributes).
    checked = 0
    for factors in itertools.combinations_with_replacement(FACTORS, 3):
        term = sympy.Mul(*factors)
        if not term.is_Mul:
            continue
        for mask in range(2 ** len(term.args)):
            _check_part_of(term, mask)
            checked += 1
    assert checked > 10_000


@settings(max_examples=examples(300, 3000))
@given(st.lists(st.sampled_from(FACTORS), min_size=4, max_size=7), st.integers(0, 2**7 - 1))
def test_part_of_a_product_is_sympys_own_product_of_the_factors(factors, mask):
    term = sympy.Mul(*factors)
    assume(term.is_Mul)
    _check_part_of(term, mask % 2 ** len(term.args))
