bgc: 1
name: series_rlc
description: Series RLC circuit driven by a voltage source, with a current sensor and a capacitor voltage sensor.
parameters:
  R: {value: 10.0, unit: ohm, description: resistance}
  L: {value: 0.5, unit: H, description: inductance}
  C: {value: 1.0e-3, unit: F, description: capacitance}
inputs: [V]
elements:
  source:  {type: Se, effort: V}
  loop:    {type: "1"}            # the series current
  r1:      {type: R, resistance: R}
  l1:      {type: I, inertance: L}
  node:    {type: "0"}            # the capacitor voltage
  c1:      {type: C, capacitance: C}
  ammeter: {type: Df, measures: flow, signal: i}
  voltmeter: {type: De, measures: effort, signal: v_C}
bonds:
  - source -> loop
  - loop -> r1
  - loop -> l1
  - loop -> node
  - node -> c1
  - loop -> ammeter
  - node -> voltmeter
