"""Each zoo model's equations against equations derived by hand.

The references below are written from the physics of each system (Newton,
Kirchhoff), not from bgc's output; comparison is symbolic.
"""

from __future__ import annotations

import sympy

from .conftest import same, symbols_of


def check_rates(plant, expected: dict[str, str]) -> None:
    eqs = plant.equations
    names = symbols_of(eqs)
    assert [s.name for s in eqs.states] == list(expected)
    for state, reference in expected.items():
        got = eqs.rates[names[state]]
        assert same(got, sympy.sympify(reference, locals=names)), (state, got, reference)


def check_outputs(plant, expected: dict[str, str]) -> None:
    eqs = plant.equations
    names = symbols_of(eqs)
    assert list(eqs.outputs) == list(expected)
    for output, reference in expected.items():
        assert same(eqs.outputs[output], sympy.sympify(reference, locals=names)), output


def test_single_link_manipulator_is_the_paper_68_to_71(manipulator):
    # Paper (68)-(71) with x1 = p_I_m = Jm*omega_m, x2 = q_C_s = theta_m - theta_l,
    # x3 = p_I_l = Jl*omega_l, x4 = theta_l; ERRATA 1 and 2 (A(2,3) = -1/Jl, A(3,4) = 0).
    check_rates(
        manipulator,
        {
            "p_I_m": "-B/Jm*p_I_m - K*q_C_s + k_tau*u",
            "q_C_s": "p_I_m/Jm - p_I_l/Jl",
            "p_I_l": "K*q_C_s - m*g*h*sin(theta_l)",
            "theta_l": "p_I_l/Jl",
        },
    )
    check_outputs(manipulator, {"y1": "q_C_s + theta_l", "y2": "theta_l"})
    eqs = manipulator.equations
    assert [str(o.signal) for o in eqs.offsets] == ["theta_m"]
    assert eqs.offsets[0].value == 0.0
    assert same(
        eqs.signals["theta_m"],
        sympy.Symbol("q_C_s", real=True) + sympy.Symbol("theta_l", real=True),
    )


def test_manipulator_as_printed_has_three_states_and_dependent_motor_inertia(zoo):
    # ERRATA 7: Se:V -> GY:k_tau imposes omega_m = V/k_tau; I:Jm is dependent.
    plant = zoo["single_link_manipulator_voltage"].plant
    check_rates(
        plant,
        {
            "q_C_s": "V/k_tau - p_I_l/Jl",
            "p_I_l": "K*q_C_s - m*g*h*sin(theta_l)",
            "theta_l": "p_I_l/Jl",
        },
    )
    check_outputs(plant, {"y1": "q_C_s + theta_l", "y2": "theta_l"})
    eqs = plant.equations
    assert eqs.causality.storage["I_m"] == "derivative"
    names = symbols_of(eqs)
    assert same(eqs.dependent["I_m"], sympy.sympify("Jm*V/k_tau", locals=names))
    assert any("I_m" in w and "derivative" in w for w in eqs.warnings)


def test_series_rlc(zoo):
    # L di/dt = V - R i - v_C, C dv_C/dt = i; p = L i, q = C v_C.
    plant = zoo["series_rlc"].plant
    check_rates(plant, {"p_l1": "V - R*p_l1/L - q_c1/C", "q_c1": "p_l1/L"})
    check_outputs(plant, {"ammeter": "p_l1/L", "voltmeter": "q_c1/C"})


def test_dc_motor_with_rigid_gearbox(zoo):
    # Electrical: L_a di/dt = V - R_a i - k_m w.  Rigid gear w_L = n w: the reflected
    # load adds n^2 J_L to the rotor inertia and n^2 b_L to its friction:
    # (J_m + n^2 J_L) dw/dt = k_m i - (b_m + n^2 b_L) w, with p_Jm = J_m w.
    plant = zoo["dc_motor_gearbox"].plant
    check_rates(
        plant,
        {
            "p_La": "V - R_a*p_La/L_a - k_m*p_Jm/J_m",
            "p_Jm": "J_m*(k_m*p_La/L_a - (b_m + n**2*b_L)*p_Jm/J_m)/(J_m + n**2*J_L)",
            "theta_L": "n*p_Jm/J_m",
        },
    )
    check_outputs(plant, {"current": "p_La/L_a", "speed": "n*p_Jm/J_m", "angle": "theta_L"})
    eqs = plant.equations
    assert eqs.causality.storage == {"La": "integral", "Jm": "integral", "JL": "derivative"}
    assert any("JL" in w for w in eqs.warnings)


def test_resistive_ladder_algebraic_loop(zoo):
    # Node a: (V - u_a)/R1 = u_a/R2 + (u_a - u_c)/R3, u_c = q/C; dq/dt = (u_a - u_c)/R3.
    plant = zoo["resistive_ladder"].plant
    names = symbols_of(plant.equations)
    V, R1, R2, R3, C, q = (names[k] for k in ("V", "R1", "R2", "R3", "C", "q_cap"))
    u_c = q / C
    u_a = (V / R1 + u_c / R3) / (1 / R1 + 1 / R2 + 1 / R3)
    eqs = plant.equations
    assert same(eqs.rates[q], (u_a - u_c) / R3)
    assert same(eqs.outputs["v_a"], u_a)
    assert same(eqs.outputs["i_in"], (V - u_a) / R1)
    assert len(eqs.loops) == 1
    assert {"r1", "r2", "r3"} <= set(eqs.loops[0].elements)
    assert any("algebraic loop" in w and "r1" in w for w in eqs.warnings)


def test_chain_of_five_cells(zoo):
    # Mass k: m v_k' = k_s (x_{k-1} - x_k) - b v_k (+ F for the first); spring k: x_k' =
    # v_k - v_{k+1}, the last spring tied to a wall.
    plant = zoo["chain_5"].plant
    expected = {}
    for k in range(1, 6):
        force = "F" if k == 1 else f"k_s*q_C_{k - 1}"
        expected[f"p_I_{k}"] = f"{force} - k_s*q_C_{k} - b*p_I_{k}/m"
        expected[f"q_C_{k}"] = f"p_I_{k}/m" + (f" - p_I_{k + 1}/m" if k < 5 else "")
    check_rates(
        plant,
        dict(
            sorted(expected.items(), key=lambda kv: (int(kv[0].rsplit("_", 1)[1]), kv[0][0] == "q"))
        ),
    )
    check_outputs(plant, {f"v{k}": f"p_I_{k}/m" for k in range(1, 6)})


def test_dc_motor_with_a_flexible_shaft(zoo):
    # Armature: L_a di/dt = V - R_a i - km w_m.  Rotor: J_m dw_m/dt = km i - b_m w_m - tau,
    # shaft torque tau = K_s * twist, d twist/dt = w_m - w_L.  Load: J_L dw_L/dt = tau - b_L w_L.
    plant = zoo["dc_motor_flexible_shaft"].plant
    check_rates(
        plant,
        {
            "p_La": "V - R_a*p_La/L_a - km*p_Jm/J_m",
            "p_Jm": "km*p_La/L_a - b_m*p_Jm/J_m - K_s*q_Ks",
            "q_Ks": "p_Jm/J_m - p_JL/J_L",
            "p_JL": "K_s*q_Ks - b_L*p_JL/J_L",
        },
    )
    check_outputs(plant, {"i_a": "p_La/L_a", "w_L": "p_JL/J_L"})


def test_hydraulic_cylinder(zoo):
    # Chamber (volume state V_f = C_h p): dV_f/dt = Q - A v - p/R_l.  Piston (momentum
    # m v): d(m v)/dt = A p - b v - F_c tanh(v/v_s) - k x, dx/dt = v.
    plant = zoo["hydraulic_cylinder"].plant
    check_rates(
        plant,
        {
            "q_fluid": "Q - A*p_mass/m - q_fluid/(C_h*R_l)",
            "p_mass": "A*q_fluid/C_h - b*p_mass/m - F_c*tanh(p_mass/(m*v_s)) - k*q_spring",
            "q_spring": "p_mass/m",
        },
    )
    check_outputs(plant, {"p": "q_fluid/C_h", "v": "p_mass/m", "xpos": "q_spring"})


def test_three_tank(zoo):
    # Levels h_i = V_i/A_i; laminar valves: q13 = (h1 - h3)/R13, q32 = (h3 - h2)/R32,
    # q20 = h2/R20.  dV1/dt = Q1 - q13, dV3/dt = q13 - q32, dV2/dt = Q2 + q32 - q20.
    plant = zoo["three_tank"].plant
    h1, h2, h3 = "q_C1/A1", "q_C2/A2", "q_C3/A3"
    check_rates(
        plant,
        {
            "q_C1": f"Q1 - ({h1} - {h3})/R13",
            "q_C3": f"({h1} - {h3})/R13 - ({h3} - {h2})/R32",
            "q_C2": f"Q2 + ({h3} - {h2})/R32 - {h2}/R20",
        },
    )
    check_outputs(plant, {"h1": h1, "h3": h3, "h2": h2})
