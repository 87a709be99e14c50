"""Throughput of the generated residual code on the example (the single-link manipulator).

Compiles the example with bgc into a temporary folder and measures, over ``--samples``
samples (default 1e6) of smooth signals at dt = 1e-3:

- generated C (``<name>_earrs``, linear and exact forms, and ``<name>_arrs``), built with
  ``cc -O2`` (the flags of ``bgc.codegen.c_loader``) and with ``-O3 -march=native``, timed inside
  a small C driver with ``clock_gettime`` (best of ``--repeats``);
- one streaming step (``<name>_detector_step``: observer update, EARRs, J_L over 1000
  samples, the sliding IEARR over 100 samples, alarms) in C,
  averaged over the same number of samples;
- the generated numpy module's ``earrs`` (linear and exact) and its kernels alone;
- ``sympy.lambdify`` of the same EARR expressions (numpy, with and without ``cse=True``)
  evaluated on the same precomputed slot arrays as the generated kernels.

Run: ``.venv/bin/python benchmarks/codegen.py [--samples 1000000] [--repeats 5]``.
Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import sympy

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "single_link_manipulator.yaml"
NAME = "single_link_manipulator"

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "single_link_manipulator_residuals.h"

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    const size_t n = (size_t)atol(argv[1]);
    const int repeats = atoi(argv[2]);
    const double dt = 1e-3;
    double *e = malloc(n * 2 * sizeof *e), *y = malloc(n * 2 * sizeof *y);
    double *u = malloc(n * sizeof *u), *r = malloc(n * 2 * sizeof *r);
    double best[4] = {1e30, 1e30, 1e30, 1e30}, check = 0.0;
    single_link_manipulator_params p;
    size_t k;
    int rep, form;
    (void)argc;
    single_link_manipulator_params_default(&p);
    for (k = 0; k < n; ++k) {
        const double t = (double)k * dt;
        y[2 * k] = sin(t); y[2 * k + 1] = cos(0.7 * t); u[k] = sin(2.0 * t);
        e[2 * k] = 1e-3 * sin(5.0 * t); e[2 * k + 1] = 1e-3 * cos(3.0 * t);
    }
    for (rep = 0; rep < repeats; ++rep) {
        double start;
        for (form = 0; form < 2; ++form) {
            start = now();
            single_link_manipulator_earrs(&p, n, 0.0, dt, form, e, 2, y, 2, u, 1, r, 2);
            if (now() - start < best[form]) best[form] = now() - start;
            check += r[2 * (n - 1)];
        }
        start = now();
        single_link_manipulator_arrs(&p, n, 0.0, dt, y, 2, u, 1, r, 2);
        if (now() - start < best[2]) best[2] = now() - start;
        check += r[2 * (n - 1)];
    }
    {
        static single_link_manipulator_detector det;
        double *keep = malloc(single_link_manipulator_detector_work_size(1000, 100)
                              * sizeof *keep);
        double *work = malloc(single_link_manipulator_detector_init_work_size() * sizeof *work);
        double ee[2], rr[2], JJ[2], II[2], limits[2] = {1.0, 1.0};
        int alarm[2];
        const double gain[] = { GAIN };
        double start;
        if (single_link_manipulator_detector_init(&det, &p, dt, gain, NULL, 1000, 0, 100, 0,
                keep, single_link_manipulator_detector_work_size(1000, 100), work,
                single_link_manipulator_detector_init_work_size()) != 0) return 2;
        start = now();
        for (k = 0; k < n; ++k)
            single_link_manipulator_detector_step(&det, &y[2 * k], &u[k], ee, rr, JJ, II,
                                                  limits, alarm);
        best[3] = (now() - start) / (double)n;
        check += rr[0];
    }
    printf("%.9g %.9g %.9g %.9g %g\n", best[0], best[1], best[2], best[3], check);
    return 0;
}
"""


def _compile_example(folder: Path) -> None:
    from bgc.cli import main

    if main(["compile", str(MODEL), "-o", str(folder), "-q"]) != 0:
        raise SystemExit("bgc compile failed")


def _c_times(folder: Path, samples: int, repeats: int, flags: list[str], gain: str
             ) -> list[float]:
    driver = folder / "driver.c"
    driver.write_text(DRIVER.replace("GAIN", gain))
    binary = folder / ("driver" + "".join(f.strip("-=") for f in flags))
    subprocess.run(["cc", "-std=c99", *flags, "-I", str(folder), str(driver),
                    str(folder / f"{NAME}_residuals.c"), "-lm", "-o", str(binary)], check=True)
    output = subprocess.run([str(binary), str(samples), str(repeats)], capture_output=True,
                            text=True, check=True).stdout.split()
    return [float(v) for v in output[:4]]


def _best(function, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    n = args.samples
    print(f"python {platform.python_version()}, numpy {np.__version__}, sympy "
          f"{sympy.__version__}; {platform.machine()}; {n} samples, best of {args.repeats}")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        _compile_example(folder)
        spec = importlib.util.spec_from_file_location("m", folder / f"{NAME}_residuals.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        gain = ", ".join(repr(float(v)) for row in module.OBSERVER_GAIN for v in row)
        rows = []
        for label, flags in (("-O2", ["-O2"]), ("-O3 -march=native", ["-O3", "-march=native"])):
            linear, exact, arrs, step = _c_times(folder, n, args.repeats, flags, gain)
            rows += [(f"C {label}: linear EARRs", linear), (f"C {label}: exact EARRs", exact),
                     (f"C {label}: ARRs", arrs)]
            rows.append((f"C {label}: one streaming step", step * n))
        t = np.arange(n) * 1e-3
        y = np.column_stack([np.sin(t), np.cos(0.7 * t)])
        u = np.sin(2 * t)[:, None]
        e = 1e-3 * np.column_stack([np.sin(5 * t), np.cos(3 * t)])
        for form in ("linear", "exact"):
            rows.append((f"numpy module: {form} EARRs (with derivatives)",
                         _best(lambda form=form: module.earrs(t, e, y, u, form=form),
                               args.repeats)))
        from bgc.pipeline import compile_model

        compiled = compile_model(MODEL)
        for form, expressions in (("linear", compiled.diagnosis.earr.linear),
                                  ("exact", compiled.diagnosis.earr.exact)):
            kernel = getattr(module, f"_earr_{form}")
            slots = getattr(module, f"_EARR_{form.upper()}_SLOTS")
            signals = {"y1": y[:, 0], "y2": y[:, 1], "u": u[:, 0], "e_y1": e[:, 0],
                       "e_y2": e[:, 1]}
            S = np.column_stack([module.causal_derivative(signals[name], 1e-3, order)
                                 for _, name, order in slots])
            rows.append((f"numpy module: {form} kernel only", _best(
                lambda kernel=kernel, S=S: kernel(S, module.PARAMETERS), args.repeats)))
            from bgc.codegen.kernels import signal_atoms

            atoms = {}
            for expression in expressions:
                atoms.update(signal_atoms(expression))
            keys = [(name, order) for _, name, order in slots]
            symbols = [sympy.Symbol(f"s{j}") for j in range(len(keys))]
            values = {sympy.Symbol(k, real=True): v for k, v in module.PARAMETERS.items()}
            body = [e_.xreplace({atoms[k]: s for k, s in zip(keys, symbols, strict=True)})
                    .xreplace({s: sympy.Float(v) for s, v in
                               compiled.model.parameter_values.items()})
                    for e_ in expressions]
            del values
            for cse in (False, True):
                function = sympy.lambdify(symbols, body, "numpy", cse=cse)
                columns = [S[:, j] for j in range(S.shape[1])]
                rows.append((f"sympy.lambdify{' (cse)' if cse else ''}: {form} kernel",
                             _best(lambda f=function, c=columns: f(*c), args.repeats)))
    width = max(len(label) for label, _ in rows)
    print(f"{'what':<{width}}  {'seconds':>10}  {'samples/s':>12}  {'ns/sample':>10}")
    for label, seconds in rows:
        print(f"{label:<{width}}  {seconds:10.4g}  {n / seconds:12.4g}  {1e9 * seconds / n:10.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
