bgc: 1
name: resistive_ladder
description: >-
  Resistive ladder charging a capacitor: V -- R1 -- node a (R2 to ground) -- R3 -- node c (C to
  ground). With R1 in resistance causality the resistors form an algebraic loop, which bgc solves
  symbolically.
parameters:
  R1: 100.0
  R2: 220.0
  R3: 47.0
  C: 1.0e-4
inputs: [V]
elements:
  source: {type: Se, effort: V}
  s1:     {type: "1"}
  r1:     {type: R, resistance: R1}
  a:      {type: "0"}
  r2:     {type: R, resistance: R2}
  s3:     {type: "1"}
  r3:     {type: R, resistance: R3}
  c:      {type: "0"}
  cap:    {type: C, capacitance: C}
  v_a:    {type: De, measures: effort, signal: u_a}
  i_in:   {type: Df, measures: flow, signal: i_source}
bonds:
  - source -> s1
  - s1 -> r1
  - s1 -> a
  - a -> r2
  - a -> s3
  - s3 -> r3
  - s3 -> c
  - c -> cap
  - a -> v_a
  - s1 -> i_in
