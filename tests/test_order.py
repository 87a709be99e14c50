"""Which ARRs a model gets does not depend on the order of its lines, and is the best one.

References: the hydraulic cylinder's relations by hand (Newton on the piston, the chamber's
flow balance, the kinematics of the displacement sensor) and the voltage-driven manipulator's
(the twist of the shaft is theta_m - theta_l, both measured); the property that a shuffled
file (elements, bonds and so detectors) gives the same ARRs and fault signature.
"""

from __future__ import annotations

import random

import pytest
import sympy

from bgc.bondgraph.arr import ARRSet, derive_arrs, signal
from bgc.bondgraph.diagnosis import diagnose
from bgc.bondgraph.errors import BgcError
from bgc.bondgraph.fsm import fault_signature
from bgc.bondgraph.loader import load_model, load_model_text
from bgc.bondgraph.model import TIME

from .conftest import MODELS, ZOO
from .profiles import examples
from .random_bond_graphs import model_yaml, random_model

t = TIME


def shuffled(text: str, rng: random.Random) -> str:
    """The model text with its elements and its bonds in a random order (both sections
    must be written one entry per line, as in the zoo)."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("elements:")) + 1
    end = next(i for i, line in enumerate(lines) if line.startswith("bonds:"))
    elements = lines[start:end]
    comments = [
        line for line in elements if not line.startswith("  ") or line.lstrip().startswith("#")
    ]
    elements = [line for line in elements if line not in comments]
    rng.shuffle(elements)
    stop = next(
        (i for i in range(end + 1, len(lines)) if not lines[i].startswith("  ")), len(lines)
    )
    bonds = [line for line in lines[end + 1 : stop] if line.lstrip().startswith("- ")]
    rng.shuffle(bonds)
    return "\n".join(lines[:start] + elements + [lines[end]] + bonds + lines[stop:]) + "\n"


def _arrs(text: str) -> dict[str, sympy.Expr]:
    return {a.detector: a.expression for a in derive_arrs(load_model_text(text)).arrs}


def _arrs_and_fsm(
    text: str | ARRSet,
) -> tuple[dict[str, sympy.Expr], dict[tuple[str, str], int | None]]:
    """The ARRs by detector and the fault signature by (detector, element) of a model text
    (or of its derived ARRs), from one derivation."""
    arrs = derive_arrs(load_model_text(text)) if isinstance(text, str) else text
    fsm = fault_signature(arrs)
    return {a.detector: a.expression for a in arrs.arrs}, {
        (r, c): v
        for r, row in zip(fsm.rows, fsm.matrix, strict=True)
        for c, v in zip(fsm.columns, row, strict=True)
    }


def _cylinder_by_hand(names) -> dict[str, sympy.Expr]:
    C_h, R_l, A, m, b, F_c, v_s, k = (
        names[n] for n in ("C_h", "R_l", "A", "m", "b", "F_c", "v_s", "k")
    )
    p, v, x, Q = signal("p"), signal("v"), signal("xpos"), signal("Q")
    return {
        # chamber: Q = C_h p' + p/R_l + A v
        "p": C_h * p.diff(t) + p / R_l + A * v - Q,
        # piston: m v' = A p - b v - F_c tanh(v/v_s) - k x (the spring's twist is x)
        "v": m * v.diff(t) + b * v + F_c * sympy.tanh(v / v_s) + k * x - A * p,
        # the displacement sensor reads the integral of the velocity
        "xpos": x.diff(t) - v,
    }


@pytest.mark.parametrize("seed", [None, 1, 2, 3])
def test_cylinder_gets_the_algebraic_balance_in_any_order(seed):
    text = (MODELS / "hydraulic_cylinder.yaml").read_text()
    if seed is not None:
        text = shuffled(text, random.Random(seed))
    diagnosis = diagnose(load_model_text(text))
    expected = _cylinder_by_hand(diagnosis.arrs.model.symbols)
    got = {a.detector: a.expression for a in diagnosis.arrs.arrs}
    assert set(got) == set(expected)
    for row, reference in expected.items():
        assert sympy.expand(got[row] - reference) == 0, (row, got[row])
    assert not diagnosis.form.not_of_form
    assert not any(a.integrals for a in diagnosis.arrs.arrs)
    assert not any("initial condition" in w for w in diagnosis.warnings)


def test_cylinder_with_the_velocity_listed_before_the_displacement():
    # The order of the reproduction: v first gave k*Integral(v); xpos first gave
    # F_c*tanh(xpos') (a derivative inside a nonlinearity). Both now give the balance.
    text = (MODELS / "hydraulic_cylinder.yaml").read_text()
    v_line = "  v: {type: Df, measures: flow, unit: m/s}"
    x_line = "  xpos: {type: Df, measures: displacement, unit: m}"
    assert text.index(v_line) < text.index(x_line)
    swapped = text.replace(v_line, "@V@").replace(x_line, v_line).replace("@V@", x_line)
    assert swapped.index(x_line) < swapped.index(v_line)
    assert _arrs(text) == _arrs(swapped)


def test_no_arr_of_form_8_is_explained_in_one_line():
    # Without the displacement sensor the spring's state is the integral of v, with an
    # unknown initial value: the v row cannot be of form (8).
    text = (MODELS / "hydraulic_cylinder.yaml").read_text()
    text = text.replace("  xpos: {type: Df, measures: displacement, unit: m}\n", "")
    text = text.replace("  - rod -> xpos\n", "")
    diagnosis = diagnose(load_model_text(text))
    why = [w for w in diagnosis.warnings if "not of the form (8)" in w]
    assert len(why) == 1 and "\n" not in why[0] and "'v'" in why[0] and "integral" in why[0]
    assert any("initial condition" in w for w in diagnosis.warnings)


def test_voltage_manipulator_uses_the_measured_motor_angle():
    # Se:V -> GY imposes the motor speed, so y1 (the motor angle) cannot be dualised; the
    # shaft twist is theta_m - theta_l = y1 - y2, both measured, so ARR y2 is
    # Jl y2'' + K (y2 - y1) + m g h sin(y2): no integral of V.
    arrs = derive_arrs(load_model(MODELS / "single_link_manipulator_voltage.yaml"))
    n = arrs.model.symbols
    y1, y2 = signal("y1"), signal("y2")
    by_row = {a.detector: a.expression for a in arrs.arrs}
    reference = (
        n["Jl"] * y2.diff(t, 2) + n["K"] * (y2 - y1) + n["m"] * n["g"] * n["h"] * sympy.sin(y2)
    )
    assert sympy.expand(by_row["y2"] - reference) == 0
    assert not any(a.integrals for a in arrs.arrs)


@pytest.mark.parametrize("name", ZOO)
def test_shuffled_zoo_models_get_the_same_arrs_and_signature(name):
    text = (MODELS / f"{name}.yaml").read_text()
    arrs, fsm = _arrs_and_fsm(text)
    for seed in range(examples(2, 6)):
        other = shuffled(text, random.Random(seed))
        assert other != text
        other_arrs, other_fsm = _arrs_and_fsm(other)
        assert other_arrs == arrs, (name, seed)
        assert other_fsm == fsm, (name, seed)


def test_shuffled_random_graphs_get_the_same_arrs_and_signature():
    rng = random.Random(7)
    compared = 0
    for _ in range(100):
        text = model_yaml(random_model(rng), rng)
        try:
            derived = derive_arrs(load_model_text(text))
        except BgcError:
            continue
        arrs, fsm = _arrs_and_fsm(derived)
        other = shuffled(text, rng)
        other_arrs, other_fsm = _arrs_and_fsm(other)
        assert other_arrs == arrs, text
        assert other_fsm == fsm, text
        compared += 1
        if compared == 15:
            break
    assert compared == 15


UNUSED_STORAGE = """
bgc: 1
name: unused_storage
parameters: {m1: 1.0, b1: 0.3, m2: 2.0, k2: 4.0}
inputs: [F]
elements:
  push: {type: Se, effort: F}
  j1: {type: "1"}
  mass1: {type: I, inertance: m1}
  damper1: {type: R, resistance: b1}
  v1: {type: Df, measures: flow}
  wind: {type: Se, effort: 0, known: false}
  j2: {type: "1"}
  mass2: {type: I, inertance: m2}
  spring2: {type: C, capacitance: 1/k2}
  v2: {type: Df, measures: flow}
bonds: [push -> j1, j1 -> mass1, j1 -> damper1, j1 -> v1, wind -> j2, j2 -> mass2,
        j2 -> spring2, j2 -> v2]
"""


def test_no_warning_about_storage_that_no_arr_uses():
    # v2's balance m2 v2' + k2 * Integral(v2) = wind is the only relation with the unknown
    # wind, so v2 has no ARR; the spring it holds (in integral causality, with an unknown
    # initial condition) is used by no ARR and is not warned about. By hand, ARR v1 is
    # m1 v1' + b1 v1 - F.
    arrs = derive_arrs(load_model_text(UNUSED_STORAGE))
    n = arrs.model.symbols
    (arr,) = arrs.arrs
    v1 = signal("v1")
    assert sympy.expand(arr.expression - (n["m1"] * v1.diff(t) + n["b1"] * v1 - signal("F"))) == 0
    assert "v2" in arrs.no_arr
    assert not any("spring2" in w for w in arrs.warnings), arrs.warnings
