bgc: 1
name: three_tank
description: >-
  The three-tank benchmark of fault diagnosis: two pumps fill tanks 1 and 2, tank 1 drains
  into tank 3 and tank 3 into tank 2 through valves, tank 2 drains out; the three levels are
  measured. Laminar valves (flow proportional to the level difference), the effort of every
  bond is a level and its flow a volume flow.
parameters:
  A1: {value: 0.0154, unit: m^2, description: cross-section of tank 1}
  A2: {value: 0.0154, unit: m^2, description: cross-section of tank 2}
  A3: {value: 0.0154, unit: m^2, description: cross-section of tank 3}
  R13: {value: 2000.0, unit: s/m^2, description: valve between tanks 1 and 3}
  R32: {value: 2000.0, unit: s/m^2, description: valve between tanks 3 and 2}
  R20: {value: 1500.0, unit: s/m^2, description: outflow valve of tank 2}
inputs:
  - {name: Q1, unit: m^3/s, description: pump 1}
  - {name: Q2, unit: m^3/s, description: pump 2}
elements:
  pump1: {type: Sf, flow: Q1}
  pump2: {type: Sf, flow: Q2}
  tank1: {type: "0"}
  tank3: {type: "0"}
  tank2: {type: "0"}
  C1: {type: C, capacitance: A1, unit: m^3}
  C3: {type: C, capacitance: A3, unit: m^3}
  C2: {type: C, capacitance: A2, unit: m^3}
  valve13: {type: "1"}
  valve32: {type: "1"}
  outlet: {type: "1"}
  R13v: {type: R, resistance: R13}
  R32v: {type: R, resistance: R32}
  R20v: {type: R, resistance: R20}
  h1: {type: De, measures: effort, unit: m}
  h3: {type: De, measures: effort, unit: m}
  h2: {type: De, measures: effort, unit: m}
bonds:
  - pump1 -> tank1
  - tank1 -> C1
  - tank1 -> valve13
  - valve13 -> R13v
  - valve13 -> tank3
  - tank3 -> C3
  - tank3 -> valve32
  - valve32 -> R32v
  - valve32 -> tank2
  - pump2 -> tank2
  - tank2 -> C2
  - tank2 -> outlet
  - outlet -> R20v
  - tank1 -> h1
  - tank3 -> h3
  - tank2 -> h2
