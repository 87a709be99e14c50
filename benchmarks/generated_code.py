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

Then the streaming detector of the zoo's 4-state motor (``models/dc_motor_flexible_shaft.yaml``,
its certified gain, dt = 1e-4, J_L over ``L_w`` = 1000 samples, the sliding IEARR over 100
samples, alarms), linear and exact forms, in a second table:

- the generated Python ``Detector.step``: the median over ``--steps`` steps (default 20000)
  of the wall time of one step, timed after the first 1000 (J_L's window is full from then);
- the block call ``Detector.run`` over ``--block`` samples (default 1e5), best of
  ``--repeats``, in samples per second of wall time (and of the process's CPU time, which
  another process on the machine slows less);
- ``<name>_detector_step`` in C (``cc -O2``, the flags of ``load_c``), timed in a C driver
  over ``--samples`` steps, best of ``--repeats``.

Run: ``.venv/bin/python benchmarks/generated_code.py [--samples 1000000] [--repeats 5]
[--steps 20000] [--block 100000]``. Timings are on demand only; tests never assert on them.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import sympy
from record import (
    Cell,
    add_json_option,
    machine_stamp,
    print_head,
    print_row,
    significant,
    write_record,
)

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "single_link_manipulator.yaml"
NAME = "single_link_manipulator"
MOTOR = ROOT / "models" / "dc_motor_flexible_shaft.yaml"
MOTOR_NAME = "dc_motor_flexible_shaft"
MOTOR_DT, MOTOR_WINDOW = 1e-4, 100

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


#: The C detector of one model (NAME, sizes, dt and gain filled in): best time per step.
DETECTOR_DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "@NAME@_residuals.h"

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    const size_t n = (size_t)atol(argv[1]);
    const int exact = atoi(argv[2]), repeats = atoi(argv[3]);
    const size_t window = (size_t)atol(argv[4]), samples = 1000;
    const double dt = @DT@;
    static @NAME@_detector det;
    @NAME@_params p;
    double *y = malloc(n * @NY@ * sizeof *y), *u = malloc(n * @NU@ * sizeof *u);
    double *keep = malloc(@NAME@_detector_work_size(samples, window) * sizeof *keep);
    double *work = malloc(@NAME@_detector_init_work_size() * sizeof *work);
    double e[@NY@], r[@NR@], J[@NR@], iearr[@NR@], limits[@NR@], best = 1e30, check = 0.0;
    int alarm[@NR@], rep;
    const double gain[] = { @GAIN@ };
    size_t k, j;
    (void)argc;
    @NAME@_params_default(&p);
    for (k = 0; k < n; ++k) {
        const double t = (double)k * dt;
        for (j = 0; j < @NY@; ++j) y[@NY@ * k + j] = sin((30.0 - 10.0 * (double)j) * t + (double)j);
        for (j = 0; j < @NU@; ++j) u[@NU@ * k + j] = sin(31.4 * t + (double)j);
    }
    for (j = 0; j < @NR@; ++j) limits[j] = 1.0;
    for (rep = 0; rep < repeats; ++rep) {
        double start, seconds;
        if (@NAME@_detector_init(&det, &p, dt, gain, NULL, samples, 0, window, exact, keep,
                @NAME@_detector_work_size(samples, window), work,
                @NAME@_detector_init_work_size()) != 0) return 2;
        start = now();
        for (k = 0; k < n; ++k)
            @NAME@_detector_step(&det, &y[@NY@ * k], &u[@NU@ * k], e, r, J, iearr, limits, alarm);
        seconds = now() - start;
        if (seconds < best) best = seconds;
        check += r[0] + J[@NR@ - 1] + iearr[0];
    }
    printf("%.9g %g\n", best / (double)n, check);
    return 0;
}
"""


def _compile_example(folder: Path, model: Path = MODEL) -> None:
    from bgc.cli import main

    if main(["compile", str(model), "-o", str(folder), "-q"]) != 0:
        raise SystemExit("bgc compile failed")


def _load(folder: Path, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}_residuals.py")
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load {folder / f'{name}_residuals.py'}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _motor_signals(n: int, outputs: int, inputs: int) -> tuple[np.ndarray, np.ndarray]:
    """The C driver's signals: y_j = sin((30 - 10 j) t + j), u_j = sin(31.4 t + j)."""
    t = np.arange(n) * MOTOR_DT
    y = np.column_stack([np.sin((30.0 - 10.0 * j) * t + j) for j in range(outputs)])
    u = np.column_stack([np.sin(31.4 * t + j) for j in range(inputs)])
    return y, u


def _python_detector(
    module, form: str, steps: int, block: int, repeats: int
) -> tuple[float, float, float]:
    """Median seconds of one step, and samples per second of wall and CPU time of run."""
    y, u = _motor_signals(max(steps, block), len(module.OUTPUTS), len(module.INPUTS))
    options = {"window": MOTOR_WINDOW, "thresholds": [1.0] * len(module.ROWS), "form": form}
    detector = module.Detector(MOTOR_DT, **options)
    times = []
    for k in range(steps):
        start = time.perf_counter()
        detector.step(y[k], u[k])
        times.append(time.perf_counter() - start)
    step = statistics.median(times[1000:])
    wall = cpu = float("inf")
    for _ in range(repeats):
        detector = module.Detector(MOTOR_DT, **options)
        start, start_cpu = time.perf_counter(), time.process_time()
        detector.run(y[:block], u[:block])
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    return step, block / wall, block / cpu


def _c_detector(folder: Path, module, exact: bool, samples: int, repeats: int) -> float:
    """Seconds of one ``<name>_detector_step`` (cc -O2), best of ``repeats``."""
    gain = ", ".join(repr(float(v)) for row in module.OBSERVER_GAIN for v in row)
    text = DETECTOR_DRIVER
    for key, value in (
        ("NAME", MOTOR_NAME),
        ("GAIN", gain),
        ("NY", len(module.OUTPUTS)),
        ("NU", len(module.INPUTS)),
        ("NR", len(module.ROWS)),
        ("DT", repr(MOTOR_DT)),
    ):
        text = text.replace(f"@{key}@", str(value))
    driver = folder / "detector_driver.c"
    driver.write_text(text)
    binary = folder / "detector_driver"
    subprocess.run(
        [
            "cc",
            "-std=c99",
            "-O2",
            "-I",
            str(folder),
            str(driver),
            str(folder / f"{MOTOR_NAME}_residuals.c"),
            "-lm",
            "-o",
            str(binary),
        ],
        check=True,
    )
    output = subprocess.run(
        [str(binary), str(samples), str(int(exact)), str(repeats), str(MOTOR_WINDOW)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return float(output[0])


def _detector_rows(samples: int, repeats: int, steps: int, block: int) -> list[tuple]:
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        _compile_example(folder, MOTOR)
        module = _load(folder, MOTOR_NAME)
        rows = []
        for form in ("linear", "exact"):
            step, wall, cpu = _python_detector(module, form, steps, block, repeats)
            c_step = _c_detector(folder, module, form == "exact", samples, repeats)
            rows.append((form, step, wall, cpu, c_step))
        return rows


def _c_times(folder: Path, samples: int, repeats: int, flags: list[str], gain: str) -> list[float]:
    driver = folder / "driver.c"
    driver.write_text(DRIVER.replace("GAIN", gain))
    binary = folder / ("driver" + "".join(f.strip("-=") for f in flags))
    subprocess.run(
        [
            "cc",
            "-std=c99",
            *flags,
            "-I",
            str(folder),
            str(driver),
            str(folder / f"{NAME}_residuals.c"),
            "-lm",
            "-o",
            str(binary),
        ],
        check=True,
    )
    output = subprocess.run(
        [str(binary), str(samples), str(repeats)], capture_output=True, text=True, check=True
    ).stdout.split()
    return [float(v) for v in output[:4]]


def _best(function, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def _cc_version() -> str:
    try:
        done = subprocess.run(["cc", "--version"], capture_output=True, text=True)
    except OSError:
        return "none"
    return done.stdout.splitlines()[0] if done.returncode == 0 and done.stdout else "unknown"


def main(argv: list[str] | None = None) -> int:
    """Print the two tables (throughput, streaming detector) and write the record."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--steps",
        type=int,
        default=20_000,
        help="Python Detector.step calls timed (the median is reported)",
    )
    parser.add_argument(
        "--block", type=int, default=100_000, help="samples of one Python Detector.run call"
    )
    add_json_option(parser, "generated_code")
    args = parser.parse_args(argv)
    if args.steps <= 1000:
        parser.error("--steps must exceed 1000 (the steps before J_L's window is full)")
    n = args.samples
    stamp = machine_stamp({"sympy": sympy.__version__, "cc": _cc_version()})
    print(f"{n} samples, best of {args.repeats}")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        _compile_example(folder)
        module = _load(folder, NAME)
        gain = ", ".join(repr(float(v)) for row in module.OBSERVER_GAIN for v in row)
        rows = []
        for label, flags in (("-O2", ["-O2"]), ("-O3 -march=native", ["-O3", "-march=native"])):
            linear, exact, arrs, step = _c_times(folder, n, args.repeats, flags, gain)
            rows += [
                (f"C {label}: linear EARRs", linear),
                (f"C {label}: exact EARRs", exact),
                (f"C {label}: ARRs", arrs),
            ]
            rows.append((f"C {label}: one streaming step", step * n))
        t = np.arange(n) * 1e-3
        y = np.column_stack([np.sin(t), np.cos(0.7 * t)])
        u = np.sin(2 * t)[:, None]
        e = 1e-3 * np.column_stack([np.sin(5 * t), np.cos(3 * t)])
        for form in ("linear", "exact"):
            rows.append(
                (
                    f"numpy module: {form} EARRs (with derivatives)",
                    _best(lambda form=form: module.earrs(t, e, y, u, form=form), args.repeats),
                )
            )
        from bgc.pipeline import run

        compiled = run(MODEL)
        diagnosis = compiled.diagnosis
        if diagnosis is None:
            raise SystemExit(f"{MODEL}: no diagnosis to time")
        for form, expressions in (
            ("linear", diagnosis.earr.linear),
            ("exact", diagnosis.earr.exact),
        ):
            kernel = getattr(module, f"_earr_{form}")
            slots = getattr(module, f"_EARR_{form.upper()}_SLOTS")
            signals = {"y1": y[:, 0], "y2": y[:, 1], "u": u[:, 0], "e_y1": e[:, 0], "e_y2": e[:, 1]}
            S = np.column_stack(
                [module.causal_derivative(signals[name], 1e-3, order) for _, name, order in slots]
            )
            rows.append(
                (
                    f"numpy module: {form} kernel only",
                    _best(lambda kernel=kernel, S=S: kernel(S, module.PARAMETERS), args.repeats),
                )
            )
            from bgc.codegen.kernels import signal_atoms

            atoms = {}
            for expression in expressions:
                atoms.update(signal_atoms(expression))
            keys = [(name, order) for _, name, order in slots]
            symbols = [sympy.Symbol(f"s{j}") for j in range(len(keys))]
            values = {sympy.Symbol(k, real=True): v for k, v in module.PARAMETERS.items()}
            body = [
                e_.xreplace({atoms[k]: s for k, s in zip(keys, symbols, strict=True)}).xreplace(
                    {s: sympy.Float(v) for s, v in compiled.model.parameter_values.items()}
                )
                for e_ in expressions
            ]
            del values
            for cse in (False, True):
                function = sympy.lambdify(symbols, body, "numpy", cse=cse)
                columns = [S[:, j] for j in range(S.shape[1])]
                rows.append(
                    (
                        f"sympy.lambdify{' (cse)' if cse else ''}: {form} kernel",
                        _best(lambda f=function, c=columns: f(*c), args.repeats),
                    )
                )
    throughput_columns = ["what", "seconds", "samples/s", "ns/sample"]
    print_head(throughput_columns)
    throughput: list[list[Cell]] = []
    for label, seconds in rows:
        row: list[Cell] = [
            label,
            significant(seconds, 4),
            significant(n / seconds, 3),
            significant(1e9 * seconds / n, 3),
        ]
        print_row(row)
        throughput.append(row)
    detector = _detector_rows(n, args.repeats, args.steps, args.block)
    print(
        f"\nstreaming detector of {MOTOR_NAME} (dt = {MOTOR_DT}, J_L over 1000 samples, "
        f"IEARR over {MOTOR_WINDOW} samples, alarms)"
    )
    detector_columns = [
        "form",
        "Python step us/step",
        "Python block samples/s (wall)",
        "(CPU time)",
        "C step ns",
    ]
    print_head(detector_columns)
    detector_rows: list[list[Cell]] = []
    for form, step, wall, cpu, c_step in detector:
        row = [
            form,
            significant(1e6 * step),
            significant(wall),
            significant(cpu),
            significant(1e9 * c_step),
        ]
        print_row(row)
        detector_rows.append(row)
    command = "benchmarks/generated_code.py " + " ".join(argv if argv is not None else sys.argv[1:])
    tables: list[dict[str, object]] = [
        {"id": "throughput", "columns": throughput_columns, "rows": throughput},
        {"id": "detector", "columns": detector_columns, "rows": detector_rows},
    ]
    write_record(args.json, "generated_code", command.strip(), tables, stamp)
    print(f"record: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
