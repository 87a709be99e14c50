bgc: 1
name: single_link_manipulator_voltage
description: >-
  The single-link manipulator as the paper's figure describes it (ERRATA 7): an ideal voltage
  source drives the motor gyrator, which imposes the motor speed, so I:Jm is in derivative
  causality and the system has three independent states.
parameters:
  Jm: {value: 3.7e-3, unit: kg*m^2, description: motor inertia}
  Jl: {value: 9.3e-3, unit: kg*m^2, description: link inertia}
  K: {value: 0.18, unit: N*m/rad, description: torsional spring constant}
  B: {value: 4.6e-3, unit: N*m*s/rad, description: motor viscous friction (see ERRATA 3)}
  k_tau: {value: 0.08, unit: V*s/rad, description: motor constant}
  m: 0.21
  h: 0.15
  g: 9.8
inputs: [V]
elements:
  supply:   {type: Se, effort: V}
  motor_gy: {type: GY, modulus: k_tau}
  motor:    {type: "1"}
  I_m:      {type: I, inertance: Jm}
  R_m:      {type: R, resistance: B}
  shaft:    {type: "0"}
  C_s:      {type: C, capacitance: 1/K}
  link:     {type: "1"}
  I_l:      {type: I, inertance: Jl}
  gravity:  {type: Se, effort: -m*g*h*sin(theta_l)}
  y1:       {type: Df, measures: displacement, signal: theta_m}
  y2:       {type: Df, measures: displacement, signal: theta_l}
bonds:
  - supply -> motor_gy
  - motor_gy -> motor
  - motor -> I_m
  - motor -> R_m
  - motor -> shaft
  - shaft -> C_s
  - shaft -> link
  - link -> I_l
  - gravity -> link
  - motor -> y1
  - link -> y2
