bgc: 1
name: three_tank_torricelli
description: >-
  The three-tank benchmark with Torricelli valves: two pumps fill tanks 1 and 2, tank 1 drains
  into tank 3 and tank 3 into tank 2, tank 2 drains out; the flow through a valve is
  az*S*sign(dh)*sqrt(2*g*|dh|) for the level difference dh across it. The three levels are
  measured. The effort of every bond is a level (m), its flow a volume flow (m^3/s); the
  states are the volumes q_C1, q_C3, q_C2 (m^3).
parameters:
  A: {value: 0.0154, unit: m^2, description: cross-section of each tank}
  Sn: {value: 5.0e-5, unit: m^2, description: cross-section of each valve}
  az13: {value: 0.5, description: outflow coefficient of the valve between tanks 1 and 3}
  az32: {value: 0.5, description: outflow coefficient of the valve between tanks 3 and 2}
  az20: {value: 0.6, description: outflow coefficient of the outlet of tank 2}
  g: {value: 9.81, unit: m/s^2}
inputs:
  - {name: Q1, unit: m^3/s, description: pump 1}
  - {name: Q2, unit: m^3/s, description: pump 2}
elements:
  pump1: {type: Sf, flow: Q1}
  pump2: {type: Sf, flow: Q2}
  tank1: {type: "0"}
  tank3: {type: "0"}
  tank2: {type: "0"}
  C1: {type: C, capacitance: A, unit: m^3}
  C3: {type: C, capacitance: A, unit: m^3}
  C2: {type: C, capacitance: A, unit: m^3}
  valve13: {type: "1"}
  valve32: {type: "1"}
  outlet: {type: "1"}
  R13v: {type: R, law: "f = az13*Sn*sign(e)*sqrt(2*g*abs(e))"}
  R32v: {type: R, law: "f = az32*Sn*sign(e)*sqrt(2*g*abs(e))"}
  R20v: {type: R, law: "f = az20*Sn*sign(e)*sqrt(2*g*abs(e))"}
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
observer:
  form: direct
  # The operating region is our choice, not the benchmark's: levels between 1 cm and 62 cm
  # (the tanks' height), with tank 1 at least 1 cm above tank 3 and tank 3 at least 1 cm
  # above tank 2 (the flow direction of normal operation). sqrt|dh| is not Lipschitz at
  # dh = 0, so without the level differences no box gives a finite bound; over this region
  # the bound holds and the observer projects its estimate into the region before phi.
  ranges:
    q_C1: [1.54e-4, 9.548e-3]    # h1 in [0.01, 0.62] m, times A = 0.0154 m^2
    q_C3: [1.54e-4, 9.548e-3]
    q_C2: [1.54e-4, 9.548e-3]
  region:
    - "h1 - h3 >= 0.01"
    - "h3 - h2 >= 0.01"
