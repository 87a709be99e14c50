bgc: 1
name: dc_motor_flexible_shaft
description: >-
  Voltage-driven DC motor (armature resistance and inductance, gyrator) driving a load
  inertia through a flexible shaft; the armature current and the load speed are measured.
  A textbook plant: four states, no nonlinearity.
parameters:
  R_a: {value: 1.2, unit: ohm, description: armature resistance}
  L_a: {value: 0.05, unit: H, description: armature inductance}
  km: {value: 0.1, unit: N*m/A, description: motor constant}
  J_m: {value: 1.0e-4, unit: kg*m^2, description: rotor inertia}
  b_m: {value: 1.0e-4, unit: N*m*s/rad, description: rotor friction}
  K_s: {value: 5.0, unit: N*m/rad, description: shaft stiffness}
  J_L: {value: 2.0e-3, unit: kg*m^2, description: load inertia}
  b_L: {value: 1.0e-3, unit: N*m*s/rad, description: load friction}
inputs: [{name: V, unit: V, description: armature voltage}]
elements:
  supply: {type: Se, effort: V}
  armature: {type: "1"}
  Ra: {type: R, resistance: R_a}
  La: {type: I, inertance: L_a, unit: V*s}
  i_a: {type: Df, measures: flow, unit: A}
  emf: {type: GY, modulus: km}
  rotor: {type: "1"}
  Jm: {type: I, inertance: J_m, unit: N*m*s}
  bm: {type: R, resistance: b_m}
  shaft: {type: "0"}
  Ks: {type: C, capacitance: 1/K_s, unit: rad}
  load: {type: "1"}
  JL: {type: I, inertance: J_L, unit: N*m*s}
  bL: {type: R, resistance: b_L}
  w_L: {type: Df, measures: flow, unit: rad/s}
bonds:
  - supply -> armature
  - armature -> Ra
  - armature -> La
  - armature -> i_a
  - armature -> emf
  - emf -> rotor
  - rotor -> Jm
  - rotor -> bm
  - rotor -> shaft
  - shaft -> Ks
  - shaft -> load
  - load -> JL
  - load -> bL
  - load -> w_L
initial: {x: [0, 0, 0, 0], x_hat: [0, 0, 0, 0]}
observer: {form: dilated, objective: min-mu, beta: 1, lambda: 0.2}
detection: {dt: 1.0e-4, t0: 0, L_w: 1000}
