"""The generated numpy module ``<name>_residuals.py``.

References: the symbolic expressions evaluated by ``evalf(30)`` at random samples (compared
relative to the sum of the magnitudes of their terms), the in-process lambdified path on a
simulated run, and a separate interpreter where sympy and bgc cannot be imported.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import warnings
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import scipy.linalg
import sympy

from bgc.bondgraph.model import TIME
from bgc.codegen import ir, load_python, runtime
from bgc.codegen.ir import model_digest
from bgc.codegen.kernels import kernel, signal_atoms
from bgc.codegen.lambdified import numeric_residuals
from bgc.codegen.python_module import RUNTIME, _complex_prone, _kernel_source, _point_source
from bgc.codegen.runtime import discretise, expm
from bgc.pipeline import Compiled, run

from .conftest import EXAMPLE, MODELS, ZOO, assert_close, assert_evalf, bgc
from .simulation import simulate


@pytest.fixture(scope="module")
def generated(zoo, zoo_outdirs) -> dict[str, tuple[Compiled, ModuleType]]:
    return {name: (zoo[name], load_python(zoo_outdirs[name], name)) for name in ZOO}


@pytest.mark.parametrize("name", ZOO)
def test_plant_functions_match_evalf(generated, name):
    compiled, module = generated[name]
    plant = compiled.plant
    equations = plant.equations
    rng = np.random.default_rng(11)
    x = rng.uniform(-2, 2, size=(4, len(plant.states)))
    u = rng.uniform(-2, 2, size=(4, len(plant.inputs)))
    rates = module.state_derivative(x, u if plant.inputs else None)
    outs = module.outputs(x, u if plant.inputs else None)
    parameters = {s: sympy.Float(v, 30) for s, v in equations.model.parameter_values.items()}
    for k in range(len(x)):
        point = {
            **parameters,
            **{s: sympy.Float(v, 30) for s, v in zip(plant.states, x[k], strict=True)},
            **{s: sympy.Float(v, 30) for s, v in zip(plant.inputs, u[k], strict=True)},
        }
        for i, state in enumerate(plant.states):
            assert_evalf(rates[k, i], equations.rates[state], point)
        for i, output in enumerate(plant.outputs):
            assert_evalf(outs[k, i], equations.outputs[output], point)


@pytest.mark.parametrize("name", ZOO)
def test_arr_and_earr_kernels_match_evalf(generated, name):
    compiled, module = generated[name]
    diagnosis = compiled.diagnosis
    if diagnosis is None or not diagnosis.arrs.arrs:
        pytest.skip("no ARRs")
    parameters = {s: sympy.Float(v, 30) for s, v in compiled.model.parameter_values.items()}
    rng = np.random.default_rng(5)
    kernels = [("_arrs", [a.expression for a in diagnosis.arrs.arrs])]
    if diagnosis.earr is not None and diagnosis.form.rows:
        kernels += [("_earr_exact", diagnosis.earr.exact), ("_earr_linear", diagnosis.earr.linear)]
    for kernel_name, expressions in kernels:
        slots = getattr(module, kernel_name.upper() + "_SLOTS")
        if any(kind != "signal" for kind, _, _ in slots):
            continue  # integrals and time are checked through the batch functions
        S = rng.uniform(-1.5, 1.5, size=(3, len(slots)))
        values = getattr(module, kernel_name)(S, module.PARAMETERS)
        for k in range(len(S)):
            point = dict(parameters)
            for expression in expressions:
                for (signal, order), atom in signal_atoms(expression).items():
                    point[atom] = sympy.Float(S[k, slots.index(("signal", signal, order))], 30)
            for i, expression in enumerate(expressions):
                assert_evalf(values[k, i], expression, point)


def test_batch_functions_agree_with_the_in_process_path(generated):
    compiled, module = generated["single_link_manipulator"]
    reference = numeric_residuals(compiled.diagnosis)
    t = np.arange(0, 2, 1e-3)
    rng = np.random.default_rng(3)
    y = np.column_stack([np.sin(3 * t), np.cos(2 * t) * 0.5])
    u = np.sin(t)[:, None]
    e = rng.normal(scale=1e-3, size=(len(t), 2))
    np.testing.assert_allclose(
        module.arrs(t, y, u), reference.arrs(t, y, u), rtol=1e-12, atol=1e-12
    )
    for form in ("linear", "exact"):
        np.testing.assert_allclose(
            module.earrs(t, e, y, u, form=form),
            reference.earrs(t, e, y, u, form=form),
            rtol=1e-12,
            atol=1e-12,
        )
    np.testing.assert_allclose(
        module.iearrs_window(t, e, 200), reference.iearrs_window(t, e, 200), rtol=1e-10, atol=1e-15
    )
    np.testing.assert_allclose(
        module.iearrs_absolute(t, e), reference.iearrs_absolute(t, e), rtol=1e-12, atol=1e-18
    )
    np.testing.assert_allclose(
        module.iearrs_window(t, e, 200, y=y, u=u, form="exact"),
        reference.iearrs_window(t, e, 200, y=y, u=u, form="exact"),
        rtol=1e-10,
        atol=1e-15,
    )


def test_arrs_vanish_on_a_healthy_simulation(generated):
    """An independent simulation (solve_ivp of the symbolic plant) sampled at 1 kHz."""
    compiled, module = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled, t_end=2.0)
    r = module.arrs(t, y, u)
    scale = np.abs(module.arrs(t, y, 2 * u)[10:]).max()  # a 100 % actuator fault
    assert np.nanmax(np.abs(r[10:])) < 1e-4 * scale


def test_parameters_are_overridable_and_checked(generated):
    module = generated["single_link_manipulator"][1]
    x = np.array([[0.1, 0.2, 0.3, 0.4]])
    base = module.state_derivative(x, [[1.0]])
    with pytest.warns(UserWarning, match="observer gain"):
        stiffer = module.state_derivative(x, [[1.0]], params={"K": 0.36})
    assert stiffer[0, 0] - base[0, 0] == pytest.approx(-0.18 * 0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        module.state_derivative(x, [[1.0]], params={"m": 0.3})  # L does not depend on m
    with pytest.raises(ValueError, match="unknown parameter 'KK'"):
        module.state_derivative(x, [[1.0]], params={"KK": 1})


@pytest.mark.parametrize(
    "bad", [np.zeros((3, 3)), np.zeros((0, 4)), np.array([[0.0, np.nan, 0, 0]])]
)
def test_bad_arguments_raise_clear_errors(generated, bad):
    module = generated["single_link_manipulator"][1]
    with pytest.raises(ValueError):
        module.state_derivative(bad, np.zeros((len(bad), 1)))


def test_module_stands_alone(zoo_outdirs, tmp_path: Path):
    module = zoo_outdirs["single_link_manipulator"] / "single_link_manipulator_residuals.py"
    script = f"""
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("sympy", "bgc"):
            raise ImportError(f"{{name}} is blocked")
sys.meta_path.insert(0, Block())
import importlib.util
spec = importlib.util.spec_from_file_location("m", {str(module)!r})
m = importlib.util.module_from_spec(spec)
spec.loader.exec_module(m)
import numpy as np
t = np.arange(0, 0.1, 1e-3)
r = m.arrs(t, np.column_stack([t, t**2]), np.ones((len(t), 1)))
assert "sympy" not in sys.modules and "bgc" not in sys.modules
print(r.shape)
"""
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "(100, 2)"


def test_generated_module_is_byte_identical(tmp_path: Path):
    model = MODELS / "dc_motor_gearbox.yaml"
    for out in ("a", "b"):
        assert bgc("compile", model, "-o", tmp_path / out, "-q") == 0
    first = (tmp_path / "a" / "dc_motor_gearbox_residuals.py").read_bytes()
    assert first == (tmp_path / "b" / "dc_motor_gearbox_residuals.py").read_bytes()
    assert bgc("compile", model, "-o", tmp_path / "c", "-q", "--target", "none") == 0
    assert not (tmp_path / "c" / "dc_motor_gearbox_residuals.py").exists()


def _healthy_run(compiled, t_end=3.0, dt=1e-3, fault=0.0):
    """An independent simulation (solve_ivp of the symbolic plant) sampled at 1/dt, with an
    optional additive actuator fault on u from t_end/2."""
    command = sympy.sin(2 * TIME) + fault * sympy.Heaviside(TIME - t_end / 2, 1)
    run = simulate(compiled.plant, {"u": command}, t_end=t_end, samples=round(t_end / dt) + 1)
    y = run.sampled(compiled.plant.outputs)
    return run.times, y, np.sin(2 * run.times)[:, None]  # the detector sees the command


def test_streaming_detector_matches_the_batch_functions(generated):
    compiled, module = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled)
    dt = t[1] - t[0]
    detector = module.Detector(dt, x_hat0=[0.01, 0, 0, 0.1], samples=200, t0=10, window=100)
    steps = [detector.step(y[k], u[k]) for k in range(len(t))]
    e = np.array([s["e"] for s in steps])
    _assert_certified_decay(compiled, module, t, y, u)
    for form in ("linear", "exact"):
        stream = module.Detector(
            dt, x_hat0=[0.01, 0, 0, 0.1], samples=200, t0=10, window=100, form=form
        )
        steps = [stream.step(y[k], u[k]) for k in range(len(t))]
        r = np.array([s["r"] for s in steps])
        batch = module.earrs(t, e, y, u, form=form)
        np.testing.assert_allclose(r, batch, rtol=1e-9, atol=1e-12)
        J = np.array([s["J"] for s in steps])
        np.testing.assert_allclose(
            J, module.evaluation_function(batch, dt, 200, 10), rtol=1e-9, atol=1e-15
        )
        iearr = np.array([s["iearr"] for s in steps])
        # the detector's IEARR is in its form: the exact one adds the nonlinear term
        reference = module.iearrs_window(t, e, 100, y=y, u=u, form=form)
        np.testing.assert_allclose(
            iearr, reference, rtol=1e-9, atol=1e-12 * np.nanmax(np.abs(reference))
        )
    linear = module.iearrs_window(t, e, 100)
    exact = module.iearrs_window(t, e, 100, y=y, u=u, form="exact")
    assert np.nanmax(np.abs(exact - linear)) > 1e-6 * np.nanmax(np.abs(linear))  # they differ


def _motor_run(compiled, t_end=1.2, dt=1e-4, fault=0.5):
    """The flexible-shaft motor driven by a random voltage (six sines of seeded random
    amplitude, frequency and phase), simulated by solve_ivp; from t_end/2 the armature gets
    `fault` volts more than the command the detector sees."""
    rng = np.random.default_rng(3)
    command = sum(
        float(rng.uniform(1, 4))
        * sympy.sin(float(rng.uniform(2, 80)) * TIME + float(rng.uniform(0, 6.3)))
        for _ in range(6)
    )
    run = simulate(
        compiled.plant,
        {"V": command + fault * sympy.Heaviside(TIME - t_end / 2, 1)},
        t_end=t_end,
        samples=round(t_end / dt) + 1,
    )
    y = run.sampled(compiled.plant.outputs)
    u = np.asarray(sympy.lambdify(TIME, command, "numpy")(run.times), dtype=float)[:, None]
    return run.times, y, u


@pytest.fixture(scope="module")
def motor_run(generated):
    return _motor_run(generated["dc_motor_flexible_shaft"][0])


def test_motor_detector_matches_the_batch_functions(generated, motor_run):
    """The 4-state motor of the zoo (its certified gain, dt = 1e-4) on a long random run with
    an actuator fault: e equals a plain numpy recursion of the documented observer update,
    and r, J, the sliding IEARR and the alarms equal the batch functions applied to the
    detector's e, in both forms; alarms come only after the fault."""
    _, module = generated["dc_motor_flexible_shaft"]
    t, y, u = motor_run
    dt, n, half = t[1] - t[0], len(t), len(t) // 2
    A, C, D = module.linear_part()
    L = np.asarray(module.OBSERVER_GAIN)
    # Phi, Gamma and Gamma1 (Van Loan's block, scipy's exponential) and Heun's
    # predictor-corrector on the forcing w = f(x) - A x + L (y - D u), linear between samples
    block = np.zeros((12, 12))
    block[:4, :4], block[:4, 4:8], block[4:8, 8:] = (A - L @ C) * dt, np.eye(4) * dt, np.eye(4)
    Phi, Gamma, Gamma1 = np.split(scipy.linalg.expm(block)[:4], 3, axis=1)

    def forcing(x, k):
        f = module.state_derivative(x[None], u[k][None], t=[[k * dt]])[0]
        return f - A @ x + L @ (y[k] - D @ u[k])

    x, e_reference, w = np.zeros(4), np.empty((n, 2)), np.zeros(4)
    for k in range(n):
        if k:
            predicted = Phi @ x + Gamma @ w + Gamma1 @ L @ (y[k] - y[k - 1] - D @ (u[k] - u[k - 1]))
            x = Phi @ x + Gamma @ w + Gamma1 @ (forcing(predicted, k) - w)
        e_reference[k] = y[k] - C @ x - D @ u[k]
        w = forcing(x, k)
    for form, t0 in (("linear", 50), ("exact", 0)):  # t0 = 0: NaN EARRs start J_L's window
        window, samples = 200, 1000
        probe = module.Detector(dt, t0=t0, window=window, form=form)
        e = np.array([probe.step(y[k], u[k])["e"] for k in range(n)])
        np.testing.assert_allclose(e, e_reference, rtol=0, atol=1e-12 * np.abs(e).max())
        r = module.earrs(t, e, y, u, form=form)
        J = module.evaluation_function(r, dt, samples, t0)
        thresholds = 2 * np.nanmax(J[:half], axis=0)
        detector = module.Detector(dt, t0=t0, window=window, form=form, thresholds=thresholds)
        steps = [detector.step(y[k], u[k]) for k in range(n)]
        np.testing.assert_array_equal(np.array([s["e"] for s in steps]), e)
        for key, reference in (
            ("r", r),
            ("J", J),
            ("iearr", module.iearrs_window(t, e, window, y=y, u=u, form=form)),
        ):
            assert_close(np.array([s[key] for s in steps]), reference)
        flags = np.array([s["alarm"] for s in steps])
        np.testing.assert_array_equal(flags, module.alarms(J, thresholds))
        assert not flags[:half].any() and flags[half + samples :].all(axis=0).any()


@pytest.mark.parametrize(
    ("name", "form"),
    [
        ("dc_motor_flexible_shaft", "linear"),
        ("dc_motor_flexible_shaft", "exact"),
        ("single_link_manipulator", "exact"),
    ],
)
def test_block_runs_continue_the_detector_state(generated, motor_run, name, form):
    """run over recorded blocks, mixed with single steps and cut into chunks, gives the
    numbers of stepping through every sample (to round-off: bit for bit where Python's sum()
    adds floats in order, as CPython 3.11 does), and leaves the detector where stepping
    would: a last step after the blocks agrees too."""
    compiled, module = generated[name]
    if name == "single_link_manipulator":
        t, y, u = _healthy_run(compiled, t_end=3.0, fault=0.5)
        options = {"samples": 300, "t0": 20, "window": 120, "x_hat0": [0.01, 0, 0, 0.1]}
    else:
        t, y, u = (a[:8001] for a in motor_run)
        # t0 = 0: the first EARRs (no derivative estimate yet) are NaN inside J_L's window
        options = {"samples": 700, "t0": 0 if form == "linear" else 30, "window": 150}
    dt, n = t[1] - t[0], len(t)
    options.update(form=form, thresholds=[1e-3, 1e-3])
    stepped = module.Detector(dt, **options)
    steps = [stepped.step(y[k], u[k]) for k in range(n)]
    blocks = module.Detector(dt, **options)
    blocks._chunk = 997  # chunks end inside the J_L and IEARR blocks
    cuts = [0, 5, 131, 2000, 2011, n - 1]
    parts = []
    for start, stop in itertools.pairwise(cuts):
        if stop - start <= 12:  # a few single steps between the blocks
            parts += [
                {key: v[None] for key, v in blocks.step(y[k], u[k]).items()}
                for k in range(start, stop)
            ]
        else:
            parts.append(blocks.run(y[start:stop], u[start:stop]))
    parts.append({key: v[None] for key, v in blocks.step(y[n - 1], u[n - 1]).items()})
    assert blocks.k == stepped.k == n
    np.testing.assert_allclose(blocks.x_hat, stepped.x_hat, rtol=1e-13, atol=0)
    for key in ("e", "r", "J", "iearr", "alarm"):
        mine = np.concatenate([part[key] for part in parts])
        reference = np.array([s[key] for s in steps])
        assert mine.shape == reference.shape
        if key == "alarm":
            np.testing.assert_array_equal(mine, reference)
            continue
        assert_close(mine, reference, rtol=1e-12)
    assert np.array([s["alarm"] for s in steps]).any()  # the check saw both kinds of flags


def test_sliding_iearr_counts_nan_samples_in_its_window(generated, motor_run):
    """The window's NaN bookkeeping (reachable through a nonlinear term that reads a
    derivative; no zoo model has one), driven directly with NaN samples in e: sample by
    sample and by blocks a row is NaN exactly while its window holds a NaN, and elsewhere
    equals the batch IEARR of e with the NaN samples set to zero (windows without them)."""
    _, module = generated["dc_motor_flexible_shaft"]
    t, y, u = (a[:3000] for a in motor_run)
    W, n = 100, len(t)
    e = module.Detector(t[1] - t[0]).run(y, u)["e"]
    holes = [(40, 0), (700, 1), (705, 0), (1500, 1), (1800, 1), (2600, 0)]
    for k, column in holes:
        e[k, column] = np.nan
    filled = np.nan_to_num(e, nan=0.0)
    reference = module.iearrs_window(t, filled, W)
    held = np.array([any(k - W <= h <= k for h, _ in holes) for k in range(n)])
    reference[held] = np.nan
    stepped = module.Detector(t[1] - t[0], window=W)
    mine = []
    for k in range(n):
        stepped.k = k
        mine.append(stepped._iearr(e[k].tolist()))
    mixed = module.Detector(t[1] - t[0], window=W)  # blocks, then single samples, ...
    parts = []
    for start, stop, block in (
        (0, 41, True),
        (41, 60, False),
        (60, 702, True),
        (702, 905, False),
        (905, 1900, True),
        (1900, n, False),
    ):
        for k in range(start, stop) if not block else [start]:
            mixed.k = k
            parts.append(
                mixed._iearr_block(e[start:stop]) if block else [mixed._iearr(e[k].tolist())]
            )
    for values in (np.array(mine), np.concatenate(parts)):
        assert_close(values, reference)


def test_point_kernels_keep_numpys_rules(generated):
    """The one-sample kernels of the detector compute with floats, where a division by zero
    raises and a fractional power of a negative number is complex: the detector then gets
    what the array kernel gives (inf, NaN), as the batch functions do."""
    _, module = generated["dc_motor_flexible_shaft"]
    x, a = sympy.symbols("x a", real=True)
    plain = kernel("plain", [a / x, a * sympy.sqrt(x), x**2 / a], [x], [a])
    prone = kernel("prone", [x ** sympy.Rational(1, 3) + a, a / x], [x], [a])
    assert not _complex_prone(plain) and _complex_prone(prone)
    namespace: dict = {"numpy": np}
    for k in (plain, prone):
        exec("\n".join([*_kernel_source(k), "", *_point_source(k)]), namespace)
    P = {"a": 2.0}
    with np.errstate(all="ignore"):
        for name in ("plain", "prone"):
            point, array = namespace[f"_{name}_point"](P), namespace[f"_{name}"]
            for value in (-8.0, 0.0, 0.5):
                mine = module._point_or_array(point, array, [value], P)
                assert not any(isinstance(v, complex) for v in mine)
                np.testing.assert_array_equal(
                    np.array(mine, dtype=float), array(np.array([[value]]), P)[0]
                )
    with pytest.raises(ZeroDivisionError):  # what the fallback is for
        namespace["_plain_point"](P)(0.0)


def test_detector_run_checks_its_arguments(generated):
    _, module = generated["dc_motor_flexible_shaft"]
    detector = module.Detector(1e-4)
    with pytest.raises(ValueError, match="u needs columns V"):
        detector.run(np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"y needs shape \(n, 2\)"):
        detector.run(np.zeros((10, 3)), np.zeros((10, 1)))
    with pytest.raises(ValueError, match="NaN or infinity"):
        detector.run(np.full((10, 2), np.nan), np.zeros((10, 1)))
    with pytest.raises(ValueError, match=r"y needs 2 values \(i_a, w_L\)"):
        detector.step([0.0, 0.0, 0.0], [0.0])
    with pytest.raises(ValueError, match=r"u needs 1 values \(V\)"):
        detector.step([0.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="must be finite"):
        detector.step([0.0, np.inf], [0.0])
    assert detector.k == 0  # nothing was taken


def test_detector_refuses_slots_it_cannot_stream(generated, monkeypatch):
    """An EARR slot the detector has no samples for (an integral of a signal from the first
    sample, a signal it is not given) is refused when it is built, with what it is."""
    _, module = generated["dc_motor_flexible_shaft"]
    slots = module._EARR_LINEAR_SLOTS
    monkeypatch.setattr(module, "_EARR_LINEAR_SLOTS", (*slots, ("integral", "0", 0)))
    with pytest.raises(ValueError, match="cannot stream an EARR that holds an integral"):
        module.Detector(1e-4)
    monkeypatch.setattr(module, "_EARR_LINEAR_SLOTS", (*slots, ("signal", "torque", 1)))
    with pytest.raises(ValueError, match="signal 'torque' is needed but was not given"):
        module.Detector(1e-4)


def _assert_certified_decay(compiled, module, t, y, u):
    """The streaming observer forgets its initial estimate as fast as the design certifies.

    Two detectors read the same samples from different initial estimates; their difference
    d obeys the error dynamics without disturbances, so the certificate V = d^T P d of the
    design promises V(t) <= exp(-2 beta t) V(0). This holds for any certified gain, whatever
    its digits (what is left of e itself at the end of a run, the discretisation's floor,
    depends on L's digits and is not compared with a fixed number).
    """
    found = compiled.observer.design
    P, beta = found.variables["P"], found.settings.beta
    dt = t[1] - t[0]
    a = module.Detector(dt, x_hat0=[0.01, 0, 0, 0.1])
    b = module.Detector(dt)
    ratios = []
    for k in range(len(t)):  # x_hat: the estimate at the sample taken
        a.step(y[k], u[k])
        b.step(y[k], u[k])
        d = a.x_hat - b.x_hat
        ratios.append(float(d @ P @ d) * np.exp(2 * beta * t[k]))
    assert ratios[0] > 0 and max(ratios) <= ratios[0] * (1 + 1e-6)


def test_streaming_alarms_on_an_actuator_fault(generated):
    compiled, module = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled)
    dt = t[1] - t[0]
    healthy = module.Detector(dt, samples=200, t0=300)
    J = np.array([healthy.step(y[k], u[k])["J"] for k in range(len(t))])
    thresholds = module.threshold([J], margin=1.5)
    _, y_fault, _ = _healthy_run(compiled, fault=0.5)
    faulty = module.Detector(dt, samples=200, t0=300, thresholds=thresholds)
    flags = np.array([faulty.step(y_fault[k], u[k])["alarm"] for k in range(len(t))])
    half = len(t) // 2
    assert not flags[:half].any() and flags[half:].any()


def test_streaming_observer_is_stable_where_rk4_is_not(generated):
    compiled, module = generated["single_link_manipulator"]
    A, C, _ = module.linear_part()
    gain = np.zeros((4, 2))
    gain[3, 1] = 1e4  # A - L C gets an eigenvalue near -1e4 (like the paper's printed L)
    M = A - gain @ C
    dt = 1e-3
    rk4 = np.eye(4)
    for power, factorial in ((1, 1), (2, 2), (3, 6), (4, 24)):
        rk4 = rk4 + np.linalg.matrix_power(M * dt, power) / factorial
    assert np.abs(np.linalg.eigvals(rk4)).max() > 1  # explicit RK4 diverges at this dt
    detector = module.Detector(dt, gain=gain, x_hat0=[0, 0, 0, 1.0])
    t, y, u = _healthy_run(compiled, t_end=1.0)
    e = np.array([detector.step(y[k], u[k])["e"] for k in range(len(t))])
    assert np.all(np.isfinite(e)) and np.abs(e[-1]).max() < 1.0
    unstable = np.zeros((4, 2))
    unstable[0, 0] = -1e3
    with pytest.raises(ValueError, match="not stable"):
        module.Detector(dt, gain=unstable)


def test_runtime_expm_matches_scipy():
    rng = np.random.default_rng(4)
    for scale in (1e-3, 1.0, 20.0):
        a = rng.normal(size=(5, 5)) * scale
        np.testing.assert_allclose(expm(a), scipy.linalg.expm(a), rtol=1e-12, atol=1e-14)
    m = rng.normal(size=(3, 3))
    phi, gamma, ramp = discretise(m, 0.1)
    np.testing.assert_allclose(gamma, np.linalg.solve(m, phi - np.eye(3)), rtol=1e-10)
    # integral_0^dt exp(M s) (dt - s) ds = M^-1 (Gamma - dt I), by parts
    np.testing.assert_allclose(
        ramp, np.linalg.solve(m, gamma - 0.1 * np.eye(3)) / 0.1, rtol=1e-10, atol=1e-14
    )


def _write_csv(path: Path, t, y, u, names=("t", "u", "y1", "y2")) -> None:
    """A CSV of the columns t, u, y (every float as repr writes it) under ``names``."""
    rows = np.column_stack([t, u, y])
    lines = [",".join(names), *(",".join(repr(float(v)) for v in row) for row in rows)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_calibrate_writes_thresholds_the_detector_reads(generated, tmp_path, capsys):
    compiled, module = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled)
    data = tmp_path / "healthy.csv"
    _write_csv(data, t, y, u)
    output = tmp_path / "calibration.json"
    model = MODELS / "single_link_manipulator.yaml"
    options = ("--samples", 200, "--t0", 300, "--margin", 1.5)
    assert bgc("calibrate", model, data, "-o", output, *options) == 0
    record = json.loads(output.read_text())
    assert record["digest"] == module.DIGEST and record["margin"] == 1.5
    # the ARR thresholds, recomputed by the in-process (lambdified) route
    reference = numeric_residuals(compiled.diagnosis).arrs(t, y, u)
    dt = t[1] - t[0]
    sup = np.nanmax(module.evaluation_function(reference, dt, 200, 300), axis=0)
    assert [record["thresholds"]["arrs"][r] for r in module.ARR_ROWS] == pytest.approx(
        list(1.5 * sup), rel=1e-9
    )
    detector = module.Detector(calibration=output, dt=dt)
    assert list(detector.thresholds) == [record["thresholds"]["earrs"][r] for r in module.ROWS]
    flags = [detector.step(y[k], u[k])["alarm"] for k in range(len(t))]
    assert not np.any(flags)  # the same fault-free data stay below margin x sup
    record["digest"] = "0" * 64
    stale = tmp_path / "stale.json"
    stale.write_text(json.dumps(record))
    with pytest.raises(ValueError, match="another model"):
        module.Detector(calibration=stale, dt=dt)


def test_calibrate_for_the_exact_form(generated, tmp_path):
    compiled, module = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled, t_end=1.0)
    _write_csv(tmp_path / "healthy.csv", t, y, u)
    model = tmp_path / "windowed.yaml"  # the example with an IEARR window of 50 samples
    # the example without its own detection and scenario sections
    model.write_text(EXAMPLE.split("# Detection")[0] + "detection: {T: 0.05}\n", encoding="utf-8")
    output = tmp_path / "exact.json"
    options = ("--samples", 100, "--t0", 50, "--form", "exact")
    assert bgc("calibrate", model, tmp_path / "healthy.csv", "-o", output, *options) == 0
    record = json.loads(output.read_text())
    assert record["form"] == "exact"
    dt = t[1] - t[0]
    reference = module.Detector(dt, samples=100, t0=50, window=round(0.05 / dt), form="exact")
    steps = [reference.step(y[k], u[k]) for k in range(len(t))]
    for kind, key in (("earrs", "r"), ("iearrs", "iearr")):
        values = np.array([s[key] for s in steps])
        sup = np.nanmax(module.evaluation_function(values, dt, 100, 50), axis=0)
        assert [record["thresholds"][kind][row] for row in module.ROWS] == pytest.approx(
            list(record["margin"] * sup), rel=1e-12
        )
    # the calibration's digest is the model's (the detection section is not in the digest)
    detector = module.Detector(calibration=output)  # takes the form from the file
    assert detector.form == "exact" and detector.window == 50
    with pytest.raises(ValueError, match="exact form, not the linear form"):
        module.Detector(calibration=output, form="linear")


def test_calibrate_reads_npz_like_csv(generated, tmp_path):
    compiled, _ = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled, t_end=1.0)
    _write_csv(tmp_path / "healthy.csv", t, y, u)
    np.savez(tmp_path / "healthy.npz", t=t, y=y, u=u[:, 0])  # one input as a plain column
    model = MODELS / "single_link_manipulator.yaml"
    for name in ("healthy.csv", "healthy.npz"):
        output = tmp_path / f"{name}.json"
        assert (
            bgc("calibrate", model, tmp_path / name, "-o", output, "--samples", 100, "--t0", 50)
            == 0
        )
    from_csv = json.loads((tmp_path / "healthy.csv.json").read_text())["thresholds"]
    from_npz = json.loads((tmp_path / "healthy.npz.json").read_text())["thresholds"]
    assert from_npz.keys() == from_csv.keys()
    for kind in from_csv:
        assert from_npz[kind] == pytest.approx(from_csv[kind], rel=1e-12)
    np.savez(tmp_path / "short.npz", t=t, y=y[:, 0], u=u)  # two outputs need two columns
    assert bgc("calibrate", model, tmp_path / "short.npz", "-o", tmp_path / "short.json") == 2
    assert not (tmp_path / "short.json").exists()


def test_calibrate_reports_bad_data(generated, tmp_path, capsys):
    compiled, _ = generated["single_link_manipulator"]
    t, y, u = _healthy_run(compiled, t_end=0.5)
    data = tmp_path / "bad.csv"
    _write_csv(data, t, y, u, names=("t", "u", "y1", "y3"))
    model = MODELS / "single_link_manipulator.yaml"
    assert bgc("calibrate", model, data, "-o", tmp_path / "c.json") == 2
    assert "missing column(s) y2" in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def test_load_python_imports_by_path(tmp_path):
    assert (
        bgc("compile", MODELS / "series_rlc.yaml", "-o", tmp_path, "-q", "--target", "python") == 0
    )
    module = load_python(tmp_path)
    assert module.MODEL == "series_rlc" and str(tmp_path) not in sys.path
    with pytest.raises(FileNotFoundError):
        load_python(tmp_path / "nothing")


def test_model_digest_follows_the_equations_and_the_parameters(zoo, tmp_path):
    source = EXAMPLE
    reference = model_digest(zoo["single_link_manipulator"].plant)
    for name, text in (
        ("same", source),
        ("stiffer", source.replace("K: {value: 0.18", "K: {value: 0.36")),
    ):
        (tmp_path / f"{name}.yaml").write_text(text, encoding="utf-8")
    assert "K: {value: 0.18" in source
    assert model_digest(run(tmp_path / "same.yaml").plant) == reference
    assert model_digest(run(tmp_path / "stiffer.yaml").plant) != reference
    assert (
        model_digest(zoo["single_link_manipulator_voltage"].plant) != reference
    )  # other equations


def test_calibrate_notes_say_what_was_not_calibrated(zoo, tmp_path, capsys):
    """A model with ARRs and no EARRs (chain_5: every ARR keeps an integral, so none is of the
    form (8)) gets ARR thresholds only, and its notes say why there are no others."""
    compiled = zoo["chain_5"]
    assert compiled.diagnosis is not None
    assert compiled.diagnosis.arrs.arrs and not compiled.diagnosis.form.rows
    sim = simulate(compiled.plant, {"F": sympy.sin(TIME)}, t_end=0.5, samples=501)
    y = sim.sampled(compiled.plant.outputs)
    data = tmp_path / "healthy.csv"
    _write_csv(data, sim.times, y, np.sin(sim.times)[:, None], ["t", "F", *compiled.plant.outputs])
    output = tmp_path / "c.json"
    assert bgc("calibrate", MODELS / "chain_5.yaml", data, "-o", output, "--samples", 100) == 0
    record = json.loads(output.read_text())
    assert set(record["thresholds"]) == {"arrs"}
    assert record["notes"] == [
        "no EARRs (no ARR is of the residual form (8)): no EARR or IEARR thresholds"
    ]
    bare = tmp_path / "bare.yaml"  # no detectors: nothing to calibrate, a clear error
    bare.write_text(
        "bgc: 1\nname: bare\nparameters: {R: 1.0}\ninputs: [V]\nelements:\n"
        "  s: {type: Se, effort: V}\n  r: {type: R, resistance: R}\n"
        "bonds: [s -> r]\n"
    )
    (tmp_path / "v.csv").write_text("t,V\n0,0\n0.1,1\n0.2,2\n0.3,3\n")
    output = tmp_path / "b.json"
    assert bgc("calibrate", bare, tmp_path / "v.csv", "-o", output, "--samples", 2) == 2
    assert "no detectors" in capsys.readouterr().err and not (tmp_path / "b.json").exists()


def test_the_runtime_is_pasted_verbatim_and_the_module_says_what_it_offers(generated):
    """Every module holds the runtime file as it is, and FEATURES names the functions that
    work: chain_5 has ARRs only (its model keeps an integral in every ARR, so it has no
    EARR rows), the single-link manipulator has every residual form."""
    text = RUNTIME.read_text(encoding="utf-8")
    assert Path(runtime.__file__).resolve() == RUNTIME.resolve()
    for name in ZOO:
        module = generated[name][1]
        assert text.rstrip() in Path(module.__file__).read_text(encoding="utf-8")
    chain = generated["chain_5"][1]
    assert chain.FEATURES == ("arrs",)
    t = np.arange(50) * 1e-3
    e = np.zeros((50, len(chain.OUTPUTS)))
    for call, said in (
        (lambda: chain.earrs(t, e, e, np.zeros((50, len(chain.SIGNAL_INPUTS)))), "no linear"),
        (lambda: chain.iearrs_window(t, e, 5), "has no IEARRs"),
        (lambda: chain.iearrs_absolute(t, e), "has no IEARRs"),
        (lambda: chain.Detector(1e-3), "has no EARRs"),
    ):
        with pytest.raises(ValueError, match=said):
            call()
    assert generated["single_link_manipulator"][1].FEATURES == (
        "arrs",
        "earrs",
        "detector",
        "iearrs_window",
        "iearrs_window_exact",
        "detector_window_exact",
        "iearrs_absolute",
    )


def test_the_runtime_helpers_work_on_their_own():
    """The runtime imported as a module of bgc: the helpers that read no model's names,
    against direct computations."""
    J = np.array([[0.5, np.nan], [2.0, 3.0]])
    assert runtime.alarms(J, [1.0, 1.0]).tolist() == [[False, False], [True, True]]
    with pytest.raises(ValueError, match=r"thresholds need shape \(2,\)"):
        runtime.alarms(J, [1.0])
    rng = np.random.default_rng(3)
    x = rng.standard_normal((7, 2))
    blocks = runtime._blocks(x, 3)
    assert blocks.shape == (3, 3, 2) and np.array_equal(blocks.reshape(-1, 2)[:7], x)
    suffix = runtime._suffix_sums(blocks, 1)
    for b in range(3):
        for s in range(4):
            assert np.allclose(suffix[b, s], blocks[b, s:].sum(axis=0))
    with pytest.raises(ValueError, match=r"needs shape \(n, 2\) with columns a, b"):
        runtime._columns(np.zeros((4, 3)), 2, "y", ("a", "b"))
    with pytest.raises(ValueError, match="NaN or infinity"):
        runtime._columns(np.array([[np.inf, 0.0]]), 2, "y", ("a", "b"))


def test_the_digest_follows_the_runtime(zoo, tmp_path, monkeypatch):
    """DIGEST covers the runtimes' text (Python and C): the same files give the same digest,
    an edit of any of them another."""
    plant = zoo["series_rlc"].plant

    before = ir.module_info(plant, None).digest
    copies = []
    for path in ir.RUNTIMES:
        copy = tmp_path / path.name
        copy.write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
        copies.append(copy)
    monkeypatch.setattr(ir, "RUNTIMES", tuple(copies))
    assert ir.module_info(plant, None).digest == before
    for copy in copies:  # the Python runtime, then each file of the C runtime
        copy.write_text(copy.read_text(encoding="utf-8") + "\n", encoding="utf-8")
        after = ir.module_info(plant, None).digest
        assert after != before
        before = after
    assert ir.module_info(plant, None).digest != ir.model_digest(plant)
