"""The generated C99 residuals: strict compilation, sanitizers, agreement with evalf(30) and with
the generated Python, status codes, and the ctypes loader's cache."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import sympy
from scipy.integrate import solve_ivp

from bgc.codegen import CompileError, CResidualError, load_c, load_python
from bgc.codegen.c_interface import FUNCTIONS
from bgc.codegen.c_module import c_files
from bgc.codegen.ir import residual_kernels
from bgc.codegen.kernels import signal_atoms
from bgc.codegen.lambdified import numeric_residuals
from bgc.codegen.python_module import python_module
from bgc.pipeline import certified, run

from .conftest import (
    MODELS,
    STRICT,
    ZOO,
    assert_close,
    assert_evalf,
    assert_same_steps,
    bgc,
    build_c,
    compile_cli,
    document,
    driven_rl,
    needs_cc,
)
from .test_codegen_python import _healthy_run, _motor_run

pytestmark = needs_cc


def _compiles_strictly(source: Path, tmp_path: Path) -> None:
    """cc with the flags STRICT compiles the generated C file without a warning."""
    build_c(tmp_path / "x.o", *STRICT, "-c", source)


@pytest.mark.parametrize("name", ZOO)
def test_generated_c_compiles_strictly(zoo_outdirs, name, tmp_path):
    _compiles_strictly(zoo_outdirs[name] / f"{name}_residuals.c", tmp_path)


@pytest.mark.parametrize("name", ZOO)
def test_c_matches_evalf_and_the_generatedload_python(zoo, zoo_outdirs, name):
    out = zoo_outdirs[name]
    c, py = load_c(out), load_python(out, name)
    compiled = zoo[name]
    plant = compiled.plant
    rng = np.random.default_rng(2)
    x = rng.uniform(-2, 2, size=(5, len(plant.states)))
    u = rng.uniform(-2, 2, size=(5, len(plant.inputs)))
    rates = c.state_derivative(x, u if plant.inputs else None)
    parameters = {s: sympy.Float(v, 30) for s, v in compiled.model.parameter_values.items()}
    for k in range(len(x)):
        point = {
            **parameters,
            **{s: sympy.Float(v, 30) for s, v in zip(plant.states, x[k], strict=True)},
            **{s: sympy.Float(v, 30) for s, v in zip(plant.inputs, u[k], strict=True)},
        }
        for i, state in enumerate(plant.states):
            assert_evalf(rates[k, i], plant.equations.rates[state], point)
    np.testing.assert_allclose(
        c.outputs(x, u if plant.inputs else None),
        py.outputs(x, u if plant.inputs else None),
        rtol=1e-13,
        atol=1e-300,
    )
    if not py.ARR_ROWS:
        return
    t = np.arange(0, 0.5, 1e-3)
    y = np.column_stack([np.sin((j + 2) * t) for j in range(len(py.OUTPUTS))])
    us = (
        np.column_stack([np.cos((j + 1) * t) for j in range(len(py.SIGNAL_INPUTS))])
        if py.SIGNAL_INPUTS
        else None
    )
    np.testing.assert_allclose(c.arrs(t, y, us), py.arrs(t, y, us), rtol=1e-12, atol=1e-12)
    if py.ROWS:
        e = rng.normal(scale=1e-3, size=y.shape)
        for form in ("linear", "exact"):
            np.testing.assert_allclose(
                c.earrs(t, e, y, us, form), py.earrs(t, e, y, us, form), rtol=1e-12, atol=1e-12
            )
        np.testing.assert_allclose(
            c.iearrs_window(t, e, 50), py.iearrs_window(t, e, 50), rtol=1e-10, atol=1e-18
        )
        np.testing.assert_allclose(
            c.iearrs_absolute(t, e), py.iearrs_absolute(t, e), rtol=1e-10, atol=1e-18
        )
        np.testing.assert_allclose(
            c.iearrs_window_exact(t, e, 50, y, us),
            py.iearrs_window(t, e, 50, y=y, u=us, form="exact"),
            rtol=1e-10,
            atol=1e-18,
        )


def test_bad_arguments_give_status_codes(zoo_outdirs):
    c = load_c(zoo_outdirs["single_link_manipulator"])
    t = np.arange(0, 0.1, 1e-3)
    y = np.zeros((len(t), 2))
    y[5, 1] = np.nan
    with pytest.raises(CResidualError, match="NaN"):
        c.arrs(t, y, np.zeros((len(t), 1)))
    with pytest.raises(ValueError):
        c.arrs(t, np.zeros((len(t), 3)), np.zeros((len(t), 1)))
    with pytest.raises(CResidualError, match="invalid"):
        c.arrs(t[::-1].copy(), np.zeros((len(t), 2)), np.zeros((len(t), 1)))  # dt < 0
    with pytest.raises(ValueError, match="unknown parameter"):
        c.state_derivative(np.zeros((1, 4)), np.zeros((1, 1)), params={"KK": 1.0})


DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "{name}_residuals.h"
#define N 64
#define CHECK(c) do {{ if (!(c)) {{ printf("FAILED %s\n", #c); return 1; }} }} while (0)
int main(void)
{{
    {name}_params p;
    static double x[N][{ns}], u[N][{nu}], dx[N][{ns}], y[N][{ny}], e[N][{ny}], us[N][{nsu}];
    static double r[N][{nr}], a[N][{na}], J[N][{nr}], work[{nr} * {ny} * 9 + 1];
    size_t k, j;
    {name}_params_default(&p);
    for (k = 0; k < N; ++k) {{
        for (j = 0; j < {ns}; ++j) x[k][j] = sin(0.1 * (double)(k + j));
        for (j = 0; j < {nu}; ++j) u[k][j] = cos(0.1 * (double)(k + j));
        for (j = 0; j < {ny}; ++j) {{ y[k][j] = sin(0.01 * (double)k * (double)(j + 1));
                                      e[k][j] = 1e-3 * cos((double)(k * (j + 1))); }}
        for (j = 0; j < {nsu}; ++j) us[k][j] = cos(0.02 * (double)k);
    }}
    CHECK({name}_state_derivative(&p, N, &x[0][0], {ns}, {nu} ? &u[0][0] : NULL, {nu}, NULL,
                                  &dx[0][0], {ns}) == {M}OK);
    CHECK({name}_outputs(&p, N, &x[0][0], {ns}, {nu} ? &u[0][0] : NULL, {nu}, NULL, &y[0][0],
                         {ny}) == {M}OK);
    CHECK({name}_state_derivative(NULL, N, &x[0][0], {ns}, &u[0][0], {nu}, NULL, &dx[0][0],
                                  {ns}) == {M}EINVAL);
    CHECK({name}_state_derivative(&p, 0, &x[0][0], {ns}, &u[0][0], {nu}, NULL, &dx[0][0],
                                  {ns}) == {M}EINVAL);
    x[3][0] = NAN;
    CHECK({name}_state_derivative(&p, N, &x[0][0], {ns}, {nu} ? &u[0][0] : NULL, {nu}, NULL,
                                  &dx[0][0], {ns}) == {M}ENAN);
    if ({na_real} > 0) {{
        CHECK({name}_arrs(&p, N, 0.0, 1e-3, &y[0][0], {ny}, {nsu} ? &us[0][0] : NULL, {nsu},
                          &a[0][0], {na}) == {M}OK);
        CHECK({name}_arrs(&p, N, 0.0, -1.0, &y[0][0], {ny}, &us[0][0], {nsu}, &a[0][0], {na})
              == {M}EINVAL);
    }}
    if ({nr_real} > 0) {{
        CHECK({name}_earrs(&p, N, 0.0, 1e-3, 0, &e[0][0], {ny}, &y[0][0], {ny},
                           {nsu} ? &us[0][0] : NULL, {nsu}, &r[0][0], {nr}) == {M}OK);
        CHECK({name}_earrs(&p, N, 0.0, 1e-3, 1, &e[0][0], {ny}, &y[0][0], {ny},
                           {nsu} ? &us[0][0] : NULL, {nsu}, &r[0][0], {nr}) == {M}OK);
        CHECK({name}_earrs(&p, N, 0.0, 1e-3, 7, &e[0][0], {ny}, &y[0][0], {ny},
                           &us[0][0], {nsu}, &r[0][0], {nr}) == {M}EINVAL);
        CHECK({name}_iearrs_window_work_size(8) <= sizeof work / sizeof work[0]);
        CHECK({name}_iearrs_window(&p, N, 1e-3, 8, &e[0][0], {ny}, &r[0][0], {nr}, work,
                                   {name}_iearrs_window_work_size(8)) == {M}OK);
        CHECK({name}_iearrs_window(&p, N, 1e-3, 8, &e[0][0], {ny}, &r[0][0], {nr}, work, 1)
              == {M}EWORK);
        CHECK({name}_evaluation_function(N, {nr}, 1e-3, 10, 8, &r[0][0], {nr}, &J[0][0],
                                         {nr}) == {M}OK);
        CHECK({name}_iearrs_absolute(&p, N, 1e-3, &e[0][0], {ny}, &r[0][0], {nr}) == {M}OK);
        {{
            static double xwork[({nr} * {ny} + {nr}) * 9 + N * {nr}];
            CHECK({name}_iearrs_window_exact_work_size(8, N) <= sizeof xwork / sizeof xwork[0]);
            CHECK({name}_iearrs_window_exact(&p, N, 0.0, 1e-3, 8, &e[0][0], {ny}, &y[0][0], {ny},
                                             {nsu_real} ? &us[0][0] : NULL, {nsu}, &r[0][0], {nr},
                                             xwork, {name}_iearrs_window_exact_work_size(8, N))
                  == {M}OK);
            CHECK({name}_iearrs_window_exact(&p, N, 0.0, 1e-3, 8, &e[0][0], {ny}, &y[0][0], {ny},
                                             {nsu_real} ? &us[0][0] : NULL, {nsu}, &r[0][0], {nr},
                                             xwork, 1) == {M}EWORK);
        }}
        {{
            static int flags[N][{nr}];
            double limits2[{nr}];
            for (j = 0; j < {nr}; ++j) limits2[j] = 0.5;
            CHECK({name}_alarms(N, {nr}, &J[0][0], {nr}, limits2, &flags[0][0], {nr}) == {M}OK);
            CHECK({name}_alarms(N, {nr}, &J[0][0], {nr}, NULL, &flags[0][0], {nr}) == {M}EINVAL);
        }}
    }}
    if ({nr_real} > 0) {{
        static {name}_detector det;
        static double keep[20 * {nr} + 9 * ({ny} + {nr})], init_work[9 * 9 * {ns} * {ns}];
        static const double gain[] = {{ {gain} }};
        double ee[{ny}], rr[{nr}], JJ[{nr}], II[{nr}], JI[{nr}], limits[{nr}];
        int alarm[{nr}], ialarm[{nr}], status;
        for (j = 0; j < {nr}; ++j) limits[j] = 1.0;
        CHECK({name}_detector_init_work_size() <= sizeof init_work / sizeof init_work[0]);
        CHECK({name}_detector_init(&det, &p, 1e-3, gain, NULL, 10, 0, 8, 0, keep, 1, init_work,
                                   {name}_detector_init_work_size()) == {M}EWORK);
        CHECK({name}_detector_work_size(10, 8) <= sizeof keep / sizeof keep[0]);
        status = {name}_detector_init(&det, &p, 1e-3, gain, NULL, 10, 0, 8, 0, keep,
                                      {name}_detector_work_size(10, 8), init_work,
                                      {name}_detector_init_work_size());
        CHECK(status == {M}OK || status == {M}EINVAL);
        if (status == {M}OK) {{
            for (k = 0; k < N; ++k)
                CHECK({name}_detector_step(&det, y[k], {nu_real} ? u[k] : NULL, ee, rr, JJ,
                                           II, limits, alarm, JI, limits,
                                           ialarm) == {M}OK);
            /* the exact form (EARR and IEARR), where the model has it */
            status = {name}_detector_init(&det, &p, 1e-3, gain, NULL, 10, 0, 8, 1, keep,
                                          {name}_detector_work_size(10, 8), init_work,
                                          {name}_detector_init_work_size());
            CHECK(status == {M}OK || status == {M}ENOTAVAIL);
            for (k = 0; status == {M}OK && k < N; ++k)
                CHECK({name}_detector_step(&det, y[k], {nu_real} ? u[k] : NULL, ee, rr, JJ,
                                           II, limits, alarm, JI, limits,
                                           ialarm) == {M}OK);
            y[0][0] = NAN;
            CHECK({name}_detector_step(&det, y[0], {nu_real} ? u[0] : NULL, ee, rr, JJ, NULL,
                                       NULL, NULL, NULL, NULL, NULL) == {M}ENAN);
        }}
    }}
    CHECK(({name}_observer_gain() != NULL) == {M}HAS_OBSERVER_GAIN);
    CHECK({name}_dimensions()[0] == {M}N_STATES && {name}_dimensions()[5] == {M}N_ROWS);
    CHECK({name}_param_names() != NULL && {name}_detector_size() == sizeof({name}_detector));
    printf("ok %s\n", {name}_digest());
    return 0;
}}
"""


@pytest.mark.parametrize(
    "name", ["single_link_manipulator", "series_rlc", "resistive_ladder", "chain_5"]
)
def test_driver_runs_clean_under_sanitizers(zoo_outdirs, name, tmp_path):
    py = load_python(zoo_outdirs[name], name)
    dims = dict(
        ns=len(py.STATES),
        nu=max(len(py.INPUTS), 1),
        ny=len(py.OUTPUTS),
        nsu=max(len(py.SIGNAL_INPUTS), 1),
        na=max(len(py.ARR_ROWS), 1),
        nr=max(len(py.ROWS), 1),
        nr_real=len(py.ROWS),
        na_real=len(py.ARR_ROWS),
        nu_real=len(py.INPUTS),
        nsu_real=len(py.SIGNAL_INPUTS),
        gain=", ".join(repr(float(v)) for row in (py.OBSERVER_GAIN or ()) for v in row)
        or ", ".join(["0.0"] * (len(py.STATES) * len(py.OUTPUTS))),
    )
    text = DRIVER.format(name=name, M=name.upper() + "_", **dims)
    driver = tmp_path / "driver.c"
    driver.write_text(text)
    flags = ["-std=c99", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    source = zoo_outdirs[name] / f"{name}_residuals.c"
    binary = build_c(tmp_path / "driver", *flags, "-I", zoo_outdirs[name], driver, source, "-lm")
    run = subprocess.run([str(binary)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.startswith("ok ")


def test_loader_caches_by_digest_and_rejects_stale_binaries(tmp_path):
    assert bgc("compile", MODELS / "series_rlc.yaml", "-o", tmp_path, "-q") == 0
    load_c(tmp_path)
    cached = sorted((tmp_path / ".bgc-cache").glob("*.so"))
    assert len(cached) == 1
    load_c(tmp_path)  # reused
    assert sorted((tmp_path / ".bgc-cache").glob("*.so")) == cached
    header = tmp_path / "series_rlc_residuals.h"
    header.write_text(header.read_text().replace('DIGEST "', 'DIGEST "0'))
    with pytest.raises(CompileError, match="stale"):
        load_c(tmp_path)
    source = tmp_path / "series_rlc_residuals.c"
    source.write_text(source.read_text() + "\nint broken(void) { return }\n")
    with pytest.raises(CompileError, match="cannot compile"):
        load_c(tmp_path)


def test_c_detector_matches_the_python_detector(zoo_outdirs):
    out = zoo_outdirs["single_link_manipulator"]
    c, py = load_c(out), load_python(out, "single_link_manipulator")
    dt = 1e-3
    t = np.arange(0, 1, dt)
    y = np.column_stack([np.sin(t), np.cos(t)])
    u = np.sin(2 * t)[:, None]
    for form in ("linear", "exact"):
        ours = py.Detector(dt, x_hat0=[0.01, 0, 0, 0.1], samples=100, t0=10, form=form, window=50)
        # the library's own gain (the certified L of the JSON, bit for bit)
        theirs = c.detector(dt, x_hat0=[0.01, 0, 0, 0.1], samples=100, t0=10, form=form, window=50)
        a = [ours.step(y[k], u[k]) for k in range(len(t))]
        b = [theirs.step(y[k], u[k], thresholds=[1e-3, 1e-3]) for k in range(len(t))]
        assert_same_steps(a, b)
        alarms = np.array([s["alarm"] for s in b])
        J = np.array([s["J"] for s in b])
        assert np.array_equal(alarms, np.nan_to_num(J, nan=-np.inf) > 1e-3) and alarms.any()
    unstable = np.zeros((4, 2))
    unstable[0, 0] = -1e3
    with pytest.raises(CResidualError, match="not stable"):
        c.detector(dt, unstable)


def test_c_detector_accepts_a_slow_stable_observer(zoo_outdirs):
    """The zoo's motor at its detection dt = 1e-4: the observer is stable (spectral radius
    of Phi 0.99984, by numpy's eigenvalues) but not normal, so Phi^4096 still has entries
    above 1; the C detector must accept it like the Python one and step the same numbers."""
    out = zoo_outdirs["dc_motor_flexible_shaft"]
    c, py = load_c(out), load_python(out, "dc_motor_flexible_shaft")
    dt = py.DETECTION["dt"]
    ours = py.Detector(dt, t0=5, window=100)
    assert np.abs(np.linalg.eigvals(ours.Phi)).max() < 1
    assert np.abs(np.linalg.matrix_power(ours.Phi, 4096)).max() > 1
    theirs = c.detector(dt, t0=5, window=100)
    t = np.arange(3000) * dt
    y = np.column_stack([np.sin(30 * t), np.cos(20 * t)])
    u = np.sin(31.4 * t)[:, None]
    a = [ours.step(y[k], u[k]) for k in range(len(t))]
    assert_same_steps(a, [theirs.step(y[k], u[k]) for k in range(len(t))])


@pytest.mark.parametrize("name", ["dc_motor_flexible_shaft", "single_link_manipulator"])
def test_c_detector_matches_the_c_batch_functions_on_a_faulty_run(zoo, zoo_outdirs, name):
    """A long simulated run (solve_ivp) with an actuator fault from its middle: in both forms
    the C streaming step gives the EARRs, J_L and the sliding IEARR that the C batch functions
    give on the detector's own e (earrs over the whole record; evaluation_function;
    iearrs_window, or iearrs_window_exact with the nonlinear term), to 1e-9 relative, NaN
    where they are NaN; its alarms are the batch alarms, and come after the fault and not in
    the healthy half once the observer has settled. The
    step evaluates only the newest row of its short history (the stencil of the derivative
    estimates), and on the motor, whose nonlinear term is zero, its exact window has no
    columns for that term: the batch functions compute neither shortcut."""
    compiled = zoo[name]
    if name == "dc_motor_flexible_shaft":
        t, y, u = _motor_run(compiled)  # 12001 samples at dt = 1e-4
        samples, window, start = 1000, 100, {}
    else:
        t, y, u = _healthy_run(compiled, t_end=6.0, fault=0.5)  # 6001 samples at dt = 1e-3
        samples, window, start = 300, 120, {"x_hat0": [0.01, 0, 0, 0.1]}
    c = load_c(zoo_outdirs[name])
    dt, n, half = t[1] - t[0], len(t), len(t) // 2
    settled = n // 4  # the thresholds: twice the healthy J_L after the observer's transient
    checked = []
    for form, t0 in (("linear", 50), ("exact", 0)):  # t0 = 0: NaN EARRs start J_L's window
        probe = c.detector(dt, samples=samples, t0=t0, window=window, form=form, **start)
        e = np.array([probe.step(y[k], u[k])["e"] for k in range(n)])
        r = c.earrs(t, e, y, u, form=form)
        J = c.evaluation_function(r, dt, samples, t0)
        iearr = (
            c.iearrs_window(t, e, window)
            if form == "linear"
            else c.iearrs_window_exact(t, e, window, y, u)
        )
        thresholds = 2 * np.nanmax(J[settled:half], axis=0)
        detector = c.detector(dt, samples=samples, t0=t0, window=window, form=form, **start)
        steps = [detector.step(y[k], u[k], thresholds=thresholds) for k in range(n)]
        np.testing.assert_array_equal(np.array([s["e"] for s in steps]), e)
        for key, reference in (("r", r), ("J", J), ("iearr", iearr)):
            assert_close(np.array([s[key] for s in steps]), reference)
        flags = np.array([s["alarm"] for s in steps])
        np.testing.assert_array_equal(flags, c.alarms(J, thresholds))
        assert not flags[settled:half].any() and flags[half:].any()
        assert np.isnan(r[:3]).all() and not np.isnan(r[3:]).any()  # the estimator's start
        checked.append(iearr)
    if name == "single_link_manipulator":  # the exact window's nonlinear term is not zero
        linear, exact = checked
        assert np.nanmax(np.abs(exact - linear)) > 1e-6 * np.nanmax(np.abs(linear))


def test_c_library_carries_the_certified_gain(zoo_outdirs):
    out = zoo_outdirs["single_link_manipulator"]
    record = document(out)["observer"]

    assert record["status"] == "certified"
    c = load_c(out)
    assert c.observer_gain is not None
    assert c.observer_gain.tolist() == record["L"]  # the JSON's numbers, bit for bit
    plain = load_c(zoo_outdirs["series_rlc"])  # no observer section
    assert plain.observer_gain is None
    with pytest.raises(ValueError, match="no certified observer gain"):
        plain.detector(1e-3)


@pytest.mark.parametrize("name", ZOO)
def test_residuals_on_quadratic_signals_match_evalf(zoo, zoo_outdirs, name):
    """On quadratic signals the backward differences are exact, so the generated ARRs and
    EARRs (Python and C) must equal the symbolic expressions with exact derivatives, evaluated
    by evalf(30), to 1e-12 of the sum of the terms' magnitudes."""
    out = zoo_outdirs[name]
    c, py = load_c(out), load_python(out, name)
    diagnosis = zoo[name].diagnosis
    if diagnosis is None or not py.ARR_ROWS:
        pytest.skip("no ARRs")
    rng = np.random.default_rng(8)
    dt, samples = 0.25, 12
    t = np.arange(samples) * dt
    coefficients = {
        s: rng.uniform(-1, 1, size=3)
        for s in (*py.OUTPUTS, *py.SIGNAL_INPUTS, *(f"e_{o}" for o in py.OUTPUTS))
    }

    def signal(s):
        a, b, q = coefficients[s]
        return a + b * t + q * t**2

    y = np.column_stack([signal(o) for o in py.OUTPUTS])
    u = np.column_stack([signal(i) for i in py.SIGNAL_INPUTS]) if py.SIGNAL_INPUTS else None
    e = np.column_stack([signal(f"e_{o}") for o in py.OUTPUTS])
    T = sympy.Float(t[-1], 30)
    exact = {}
    for s, (a, b, q) in coefficients.items():
        a, b, q = (sympy.Float(v, 30) for v in (a, b, q))
        exact[s] = (a + b * T + q * T**2, b + 2 * q * T, 2 * q)
    parameters = {k: sympy.Float(v, 30) for k, v in zoo[name].model.parameter_values.items()}
    cases = [
        ("arrs", [a.expression for a in diagnosis.arrs.arrs], c.arrs(t, y, u), py.arrs(t, y, u))
    ]
    if py.ROWS:
        for form in ("linear", "exact"):
            cases.append(
                (
                    form,
                    list(getattr(diagnosis.earr, form)),
                    c.earrs(t, e, y, u, form),
                    py.earrs(t, e, y, u, form),
                )
            )
    checked: list[str] = []
    for label, expressions, from_c, from_python in cases:
        if any(ex.atoms(sympy.Integral) for ex in expressions):
            continue  # integrals are trapezoids, not exact on quadratics
        for i, expression in enumerate(expressions):
            checked.append(label)
            point = {**parameters, sympy.Symbol("t"): T}
            for (signal_name, order), atom in signal_atoms(expression).items():
                point[atom] = exact[signal_name][order] if order <= 2 else sympy.Integer(0)
            for value in (from_c[-1, i], from_python[-1, i]):
                assert_evalf(value, expression, point)
    with_integrals = sum(1 for _, ex, _, _ in cases if any(x.atoms(sympy.Integral) for x in ex))
    assert len(set(checked)) == len(cases) - with_integrals


TIME_VARYING = """
bgc: 1
name: tv
parameters: {R: 1.0, C: 2.0}
elements:
  src: {type: Se, effort: "max(0.5 * sin(pi * t), sin(t))"}
  j: {type: "1"}
  r: {type: R, resistance: R}
  c: {type: C, capacitance: C}
  y: {type: Df, measures: flow}
bonds: [src -> j, j -> r, j -> c, j -> y]
"""


def test_time_varying_sources_are_generated(tmp_path):
    """A source of time is a known function, not a measured signal (with pi and max, which
    C99 and the numpy-only module must spell themselves)."""
    out = compile_cli(tmp_path, TIME_VARYING)
    _compiles_strictly(out / "tv_residuals.c", tmp_path)
    py = load_python(out, "tv")
    t = np.arange(0, 1, 1e-2)
    y = np.sin(t)[:, None]
    reference = numeric_residuals(run(tmp_path / "model.yaml").diagnosis).arrs(t, y)
    np.testing.assert_allclose(py.arrs(t, y), reference, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(load_c(out).arrs(t, y), reference, rtol=1e-12, atol=1e-15)
    rates = py.state_derivative(np.zeros((3, 1)), t=np.array([0.0, 1.0, 0.5]))
    assert rates[:, 0] == pytest.approx([0.0, np.sin(1.0), 0.5], abs=1e-15)
    c = load_c(out)
    np.testing.assert_allclose(
        c.state_derivative(np.zeros((3, 1)), t=[0.0, 1.0, 0.5]), rates, rtol=1e-15
    )
    with pytest.raises(CResidualError, match="invalid"):
        c.state_derivative(np.zeros((2, 1)))  # the equations read t
    J = np.array([[0.1, np.nan], [2.0, 3.0]])
    assert c.alarms(J, [1.0, 1.0]).tolist() == [[False, False], [True, True]]


HOSTILE_UNITS = r"""
bgc: 1
name: hu
parameters: {R: 1.0, C: 2.0}
inputs: [{name: V, unit: "V */ int evil; /* \"\"\" \\ \u2028 end"}]
elements:
  src: {type: Se, effort: V}
  j: {type: "1"}
  r: {type: R, resistance: R}
  c: {type: C, capacitance: C, unit: "C|*\"\"\"; import os; \"\"\""}
  y: {type: Df, measures: flow, unit: "A\n#define EVIL 1"}
bonds: [src -> j, j -> r, j -> c, j -> y]
"""


def test_declared_units_reach_the_code_and_cannot_break_it(tmp_path):
    """Units are the model's free text: they appear in the docstring and the header, and
    neither quotes nor comment ends nor line breaks in them can escape."""
    out = compile_cli(tmp_path, HOSTILE_UNITS)
    _compiles_strictly(out / "hu_residuals.c", tmp_path)
    header = (out / "hu_residuals.h").read_text(encoding="utf-8")
    assert "EVIL" not in re.sub(r"/\*.*?\*/", "", header, flags=re.S)  # only in comments
    assert "int evil" not in re.sub(r"/\*.*?\*/", "", header, flags=re.S)
    py = load_python(out, "hu")
    assert py.SLOT_UNITS == {
        "states": {"q_c": 'C|*"""; import os; """'},
        "inputs": {"V": 'V */ int evil; /* """ \\ \u2028 end'},
        "outputs": {"y": "A\n#define EVIL 1"},
    }
    assert "q_c [C" in py.__doc__ and "import os" in py.__doc__  # text, not code
    report = (out / "hu.md").read_text(encoding="utf-8")
    (row,) = [line for line in report.splitlines() if line.startswith("| `q_c` |")]
    assert len(re.findall(r"(?<!\\)\|", row)) == 4  # three cells: the unit's | is escaped
    assert "C\\|\\*" in row
    record = json.loads((out / "hu.json").read_text(encoding="utf-8"))
    assert record["slot_units"] == py.SLOT_UNITS


def test_detectors_refuse_an_exact_window_they_cannot_stream(zoo, tmp_path):
    """Without the polynomial form of the exact weights (ExactWindowIearr.poly), the exact IEARR
    is refused by both detectors; the linear one and the exact EARR still stream."""
    compiled = zoo["single_link_manipulator"]
    ir = residual_kernels(compiled.plant, compiled.diagnosis, certified(compiled))
    assert ir.exact_window is not None
    # without the example's default window (detection.T), so that "exact" without a
    # window streams the EARR alone
    info = dataclasses.replace(ir.info, detection={**ir.info.detection, "T": None})
    ir = dataclasses.replace(
        ir, info=info, exact_window=dataclasses.replace(ir.exact_window, poly=None, degree=0)
    )
    out = tmp_path / "out"
    out.mkdir()
    name = "single_link_manipulator"
    (out / f"{name}_residuals.py").write_text(python_module(ir))
    for file, text in c_files(ir).items():
        (out / file).write_text(text)
    py, c = load_python(out, name), load_c(out)
    with pytest.raises(ValueError, match="cannot be streamed"):
        py.Detector(1e-3, window=20, form="exact")
    with pytest.raises(CResidualError, match="no such residual"):  # ENOTAVAIL
        c.detector(1e-3, window=20, form="exact")
    for form, window in (("linear", 20), ("exact", None)):
        kwargs = {"window": window} if window else {}
        py.Detector(1e-3, form=form, **kwargs).step([0.0, 0.0], [0.0])
        c.detector(1e-3, form=form, **kwargs).step([0.0, 0.0], [0.0])


def _compiled(tmp_path: Path, text: str, name: str):
    """``bgc compile`` a model given as text; its generated Python module and C library."""
    out = compile_cli(tmp_path, text)
    return load_python(out, name), load_c(out)


DRIVEN = driven_rl(sections="observer: {form: direct, beta: 0.1}\n")


def test_detectors_of_a_time_driven_plant(tmp_path):
    """A source sin(t) is known: the EARRs exist, the detectors advance the observer with t =
    k dt from the first sample (C and Python alike), and on an independent simulation of the
    plant the residuals stay small until a sensor fault."""
    py, c = _compiled(tmp_path, DRIVEN, "driven")
    assert py.ROWS == ("y",)
    R, L, b = 1.0, 0.5, 0.3
    dt = 1e-3
    t = np.arange(0.0, 3.0, dt)
    run = solve_ivp(
        lambda s, x: [np.sin(s) - R * x[0] / L - b * np.tanh(x[0] / L)],
        (0.0, t[-1]),
        [0.2],
        t_eval=t,
        rtol=1e-11,
        atol=1e-13,
    )
    y = (run.y[0] / L)[:, None]
    y[t >= 2.0] += 0.05  # a sensor bias from t = 2 s
    for form in ("linear", "exact"):
        ours = py.Detector(dt, samples=100, window=50, form=form)
        theirs = c.detector(dt, samples=100, window=50, form=form)
        a = [ours.step(y[k]) for k in range(len(t))]
        assert_same_steps(a, [theirs.step(y[k]) for k in range(len(t))])
        r = np.array([s["r"] for s in a])[:, 0]
        e = np.array([s["e"] for s in a])
        np.testing.assert_allclose(r, py.earrs(t, e, y, form=form)[:, 0], rtol=1e-9, atol=1e-12)
        # the healthy residual's size depends on L's digits (the gain of this one-state
        # plant comes from a feasibility problem: 4.23 from Clarabel, 3.06 from CVXOPT), so
        # it is compared with the fault's, not with a fixed number; over gains from 0.05 to
        # 1000 the ratio was at least 6800
        healthy = np.abs(r[(t > 1.0) & (t < 1.99)]).max()
        faulty = np.abs(r[(t >= 2.0) & (t < 2.1)]).max()
        assert faulty > 100 * healthy


TIME_COEFFICIENT = """
bgc: 1
name: tvr
parameters: {R: 1.0, L: 0.5}
inputs: [u]
elements:
  src: {type: Se, effort: u}
  j: {type: "1"}
  r: {type: R, law: "e = R*f*(1 + 0.1*sin(t))"}
  i: {type: I, inertance: L}
  y: {type: Df, measures: flow}
bonds: [src -> j, j -> r, j -> i, j -> y]
observer: {form: direct, beta: 0.1}
"""


def test_detectors_evaluate_time_in_the_exact_earr(tmp_path):
    """A resistance varying with t puts t into Psi, hence into the exact EARR: the detectors
    evaluate it at the sample's time (t = k dt), so the streamed EARRs equal the batch ones."""
    py, c = _compiled(tmp_path, TIME_COEFFICIENT, "tvr")
    assert any(kind == "time" for kind, _, _ in py._EARR_EXACT_SLOTS)
    dt = 1e-3
    t = np.arange(400) * dt
    y, u = 0.3 * np.sin(2 * t)[:, None], np.cos(t)[:, None]
    for detector in (py.Detector(dt, form="exact"), c.detector(dt, form="exact")):
        steps = [detector.step(y[k], u[k]) for k in range(len(t))]
        e = np.array([s["e"] for s in steps])
        r = np.array([s["r"] for s in steps])
        np.testing.assert_allclose(r, py.earrs(t, e, y, u, form="exact"), rtol=1e-9, atol=1e-12)


def test_c_and_python_detectors_accept_the_same_gains(zoo_outdirs):
    """Every zoo model with a certified gain: at its detection dt the certified decay holds
    (Phi' P Phi < exp(-2 beta dt) P, checked here by the generalised eigenvalues, which the
    generated code does not use) and both detectors accept the gain; on the motor, random
    gains around the stability boundary are accepted or refused alike by both, and exactly
    when numpy's spectral radius of Phi is below 1 (none of them is within 1e-6 of it)."""
    for name, out in zoo_outdirs.items():
        py = load_python(out, name)
        if py.OBSERVER_GAIN is None or not py.ROWS:
            continue
        dt = py.DETECTION["dt"] or 1e-3
        detector = py.Detector(dt)
        P = np.array(py.OBSERVER_P)
        rho = scipy.linalg.eigh(detector.Phi.T @ P @ detector.Phi, P, eigvals_only=True).max()
        assert rho < np.exp(-2 * py.OBSERVER_BETA * dt), name
        load_c(out).detector(dt, py.OBSERVER_GAIN)
    out = zoo_outdirs["dc_motor_flexible_shaft"]
    py, c = load_python(out, "dc_motor_flexible_shaft"), load_c(out)
    dt = py.DETECTION["dt"]
    A, C, _ = py.linear_part(None)
    rng = np.random.default_rng(11)
    verdicts = []
    for k in range(40):
        gain = (
            np.array(py.OBSERVER_GAIN) * rng.uniform(-1.5, 1.5, (4, 2))
            if k % 2
            else rng.normal(size=(4, 2)) * 10.0 ** rng.uniform(-2, 3)
        )
        radius = np.abs(np.linalg.eigvals(scipy.linalg.expm((A - gain @ C) * dt))).max()
        if abs(radius - 1) < 1e-6:
            continue
        try:
            py.Detector(dt, gain=gain)
            python_ok = True
        except ValueError as exc:
            assert "not stable at dt" in str(exc)
            python_ok = False
        try:
            c.detector(dt, gain)
            c_ok = True
        except CResidualError as exc:
            assert "not stable at this dt" in str(exc)
            c_ok = False
        assert python_ok == c_ok == (radius < 1), (k, radius)
        verdicts.append(python_ok)
    assert any(verdicts) and not all(verdicts)


def test_the_docs_list_the_c_functions_of_the_interface_table():
    """docs/generated-code.md lists exactly the functions of the interface table, in its
    order, with the same parameters."""
    docs = (Path(__file__).parents[1] / "docs" / "generated-code.md").read_text(encoding="utf-8")
    section = docs[docs.index("## The C code") : docs.index("## Not generated")]
    rows = re.findall(r"^\| `<name>_(\w+)\(([^)]*)\)` \|", section, flags=re.M)
    listed = [
        (name, tuple(p.strip() for p in params.split(",") if p.strip())) for name, params in rows
    ]
    table = [(f.name, tuple(name for _, name in f.parameters)) for f in FUNCTIONS]
    assert listed == table


def test_two_models_link_into_one_program(zoo_outdirs, tmp_path):
    """Exported symbols are model-prefixed and the runtime static: two sources link together."""
    a, b = "series_rlc", "single_link_manipulator"
    (tmp_path / "main.c").write_text(
        f'#include <stdio.h>\n#include "{a}_residuals.h"\n#include "{b}_residuals.h"\n'
        f'int main(void) {{ printf("%d %d", (int){a}_dimensions()[0], (int){b}_dimensions()[0]); }}'
    )
    sources = [zoo_outdirs[n] / f"{n}_residuals.c" for n in (a, b)]
    flags = [*STRICT, f"-I{zoo_outdirs[a]}", f"-I{zoo_outdirs[b]}"]
    build_c(tmp_path / "both", *flags, tmp_path / "main.c", *sources, "-lm")

    assert subprocess.run([str(tmp_path / "both")], capture_output=True, text=True).stdout == "2 4"
