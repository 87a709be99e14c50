"""The fault signature matrix is the ARRs' real sensitivity to each element's fault.

References: hand derivations (the DC motor with a flexible shaft, two dampers sharing a
parameter), and on random bond graphs (tests/random_bond_graphs.py, with a parameter of its own
for every coefficient and two or three detectors) and the zoo an independent construction of
the rule: each element's fault is written into the model as a known input ``d`` (a law
``e = R*f + d``, a source ``u + d``, a modulus ``n + d``; a sensor fault substitutes ``y + d``
for ``y`` in the ARR), the ARRs of that model are derived, and the entry must be 1 exactly when
they depend on ``d`` (decided here by sympy and by floating-point evaluation at random points,
not by :mod:`bgc.bondgraph.sensitivity`). The zoo's simulation test is in tests/test_arr.py.
"""

from __future__ import annotations

import dataclasses
import random

import pytest
import sympy

from bgc.bondgraph.arr import derive_arrs, signal
from bgc.bondgraph.errors import BgcError
from bgc.bondgraph.fsm import fault_signature
from bgc.bondgraph.loader import load_model, load_model_text
from bgc.bondgraph.model import TIME
from bgc.bondgraph.sensitivity import UNDECIDED, fault_signal, sensitivity

from .conftest import MODELS, ZOO
from .profiles import examples
from .random_bond_graphs import model_yaml, random_model

t = TIME


def _table(fsm) -> dict[str, dict[str, int | None]]:
    return {
        row: dict(zip(fsm.columns, values, strict=True))
        for row, values in zip(fsm.rows, fsm.matrix, strict=True)
    }


def test_dc_motor_with_a_flexible_shaft_by_hand():
    # i_a row: the rotor and load torque balance with the speed from the armature loop,
    #   J_m w_m' + b_m w_m + J_L w_L' + b_L w_L = km i_a,  w_m = (V - R_a i_a - L_a i_a')/km:
    #   no shaft stiffness K_s.
    # w_L row: the shaft twist rate w_m - w_L = (J_L w_L'' + b_L w_L')/K_s: no J_m, no b_m.
    arrs = derive_arrs(load_model(MODELS / "dc_motor_flexible_shaft.yaml"))
    table = _table(fault_signature(arrs))
    everything = {"supply", "Ra", "La", "i_a", "emf", "JL", "bL", "w_L"}
    assert {c for c, v in table["i_a"].items() if v} == everything | {"Jm", "bm"}
    assert {c for c, v in table["w_L"].items() if v} == everything | {"Ks"}
    fsm = fault_signature(arrs)
    assert fsm.isolable["Ks"] and fsm.isolable["Jm"] is False  # Jm and bm share (1, 0)
    assert not any(fsm.undecided)


def test_three_tank_by_hand():
    # Volume balances in the levels: A1 h1' = Q1 - (h1 - h3)/R13,
    # A3 h3' = (h1 - h3)/R13 - (h3 - h2)/R32, A2 h2' = Q2 + (h3 - h2)/R32 - h2/R20.
    arrs = derive_arrs(load_model(MODELS / "three_tank.yaml"))
    n = arrs.model.symbols
    h1, h2, h3, Q1, Q2 = (signal(s) for s in ("h1", "h2", "h3", "Q1", "Q2"))
    expected = {
        "h1": n["A1"] * h1.diff(t) - Q1 + (h1 - h3) / n["R13"],
        "h3": n["A3"] * h3.diff(t) - (h1 - h3) / n["R13"] + (h3 - h2) / n["R32"],
        "h2": n["A2"] * h2.diff(t) - Q2 - (h3 - h2) / n["R32"] + h2 / n["R20"],
    }
    for a in arrs.arrs:
        assert sympy.expand(a.expression - expected[a.detector]) == 0, a.detector
    table = _table(fault_signature(arrs))
    ones = {row: {c for c, v in values.items() if v} for row, values in table.items()}
    assert ones == {
        "h1": {"pump1", "C1", "R13v", "h1", "h3"},
        "h3": {"C3", "R13v", "R32v", "h1", "h3", "h2"},
        "h2": {"pump2", "C2", "R32v", "R20v", "h3", "h2"},
    }


TWO_DAMPERS = """
bgc: 1
name: two_dampers
parameters: {m1: 1.0, m2: 2.0, b: 0.3, k: 4.0}
inputs: [F]
elements:
  push: {type: Se, effort: F}
  j1: {type: "1"}
  mass1: {type: I, inertance: m1}
  damper1: {type: R, resistance: b}
  n: {type: "0"}
  spring: {type: C, capacitance: 1/k}
  j2: {type: "1"}
  mass2: {type: I, inertance: m2}
  damper2: {type: R, resistance: b}
  v1: {type: Df, measures: flow}
  x2: {type: Df, measures: displacement}
bonds: [push -> j1, j1 -> mass1, j1 -> damper1, j1 -> n, n -> spring, n -> j2, j2 -> mass2,
        j2 -> damper2, j1 -> v1, j2 -> x2]
"""


def test_two_elements_sharing_a_parameter_stay_two_columns():
    # By hand: ARR v1 = m1 v1' + b v1 + k (x1 - x2) - F with x1 = integral of v1, the
    # v1 balance holds damper1 and not damper2; ARR x2 = m2 x2'' + b x2' - k (x1 - x2)
    # holds damper2 and not damper1, although both dampers are the parameter b.
    table = _table(fault_signature(derive_arrs(load_model_text(TWO_DAMPERS))))
    assert table["v1"]["damper1"] == 1 and table["v1"]["damper2"] == 0
    assert table["x2"]["damper2"] == 1 and table["x2"]["damper1"] == 0


def test_undecided_is_reported_not_guessed():
    x = signal("y")
    f = fault_signal("r")
    # sqrt(y^2 + 2y + 1) - |y + 1| is zero for every real y, and simplify cannot show it:
    # every random point gives 0, so there is neither a proof of 1 nor of 0.
    hidden_zero = sympy.sqrt(x**2 + 2 * x + 1) - sympy.Abs(x + 1)
    assert sympy.simplify(hidden_zero) != 0
    assert sensitivity(hidden_zero * f, "r") is UNDECIDED
    assert sensitivity(hidden_zero * f + x * f, "r") is True
    assert sensitivity(hidden_zero + x, "r") is False  # no fault at all
    # Through an integral: the integral's coefficient and the integrand must both be nonzero.
    assert sensitivity(3 * sympy.Integral(x * f, t), "r") is True
    assert sensitivity(sympy.Integral(x * f, t) - sympy.Integral(x * f, t), "r") is False
    # A fault entering squared still counts (d/df of f'^2 is 2 f', not identically zero).
    assert sensitivity(f.diff(t) ** 2, "r") is True


def test_undecided_entries_make_db_and_ib_undecided():
    arrs = derive_arrs(load_model_text(TWO_DAMPERS))
    rows = list(arrs.arrs)
    # Make damper2's entry in row x2 undecided (as if sensitivity could not be decided).
    rows[1] = dataclasses.replace(rows[1], undecided=("damper2",))
    fsm = fault_signature(dataclasses.replace(arrs, arrs=tuple(rows)))
    column = fsm.columns.index("damper2")
    assert fsm.matrix[1][column] is None and column in fsm.undecided[1]
    assert fsm.detectable["damper2"] is None
    assert fsm.isolable["damper2"] is None
    assert fsm.detectable["damper1"] is True


# --- random bond graphs against the independently built rule --------------------------------


def _linear_integrals(expression: sympy.Expr) -> sympy.Expr:
    """The expression with each integral split by linearity: constant factors out, one
    integral per term of the integrand (so ``n*Integral(n*y, t)`` and ``n**2*Integral(y, t)``
    are the same atoms)."""

    def split(integral: sympy.Integral) -> sympy.Expr:
        variables = [limit[0] for limit in integral.limits]
        parts = [
            term.as_independent(*variables, as_Add=False)
            for term in sympy.Add.make_args(sympy.expand(integral.function))
        ]
        return sympy.Add(*(c * sympy.Integral(f, *integral.limits) for c, f in parts))

    return expression.replace(lambda e: isinstance(e, sympy.Integral), split)


def _value(expression: sympy.Expr, rng: random.Random) -> complex:
    """The expression at a random point: every signal, derivative, integral and symbol a
    float in [0.5, 2] (an integral is a linear functional: split by linearity first)."""
    expression = _linear_integrals(expression)
    atoms = sorted(
        expression.atoms(sympy.Integral) | expression.atoms(sympy.Derivative),
        key=sympy.default_sort_key,
    )
    number = sympy.sympify(
        expression.xreplace({a: sympy.Float(rng.uniform(0.5, 2.0)) for a in atoms})
    )
    functions = sorted(number.atoms(sympy.Function), key=sympy.default_sort_key)
    number = sympy.sympify(
        number.xreplace({f: sympy.Float(rng.uniform(0.5, 2.0)) for f in functions})
    )
    number = number.xreplace(
        {s: sympy.Float(rng.uniform(0.5, 2.0)) for s in sorted(number.free_symbols, key=str)}
    )
    return complex(sympy.N(number))


def _depends(expression: sympy.Expr, d: sympy.Expr, rng: random.Random) -> bool:
    """Whether ``expression`` depends on the signal ``d``: a partial derivative with respect
    to d or a derivative of it (inside integrals too) that is nonzero at a random point in
    floating point, or that sympy cannot reduce to zero."""
    bare = expression.replace(
        lambda e: isinstance(e, sympy.Integral), lambda e: sympy.Symbol("integral") * e.function
    )
    atoms = [d, *(a for a in bare.atoms(sympy.Derivative) if a.expr == d)]
    stand_ins = {a: sympy.Symbol(f"A{k}") for k, a in enumerate(atoms)}
    plain = bare.xreplace(stand_ins)  # the outer atom matches first: d' before d
    for atom in atoms:
        partial = sympy.diff(plain, stand_ins[atom])
        if partial == 0:
            continue
        if abs(_value(partial, rng)) > 1e-9 or sympy.simplify(partial) != 0:
            return True
    return False


def _sensor_faulty(expression: sympy.Expr, detector: str, d: sympy.Expr) -> sympy.Expr:
    y = signal(detector)
    return expression.xreplace({y: y + d}).doit(integrals=False)


def test_fsm_is_the_sensitivity_rule_on_random_graphs():
    rng = random.Random(20261217)
    wanted = examples(15, 150)
    checked = graphs = zeros = 0
    for _ in range(20 * wanted):
        text = model_yaml(random_model(rng), rng)
        try:
            model = load_model_text(text)
            arrs = derive_arrs(model)
        except BgcError:
            continue
        if not arrs.arrs:
            continue
        graphs += 1
        fsm = fault_signature(arrs)
        table = _table(fsm)
        nominal = {a.detector: a.expression for a in arrs.arrs}
        sensors = [c for c in fsm.columns if model.by_id[c].type.name in ("Df", "De")]
        others = [c for c in fsm.columns if c not in sensors]
        for column in sensors + rng.sample(others, k=min(3, len(others))):
            d = signal(f"d_{column}")
            if column in sensors:
                faulty = {r: _sensor_faulty(e, column, d) for r, e in nominal.items()}
            else:
                # The reference derivation carries no fault signals of bgc's own.
                reference = derive_arrs(_with_input_fault(model, column), faults=False)
                faulty = {a.detector: a.expression for a in reference.arrs}
                assert set(faulty) == set(nominal)
                for row, expression in faulty.items():  # the same ARRs at d = 0
                    healthy = expression.xreplace({d: 0}).doit(integrals=False)
                    for sign in (1, -1):
                        state = rng.getstate()
                        a = _value(healthy, rng)
                        rng.setstate(state)
                        if abs(a - sign * _value(nominal[row], rng)) <= 1e-9 * (1 + abs(a)):
                            break
                    else:
                        raise AssertionError((text, column, row, expression))
            for row, expression in faulty.items():
                expected = _depends(expression, d, rng)
                assert table[row][column] == int(expected), (text, row, column, expression)
                zeros += not expected
                checked += 1
        if graphs >= wanted:
            break
    # each graph gives several checked entries, zeros among them
    assert graphs == wanted and checked > 6 * wanted and zeros > wanted, (graphs, checked, zeros)


def _with_input_fault(model, element_id: str):
    """The model with the known input ``d_<id>`` added to what the element computes, at the
    level of the model (not of bgc's fault signals): a law's output, a source's value, a
    two-port's modulus."""
    name = f"d_{element_id}"
    d = sympy.Symbol(name, real=True)
    element = model.by_id[element_id]
    attrs = dict(element.attrs)
    if "law" in attrs:
        law = attrs["law"]
        attrs["law"] = dataclasses.replace(
            law, expression=law.expression + d, linear_coefficient=None
        )
    elif element.type.name in ("TF", "GY"):
        attrs["modulus"] = attrs["modulus"] + d
    else:
        field = "effort" if element.type.name == "Se" else "flow"
        attrs[field] = attrs[field] + d
    changed = dataclasses.replace(element, attrs=attrs)
    return dataclasses.replace(
        model,
        inputs=(*model.inputs, name),
        symbols={**model.symbols, name: d},
        elements=tuple(changed if e.id == element_id else e for e in model.elements),
    )


@pytest.mark.parametrize("name", ZOO)
def test_zoo_fsm_is_the_sensitivity_rule(name):
    model = load_model(MODELS / f"{name}.yaml")
    arrs = derive_arrs(model)
    table = _table(fault_signature(arrs))
    nominal = {a.detector: a.expression for a in arrs.arrs}
    rng = random.Random(name)
    for column in fault_signature(arrs).columns:
        d = signal(f"d_{column}")
        if model.by_id[column].type.name in ("Df", "De"):
            faulty = {r: _sensor_faulty(e, column, d) for r, e in nominal.items()}
        else:
            reference = derive_arrs(_with_input_fault(model, column), faults=False)
            faulty = {a.detector: a.expression for a in reference.arrs}
        for row, expression in faulty.items():
            assert table[row][column] == int(_depends(expression, d, rng)), (name, row, column)
