"""Features of the equation builder, each against a hand derivation."""

from __future__ import annotations

import textwrap

import sympy

from bgc.bondgraph.causality import assign_causality
from bgc.bondgraph.loader import load_model_text

from .conftest import compile_text, same, symbols_of

CURRENT_SENSED_VOLTAGE_DRIVE = """\
bgc: 1
name: voltage_drive
parameters: {Jm: 3.7e-3, Jl: 9.3e-3, K: 0.18, B: 4.6e-3, k_tau: 0.08}
inputs: [V]
elements:
  supply:   {type: Se, effort: V}
  wire:     {type: "1"}
  ammeter:  {type: Df, measures: flow, signal: i}
  motor_gy: {type: GY, modulus: k_tau}
  motor:    {type: "1"}
  I_m:      {type: I, inertance: Jm}
  R_m:      {type: R, resistance: B}
  shaft:    {type: "0"}
  C_s:      {type: C, capacitance: 1/K}
  link:     {type: "1"}
  I_l:      {type: I, inertance: Jl}
bonds: [supply -> wire, wire -> ammeter, wire -> motor_gy, motor_gy -> motor, motor -> I_m,
        motor -> R_m, motor -> shaft, shaft -> C_s, shaft -> link, link -> I_l]
"""


def test_dependent_storage_makes_an_input_derivative_appear():
    # omega_m = V/k_tau; motor torque balance k_tau*i = Jm*omega_m' + B*omega_m + K*q.
    plant = compile_text(CURRENT_SENSED_VOLTAGE_DRIVE)
    eqs = plant.equations
    names = symbols_of(eqs)
    assert [d.symbol.name for d in eqs.input_derivatives] == ["dV_dt"]
    V, dV, k, Jm, B, K, q = (names[n] for n in ("V", "dV_dt", "k_tau", "Jm", "B", "K", "q_C_s"))
    assert same(eqs.outputs["ammeter"], (Jm * dV / k + B * V / k + K * q) / k)
    assert [u.name for u in plant.inputs] == ["V", "dV_dt"]
    assert same(plant.D.entries[(0, 1)], Jm / k**2)
    assert any("dV_dt" in w and "ammeter" in w for w in eqs.warnings)
    # With one 1-junction between supply and gyrator, the supply alone fixes the motor speed.
    assert any("'I_m' is forced into derivative causality by 'supply'" in w for w in eqs.warnings)


MOMENTUM = """\
bgc: 1
name: momentum
parameters: {R: 2.0, L: 0.5}
inputs: [u]
elements:
  src: {type: Sf, flow: u}
  n:   {type: "0"}
  ind: {type: I, inertance: L}
  res: {type: R, resistance: R}
  flux: {type: De, measures: momentum, signal: lam}
  volt: {type: De, measures: effort}
bonds: [src -> n, n -> ind, n -> res, n -> flux, n -> volt]
"""


def test_momentum_signal_that_is_a_state_combination_gets_an_offset():
    # e = R*(u - p/L); p' = e; the flux linkage integral of e is p + offset.
    plant = compile_text(MOMENTUM)
    eqs = plant.equations
    names = symbols_of(eqs)
    p, u, R, L = (names[n] for n in ("p_ind", "u", "R", "L"))
    assert [s.name for s in eqs.states] == ["p_ind"]
    assert same(eqs.rates[p], R * (u - p / L))
    assert same(eqs.outputs["flux"], p) and same(eqs.outputs["volt"], R * (u - p / L))
    (offset,) = eqs.offsets
    assert offset.parameter == "lam_offset" and offset.value == 0.0


def test_declared_offset_parameter_is_used():
    text = MOMENTUM.replace("{R: 2.0, L: 0.5}", "{R: 2.0, L: 0.5, lam_offset: 0.25}")
    eqs = compile_text(text).equations
    names = symbols_of(eqs)
    assert same(eqs.outputs["flux"], names["p_ind"] + names["lam_offset"])
    assert eqs.offsets[0].value == 0.25


def test_momentum_signal_that_must_be_a_state():
    # A De (momentum) on a 0-junction whose effort is a capacitor's: integral of q/C is new.
    text = textwrap.dedent("""\
    bgc: 1
    name: charge
    parameters: {C: 2.0}
    inputs: [u]
    elements:
      src: {type: Sf, flow: u}
      n:   {type: "0"}
      cap: {type: C, capacitance: C}
      m:   {type: De, measures: momentum, signal: lam}
    bonds: [src -> n, n -> cap, n -> m]
    """)
    eqs = compile_text(text).equations
    names = symbols_of(eqs)
    assert [s.name for s in eqs.states] == ["q_cap", "lam"]
    assert same(eqs.rates[names["lam"]], names["q_cap"] / names["C"])
    assert eqs.states[1].kind == "signal" and eqs.states[1].element == "m"


def test_flow_signal_in_a_modulated_source():
    # A velocity-feedback force -c*v on the mass: m v' = F - c v.
    text = textwrap.dedent("""\
    bgc: 1
    name: feedback
    parameters: {m: 2.0, c: 0.3}
    inputs: [F]
    elements:
      push: {type: Se, effort: F}
      brake: {type: MSe, effort: -c*v}
      j: {type: "1"}
      mass: {type: I, inertance: m}
      speed: {type: Df, measures: flow, signal: v}
    bonds: [push -> j, brake -> j, j -> mass, j -> speed]
    """)
    eqs = compile_text(text).equations
    names = symbols_of(eqs)
    p = names["p_mass"]
    assert same(eqs.rates[p], names["F"] - names["c"] * p / names["m"])
    assert eqs.model.by_id["brake"].written_type == "MSe"


def test_nonlinear_resistor_laws_in_both_causalities():
    # Se -> 1{R}: the resistor must take conductance causality. With law f = g(e) it is
    # used directly; with e = exp(f) bgc inverts it to f = log(e).
    base = textwrap.dedent("""\
    bgc: 1
    name: diode
    parameters: {Is: 1.0e-3, Vt: 0.025, L: 1.0}
    inputs: [V]
    elements:
      src: {type: Se, effort: V}
      j: {type: "1"}
      d: {type: R, law: "LAW"}
      n: {type: "0"}
      coil: {type: I, inertance: L}
    bonds: [src -> n, n -> j, j -> d, n -> coil]
    """)
    direct = compile_text(base.replace("LAW", "f = Is*(exp(e/Vt) - 1)"))
    causality = direct.equations.causality
    assert causality.resistors["d"] == "conductance"
    names = symbols_of(direct.equations)
    src_flow = direct.equations.flows[1]
    V, Is, Vt, L, p = (names[n] for n in ("V", "Is", "Vt", "L", "p_coil"))
    assert same(src_flow, Is * (sympy.exp(V / Vt) - 1) + p / L)
    inverted = compile_text(base.replace("LAW", "e = exp(f)"))
    assert same(inverted.equations.flows[1], sympy.log(V) + p / L)


def test_storage_with_a_nonlinear_law_in_derivative_causality():
    # A flow source drives an inertia with law f = sinh(p), so p = asinh(u) and the
    # inertia's effort is d/dt asinh(u) = u'/sqrt(1 + u^2).
    text = textwrap.dedent("""\
    bgc: 1
    name: stiff
    parameters: {R: 1.0}
    inputs: [u]
    elements:
      src: {type: Sf, flow: u}
      j: {type: "1"}
      w: {type: I, law: "f = sinh(p)"}
      r: {type: R, resistance: R}
      e_meter: {type: De, measures: effort}
      n: {type: "0"}
    bonds: [src -> n, n -> j, j -> w, j -> r, n -> e_meter]
    """)
    plant = compile_text(text)
    eqs = plant.equations
    names = symbols_of(eqs)
    u, du, R = names["u"], names["du_dt"], names["R"]
    assert eqs.states == ()
    assert same(eqs.dependent["w"], sympy.log(u + sympy.sqrt(u**2 + 1)))  # asinh(u)
    assert same(eqs.outputs["e_meter"], du / sympy.sqrt(1 + u**2) + R * u)


def test_causality_table_origins():
    model = load_model_text(CURRENT_SENSED_VOLTAGE_DRIVE)
    causality = assign_causality(model)
    assert causality.storage == {"I_m": "derivative", "C_s": "integral", "I_l": "integral"}
    # The supply fixes the wire's effort; the gyrator then imposes the motor speed.
    assert causality.origin[1] == "supply"
    assert causality.effort_to[1] == "wire"
