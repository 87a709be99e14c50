bgc: 1
name: single_link_manipulator_uncertain
description: >-
  The paper's single-link manipulator (single_link_manipulator.yaml) with the parametric
  uncertainty its sec. 3.4 discusses declared, for the ARRs' adaptive thresholds.
# The uncertainty of the friction, spring and gravity parameters (the paper discusses it but
# gives no values; these are ours): B 20 %, K 10 %, m 10 %, h 5 %. It gives the ARRs their
# adaptive thresholds, and the observer design takes it as disturbance columns, which need the
# ranges of the states it multiplies (observer.ranges, ours, covering the paper's runs). The
# paper's example itself (single_link_manipulator.yaml) declares none, so that its observer
# stays the paper's.
parameters:                      # name: number, or {value, unit, description, uncertainty}
  Jm: {value: 3.7e-3, unit: kg*m^2, description: motor inertia}
  Jl: {value: 9.3e-3, unit: kg*m^2, description: link inertia}
  K: {value: 0.18, unit: N*m/rad, description: torsional spring constant, uncertainty: 10%}
  B: {value: 4.6e-3, unit: N*m*s/rad, description: motor viscous friction, uncertainty: 20%}
  k_tau: {value: 0.08, unit: N*m/A, description: amplifier/torque gain}
  m: {value: 0.21, unit: kg, description: link mass, uncertainty: 10%}
  h: {value: 0.15, unit: m, description: link centre of mass, uncertainty: 5%}
  g: 9.8
inputs: [{name: u, unit: A, description: motor current command}]
elements:                        # id: {type, ...}; ids are unique identifiers
  amp:     {type: Sf, flow: u}                 # current-mode amplifier
  motor_gy: {type: GY, modulus: k_tau}
  motor:   {type: "1"}
  I_m:     {type: I, inertance: Jm, unit: N*m*s}  # unit: of the state, p
  R_m:     {type: R, resistance: B}
  shaft:   {type: "0"}
  C_s:     {type: C, capacitance: 1/K, unit: rad}
  link:    {type: "1"}
  I_l:     {type: I, inertance: Jl, unit: N*m*s}
  gravity: {type: Se, effort: -m*g*h*sin(theta_l)}
  y1:      {type: Df, measures: displacement, signal: theta_m, unit: rad}
  y2:      {type: Df, measures: displacement, signal: theta_l, unit: rad}
bonds:                           # "a -> b": positive power flows from a to b
  - amp -> motor_gy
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

# Observer design (paper sec. 4): disturbance and fault matrices in the compiled state order
# (p_I_m, q_C_s, p_I_l, theta_l) and the outputs (y1, y2), as printed in the paper.
disturbances:
  D1: [[-0.0004, 0.0001, -0.0001], [-0.3, 0.03, -0.06], [0.0019, 0.0002, -0.0004], [0.1, -0.02, 0.04]]
  D2: [[-0.001, 0, 0.003], [0, -0.010, -0.002]]
faults:
  Q1: [[0.08, 1], [0, 0], [0, 0], [0, 0]]
  Q2: [[0, 0.01], [0.001, 0]]
initial: {x: [0, 0, 0, 0], x_hat: [0, 0, 0, 0]}
observer:
  {form: dilated, objective: min-mu, beta: 1, lambda: 0.2,
   ranges: {p_I_m: [-0.05, 0.05], q_C_s: [-2.5, 2.5]}}

# Detection (paper sec. 4): t0 = 80 samples, L_w = 1000 samples, dt = 1e-4 s. The sliding
# IEARR window T and the threshold margin are ours (the paper gives neither; ERRATA 17).
# The ARRs' noise margin m(t) = 3 sigma_y times the norm of their weights on the samples (the
# encoders' sigma_y is ours). The backward second difference weighs a sample by up to 2/dt^2,
# so at dt = 1e-4 s the margin of these ARRs (which read y'') dominates a(t).
detection:
  {dt: 1.0e-4, t0: 80, L_w: 1000, T: 0.5, margin: 1.2, noise_k: 3,
   sigma_y: {y1: 1.0e-6, y2: 1.0e-6}}

# The paper's five scenarios (sec. 4) with the disturbances (79). Ours, as the paper does not
# state them (ERRATA 17): the input u, the run length, the initial state (zero), the pulse's
# width, that f1 (Q1's column k_tau) is the actuator fault, and the friction fault's profile
# (B ramps to three times its value), which acts on the parameter B in the nonlinear
# equations; the noise seeds.
