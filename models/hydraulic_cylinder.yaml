bgc: 1
name: hydraulic_cylinder
description: >-
  A single-acting hydraulic cylinder: a pump's flow into the chamber (fluid compliance and
  leakage) pushes the piston (area A) against a mass, viscous and smooth Coulomb friction and a
  return spring. The chamber pressure, the piston velocity and its displacement are measured.
  A textbook plant in SI units.
parameters:
  C_h: {value: 6.7e-14, unit: m^3/Pa, description: chamber compliance V/beta}
  R_l: {value: 1.0e12, unit: Pa*s/m^3, description: leakage resistance}
  A: {value: 2.0e-3, unit: m^2, description: piston area}
  m: {value: 5.0, unit: kg, description: moving mass}
  b: {value: 200.0, unit: N*s/m, description: viscous friction}
  F_c: {value: 50.0, unit: N, description: Coulomb friction}
  v_s: {value: 0.01, unit: m/s, description: Coulomb friction smoothing speed}
  k: {value: 1.0e4, unit: N/m, description: return spring stiffness}
inputs: [{name: Q, unit: m^3/s, description: pump flow}]
elements:
  pump: {type: Sf, flow: Q}
  chamber: {type: "0"}
  fluid: {type: C, capacitance: C_h, unit: m^3}
  leak: {type: R, resistance: R_l}
  p: {type: De, measures: effort, unit: Pa}
  piston: {type: TF, modulus: 1/A}          # p = F/A, v = Q/A
  rod: {type: "1"}
  mass: {type: I, inertance: m, unit: N*s}
  friction: {type: R, law: "e = b*f + F_c*tanh(f/v_s)"}
  spring: {type: C, capacitance: 1/k, unit: m}
  v: {type: Df, measures: flow, unit: m/s}
  xpos: {type: Df, measures: displacement, unit: m}
bonds:
  - pump -> chamber
  - chamber -> fluid
  - chamber -> leak
  - chamber -> p
  - chamber -> piston
  - piston -> rod
  - rod -> mass
  - rod -> friction
  - rod -> spring
  - rod -> v
  - rod -> xpos
