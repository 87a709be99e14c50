bgc: 1
name: dc_motor_gearbox
description: >-
  DC motor (armature resistance and inductance, gyrator) driving a load inertia with friction
  through a rigid gearbox. The gear ties the load speed to the motor speed, so the load inertia
  is dependent storage (derivative causality) and is eliminated.
parameters:
  R_a: {value: 1.2, unit: ohm, description: armature resistance}
  L_a: {value: 0.05, unit: H, description: armature inductance}
  k_m: {value: 0.1, unit: N*m/A, description: motor constant}
  J_m: {value: 1.0e-4, unit: kg*m^2, description: rotor inertia}
  b_m: {value: 1.0e-5, unit: N*m*s/rad, description: rotor friction}
  n: {value: 0.1, description: gear ratio (load speed / motor speed)}
  J_L: {value: 2.0e-2, unit: kg*m^2, description: load inertia}
  b_L: {value: 1.0e-3, unit: N*m*s/rad, description: load friction}
inputs: [V]
elements:
  supply:   {type: Se, effort: V}
  armature: {type: "1"}
  Ra:       {type: R, resistance: R_a}
  La:       {type: I, inertance: L_a}
  emf:      {type: GY, modulus: k_m}
  rotor:    {type: "1"}
  Jm:       {type: I, inertance: J_m}
  bm:       {type: R, resistance: b_m}
  gear:     {type: TF, modulus: n}       # f_load = n·f_rotor, e_rotor = n·e_load
  load:     {type: "1"}
  JL:       {type: I, inertance: J_L}
  bL:       {type: R, resistance: b_L}
  current:  {type: Df, measures: flow, signal: i_a}
  speed:    {type: Df, measures: flow, signal: omega_L}
  angle:    {type: Df, measures: displacement, signal: theta_L}
bonds:
  - supply -> armature
  - armature -> Ra
  - armature -> La
  - armature -> emf
  - emf -> rotor
  - rotor -> Jm
  - rotor -> bm
  - rotor -> gear
  - gear -> load
  - load -> JL
  - load -> bL
  - armature -> current
  - load -> speed
  - load -> angle
