bgc: 1
name: chain_5
description: Chain of 5 mass-spring-damper cells driven by a force F.
parameters: {m: 1.0, b: 0.5, k_s: 2.0}
inputs: [F]
elements:
  src: {type: Se, effort: F}
  j1: {type: "1"}
  I_1: {type: I, inertance: m}
  R_1: {type: R, resistance: b}
  c1: {type: "0"}
  C_1: {type: C, capacitance: 1/k_s}
  v1: {type: Df, measures: flow}
  j2: {type: "1"}
  I_2: {type: I, inertance: m}
  R_2: {type: R, resistance: b}
  c2: {type: "0"}
  C_2: {type: C, capacitance: 1/k_s}
  v2: {type: Df, measures: flow}
  j3: {type: "1"}
  I_3: {type: I, inertance: m}
  R_3: {type: R, resistance: b}
  c3: {type: "0"}
  C_3: {type: C, capacitance: 1/k_s}
  v3: {type: Df, measures: flow}
  j4: {type: "1"}
  I_4: {type: I, inertance: m}
  R_4: {type: R, resistance: b}
  c4: {type: "0"}
  C_4: {type: C, capacitance: 1/k_s}
  v4: {type: Df, measures: flow}
  j5: {type: "1"}
  I_5: {type: I, inertance: m}
  R_5: {type: R, resistance: b}
  c5: {type: "0"}
  C_5: {type: C, capacitance: 1/k_s}
  v5: {type: Df, measures: flow}
bonds:
  - src -> j1
  - j1 -> I_1
  - j1 -> R_1
  - j1 -> c1
  - c1 -> C_1
  - j1 -> v1
  - c1 -> j2
  - j2 -> I_2
  - j2 -> R_2
  - j2 -> c2
  - c2 -> C_2
  - j2 -> v2
  - c2 -> j3
  - j3 -> I_3
  - j3 -> R_3
  - j3 -> c3
  - c3 -> C_3
  - j3 -> v3
  - c3 -> j4
  - j4 -> I_4
  - j4 -> R_4
  - j4 -> c4
  - c4 -> C_4
  - j4 -> v4
  - c4 -> j5
  - j5 -> I_5
  - j5 -> R_5
  - j5 -> c5
  - c5 -> C_5
  - j5 -> v5
