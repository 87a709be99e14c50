"""The operating region: parsing, rigorous ranges, local Lipschitz bounds, the projection, and
the Torricelli three-tank observer simulated against scipy on hand-written plant equations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from bgc.bondgraph.errors import ModelError
from bgc.bondgraph.loader import load_model_text
from bgc.bondgraph.region import Region
from bgc.codegen import load_python
from bgc.codegen.c_loader import load_c
from bgc.codegen.runtime import project_polyhedron
from bgc.synthesis.stage import observer_stage

from .conftest import assert_same_steps, compile_cli, compile_text, document, needs_cc

A_TANK, SN, G = 0.0154, 5.0e-5, 9.81
AZ13, AZ32, AZ20 = 0.5, 0.5, 0.6

ONE_TANK = """bgc: 1
name: one_tank
parameters: {A: 0.5, k: 0.2}
inputs: [Q]
elements:
  pump: {type: Sf, flow: Q}
  tank: {type: "0"}
  C1: {type: C, capacitance: A}
  valve: {type: R, law: "f = k*sign(e)*sqrt(abs(e))"}
  h: {type: De, measures: effort}
bonds: [pump -> tank, tank -> C1, tank -> valve, tank -> h]
"""


def _valve(az: float, dh: np.ndarray) -> np.ndarray:
    return az * SN * np.sign(dh) * np.sqrt(2 * G * np.abs(dh))


def tank_phi(x: np.ndarray) -> np.ndarray:
    """The three-tank's nonlinear part, written from the physics (states: volumes q1, q3,
    q2; levels h = q / A)."""
    h1, h3, h2 = x / A_TANK
    f13, f32, f20 = _valve(AZ13, h1 - h3), _valve(AZ32, h3 - h2), _valve(AZ20, h2)
    return np.array([-f13, f13 - f32, f32 - f20])


def sample_region(region: Region, count: int, rng) -> np.ndarray:
    """Uniform points of the region, by rejection from its box."""
    lower, upper = np.array(region.lower), np.array(region.upper)
    points: list[np.ndarray] = []
    while len(points) < count:
        x = rng.uniform(lower, upper)
        if region.contains(x, tolerance=0.0):
            points.append(x)
    return np.array(points)


def test_region_problems_are_reported_at_once_with_lines(tmp_path):
    # the structure is checked when the model loads, with the rest of the model
    structure = ONE_TANK + 'observer:\n  region:\n    - "h == 1"\n    - 3\n    - "h >= "\n'
    with pytest.raises(ModelError) as caught:
        load_model_text(structure)
    by_line = {p.line: p.message for p in caught.value.problems}
    assert set(by_line) == {14, 15, 16}, by_line
    assert "exactly one '>=' or '<='" in by_line[14] and "as text" in by_line[15]
    assert "an expression on each side" in by_line[16]
    # names and linearity once the plant's states are known: every problem at once
    text = (
        ONE_TANK
        + """observer:
  ranges: {q_C1: [0.0, 1.0]}
  region:
    - "h >= 0.01"
    - "h**2 >= 0.01"
    - "h + Q >= 0"
    - "h + nope >= 0"
    - "A >= 0"
"""
    )
    with pytest.raises(ModelError) as caught:
        observer_stage(compile_text(text))
    by_line = {p.line: p.message for p in caught.value.problems}
    assert set(by_line) == {16, 17, 18, 19}, by_line
    assert "linear in the states" in by_line[16]
    assert "input" in by_line[17] and "Q" in by_line[17]
    assert "nope" in by_line[18]
    assert "reads no state" in by_line[19]
    compile_cli(tmp_path, text, status=2)


def test_an_empty_region_is_an_error():
    text = ONE_TANK + 'observer: {ranges: {q_C1: [0.0, 0.5]}, region: ["h >= 2"]}\n'
    with pytest.raises(ModelError, match="the region is empty"):
        observer_stage(compile_text(text))


def test_one_tank_bound_is_the_hand_derived_one():
    """x' = Q - k sqrt(x/A) for x/A >= 0.04: |d phi/dx| <= k / (2 A sqrt(0.04)) = 1.0."""
    plant = compile_text(ONE_TANK + 'observer: {region: ["h >= 0.04"]}\n')
    assert plant.lipschitz.local
    assert math.isclose(plant.lipschitz.bound, 0.2 / (2 * 0.5 * 0.2), rel_tol=1e-9)
    # without the region it is not Lipschitz at all
    assert not compile_text(ONE_TANK).lipschitz.globally_lipschitz


def test_without_a_region_the_observer_says_how_to_declare_one():
    """The square-root law without a region: min-mu has no gamma, and the reason names the
    sections that would give one (with the region the same plant certifies)."""
    result = observer_stage(compile_text(ONE_TANK + "observer: {}\n"))
    assert result.design is not None and result.design.status == "not-lipschitz"
    assert "observer.ranges and observer.region" in result.design.reason
    local = observer_stage(compile_text(ONE_TANK + 'observer: {region: ["h >= 0.04"]}\n'))
    assert local.design is not None and local.design.certified, local.design.reason


def test_linear_ranges_are_rigorous_against_vertex_enumeration():
    rng = np.random.default_rng(7)
    for _ in range(40):
        n, k = 3, int(rng.integers(1, 4))
        normals = rng.normal(size=(k, n))
        centre = rng.uniform(-0.5, 0.5, size=n)
        offsets = normals @ centre - rng.uniform(0.05, 0.5, size=k)
        region = Region(
            ("a", "b", "c"),
            (),
            (-1.0,) * n,
            (1.0,) * n,
            (),
            (),
            tuple(map(tuple, normals)),
            tuple(offsets),
            ("",) * k,
        )
        G, h, _ = region.rows()
        vertices = []
        for rows in itertools.combinations(range(len(h)), n):
            M = G[list(rows)]
            if abs(np.linalg.det(M)) < 1e-9:
                continue
            v = np.linalg.solve(M, h[list(rows)])
            if np.all(G @ v - h >= -1e-9):
                vertices.append(v)
        c = rng.normal(size=n)
        values = [c @ v for v in vertices]
        enclosure = region.linear_range(c)
        assert enclosure.lo <= min(values) + 1e-12 and enclosure.hi >= max(values) - 1e-12
        assert enclosure.hi - enclosure.lo <= (max(values) - min(values)) + 1e-7


def test_three_tank_lipschitz_bounds_hold_at_sampled_points(zoo):
    """The bound of phi (2-norm, in x) and Upsilon's entries are at least every sampled
    Jacobian norm, from central differences of the hand-written phi at random points of the
    region; the bound is within a factor 2 of the largest sampled value here."""
    compiled = zoo["three_tank_torricelli"]
    plant = compiled.plant
    region = plant.region
    rng = np.random.default_rng(3)
    points = sample_region(region, 3000, rng)
    # the corner where both level differences are smallest, where the bound is attained
    worst = 0.0
    for x in points:
        step = 1e-9
        J = np.column_stack(
            [(tank_phi(x + step * e) - tank_phi(x - step * e)) / (2 * step) for e in np.eye(3)]
        )
        worst = max(worst, float(np.linalg.norm(J, 2)))
    bound = plant.lipschitz.bound
    assert bound >= worst
    assert worst >= 0.5 * bound, (worst, bound)
    # Upsilon: |d/dh1 of az13 Sn sqrt(2 g (h1 - h3))| <= az13 Sn sqrt(2 g) / (2 sqrt(0.01))
    k13 = AZ13 * SN * math.sqrt(2 * G) / (2 * math.sqrt(0.01))
    k20 = AZ20 * SN * math.sqrt(2 * G) / (2 * math.sqrt(0.01))
    assert compiled.diagnosis is not None and compiled.observer is not None
    ups = np.array(compiled.diagnosis.upsilon.numeric)
    rows, outputs = (
        list(compiled.diagnosis.form.rows),
        [y.func.__name__ for y in compiled.diagnosis.form.outputs],
    )
    assert math.isclose(ups[rows.index("h1"), outputs.index("h1")], k13, rel_tol=1e-9)
    assert math.isclose(ups[rows.index("h2"), outputs.index("h2")], k13 + k20, rel_tol=1e-9)
    assert compiled.observer.design.certified
    assert compiled.diagnosis.earr is not None and compiled.diagnosis.iearr is not None


@pytest.mark.parametrize("seed", range(3))
def test_projection_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(150):
        n, k = int(rng.integers(1, 6)), int(rng.integers(1, 10))
        G = rng.normal(size=(k, n))
        inside = rng.normal(size=n)
        h = G @ inside - rng.uniform(0, 1, size=k)
        z = 3 * rng.normal(size=n)
        x = project_polyhedron(z, G, h)
        reference = minimize(
            lambda v, z=z: 0.5 * ((v - z) ** 2).sum(),
            inside,
            jac=lambda v, z=z: v - z,
            method="SLSQP",
            constraints=[
                {"type": "ineq", "fun": lambda v, G=G, h=h: G @ v - h, "jac": lambda v, G=G: G}
            ],
            options={"ftol": 1e-15, "maxiter": 1000},
        )
        assert np.all(G @ x - h >= -1e-10)
        worst = max(worst, float(np.abs(reference.x - x).max()))
    assert worst < 1e-7
    # a box: the projection is the clamp
    z = rng.normal(size=4) * 3
    box = np.vstack([np.eye(4), -np.eye(4)])
    np.testing.assert_allclose(
        project_polyhedron(z, box, np.r_[-np.ones(4), -np.ones(4)]), np.clip(z, -1, 1), atol=1e-15
    )


def _tank_rhs(_, h, q1, q2):
    h1, h3, h2 = h
    f13, f32, f20 = (_valve(AZ13, h1 - h3), _valve(AZ32, h3 - h2), _valve(AZ20, h2))
    return [(q1 - f13) / A_TANK, (f13 - f32) / A_TANK, (q2 + f32 - f20) / A_TANK]


def _inputs():
    k = SN * math.sqrt(2 * G)  # equilibrium h = (0.6, 0.4, 0.2)
    q1 = AZ13 * k * math.sqrt(0.2)
    return q1, AZ20 * k * math.sqrt(0.2) - q1


def _levels(times: np.ndarray, h0, q1: float, q2: float) -> np.ndarray:
    """The levels from h0 at the times, by scipy on the hand-written tank equations."""
    run = solve_ivp(
        _tank_rhs, (0, times[-1]), h0, t_eval=times, args=(q1, q2), rtol=1e-11, atol=1e-14
    )
    return run.y.T


def test_three_tank_observer_error_decays_in_the_region(zoo, zoo_outdirs):
    """The continuous observer x_hat' = A x_hat + B u + phi(P x_hat) + L (y - C x_hat), with
    bgc's certified L and P the projection, against the plant integrated by scipy from the
    physics: the error decays at least like the certificate's exp(-beta t) and the plant
    stays in the region. Then the generated Python detector on sampled data."""
    compiled = zoo["three_tank_torricelli"]
    assert compiled.observer is not None
    design = compiled.observer.design
    L, beta = design.L, design.settings.beta
    P = design.variables["P"]
    region = compiled.plant.region
    Gr, hr, _ = region.rows()
    q1, q2 = _inputs()
    C = np.eye(3) / A_TANK

    def joint(t, z):
        x, xh = z[:3], z[3:]
        dx = np.array(_tank_rhs(t, x / A_TANK, q1, q2)) * A_TANK
        px = project_polyhedron(xh, Gr, hr)
        dxh = tank_phi(px) + np.array([q1, 0.0, q2]) + L @ (C @ x - C @ xh)
        return np.r_[dx, dxh]

    x0 = np.array([0.3, 0.2, 0.1]) * A_TANK
    xh0 = np.array([0.1, 0.3, 0.5]) * A_TANK  # outside the region (h1 < h3)
    t = np.linspace(0, 10, 201)
    sol = solve_ivp(
        joint, (0, 10), np.r_[x0, xh0], t_eval=t, rtol=1e-10, atol=1e-14, method="LSODA"
    )
    x, xh = sol.y[:3].T, sol.y[3:].T
    assert all(region.contains(v, tolerance=1e-12) for v in x)
    e = xh - x
    V = np.einsum("ki,ij,kj->k", e, P, e)
    # V(t) <= exp(-2 beta t) V(0) up to the integrator's accuracy
    assert np.all(np.exp(-2 * beta * t) * V[0] * (1 + 1e-6) + 1e-24 >= V)
    assert np.linalg.norm(e[-1]) < 1e-4 * np.linalg.norm(e[0])

    # the generated detector, sampled at dt: the continuous observer's estimate at the
    # samples (the order in dt is tested on a plant that keeps moving: test_scenarios.py)
    module = load_python(zoo_outdirs["three_tank_torricelli"], "three_tank_torricelli")
    errors = []
    for dt in (0.02, 0.005):
        times = np.arange(0, 10, dt)
        h = _levels(times, x0 / A_TANK, q1, q2)
        continuous = (
            solve_ivp(
                joint,
                (0, times[-1]),
                np.r_[x0, xh0],
                t_eval=times,
                rtol=1e-11,
                atol=1e-14,
                method="LSODA",
            )
            .y[3:]
            .T
        )
        detector = module.Detector(dt=dt, x_hat0=xh0, samples=50)
        u = np.array([q1, q2])
        estimates, flags = [], []
        for k in range(len(times)):
            flags.append(detector.step(h[k], u)["outside"])
            estimates.append(detector.x_hat)  # the estimate at sample k
        error = np.linalg.norm(np.array(estimates) - h * A_TANK, axis=1)
        # flagged exactly while the estimate at the sample is outside (the plant is inside);
        # the start is outside, and the estimate enters and stays
        outside = [not region.contains(v, tolerance=1e-12) for v in estimates]
        assert flags == outside and flags[0] and detector.outside == sum(flags)
        assert not any(flags[flags.index(False) :])
        assert error[-1] < 1e-3 * error[0]
        errors.append(np.abs(np.array(estimates) - continuous).max())
        # run() gives the same numbers and flags as step()
        again = module.Detector(dt=dt, x_hat0=xh0, samples=50)
        block = again.run(h, np.tile(u, (len(times), 1)))
        assert list(block["outside"]) == flags
        # the least-norm gain's observer (modes at -66 rad/s) follows the continuous one to
        # 3.9e-6 of its size at dt = 0.02 and 9.7e-7 at 0.005: first order, the estimate
        # starting outside the region, where the projection has a kink
        assert errors[-1] < 1e-5 * np.abs(continuous).max()
    assert errors[1] < errors[0] / 2  # a 4 times smaller dt: at least first order


def test_measured_outputs_outside_the_region_are_flagged(zoo_outdirs):
    module = load_python(zoo_outdirs["three_tank_torricelli"], "three_tank_torricelli")
    q1, q2 = _inputs()
    inside = np.array([0.6, 0.4, 0.2])
    detector = module.Detector(dt=0.01, x_hat0=inside * A_TANK, samples=5)
    assert not detector.step(inside, [q1, q2])["outside"]
    assert detector.step([0.4, 0.4, 0.2], [q1, q2])["outside"]  # h1 - h3 = 0 < 0.01
    assert detector.outside == 1


@needs_cc
def test_c_detector_projects_and_flags_like_python(zoo_outdirs):
    out = zoo_outdirs["three_tank_torricelli"]
    py, c = load_python(out, "three_tank_torricelli"), load_c(out)
    q1, q2 = _inputs()
    dt = 0.01
    times = np.arange(0, 3, dt)
    h = _levels(times, [0.3, 0.2, 0.1], q1, q2)
    h[100] = [0.3, 0.35, 0.1]  # a measured sample outside the region
    start = np.array([0.1, 0.3, 0.5]) * A_TANK
    ours, theirs = (
        py.Detector(dt=dt, x_hat0=start, samples=20),
        c.detector(dt, x_hat0=start, samples=20),
    )
    a = [ours.step(h[k], [q1, q2]) for k in range(len(times))]
    b = [theirs.step(h[k], [q1, q2]) for k in range(len(times))]
    assert [s["outside"] for s in a] == [s["outside"] for s in b]
    assert theirs.outside == ours.outside >= 2  # the outlier, and the estimate it drives out
    assert_same_steps(a, b, keys=("e",))


def test_json_and_report_say_the_guarantee_is_local(zoo_outdirs):
    out = zoo_outdirs["three_tank_torricelli"]
    record = document(out)
    lipschitz = record["plant"]["lipschitz"]
    assert lipschitz["local"] and "h1 - h3 >= 0.01" in lipschitz["region"]
    assert record["observer"]["region"]["local"]
    report = (out / "three_tank_torricelli.md").read_text()
    assert "local to the operating region" in report
