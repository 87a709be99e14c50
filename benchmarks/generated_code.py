"""Throughput of the generated residual code on the example (the single-link manipulator).

Compiles the example with bgc into a temporary folder and measures, over ``--samples``
samples (default 1e6) of smooth signals at dt = 1e-3:

- generated C (``<name>_earrs``, linear and exact forms, and ``<name>_arrs``), built with
  ``cc -O2`` (the flags of ``bgc.codegen.c_loader``) and with ``-O3 -march=native``, timed inside
  a small C driver with ``clock_gettime`` (best of ``--repeats``);
- one streaming step (``<name>_detector_step``: observer update, EARRs, J_L over 1000
  samples, the sliding IEARR over 100 samples, alarms) in C, timed by the detector's driver
  below over the same number of samples (best of ``--repeats``), with both sets of flags;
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

import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from types import ModuleType

import numpy as np
import sympy
from record import Cell, best_of, command_line, machine_stamp, save, significant, table

from bgc.codegen.kernels import signal_atoms
from bgc.pipeline import run

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "single_link_manipulator.yaml"
NAME = "single_link_manipulator"
MOTOR = ROOT / "models" / "dc_motor_flexible_shaft.yaml"
MOTOR_NAME = "dc_motor_flexible_shaft"
MOTOR_DT, WINDOW = 1e-4, 100
FLAGS = {"-O2": ["-O2"], "-O3 -march=native": ["-O3", "-march=native"]}

#: The head of both drivers: the model's header (@NAME@) and a monotonic clock.
PRELUDE = r"""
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
"""

#: The example's EARRs (linear, exact) and ARRs: best seconds of each over n samples.
DRIVER = r"""
int main(int argc, char **argv)
{
    const size_t n = (size_t)atol(argv[1]);
    const int repeats = atoi(argv[2]);
    const double dt = 1e-3;
    double *e = malloc(n * 2 * sizeof *e), *y = malloc(n * 2 * sizeof *y);
    double *u = malloc(n * sizeof *u), *r = malloc(n * 2 * sizeof *r);
    double best[3] = {1e30, 1e30, 1e30}, check = 0.0;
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
    printf("%.9g %.9g %.9g %g\n", best[0], best[1], best[2], check);
    return 0;
}
"""

#: The C detector of one model (@NAME@, sizes, dt, gain and the signals y_j(t), u_j(t)
#: filled in): best seconds per step.
DETECTOR_DRIVER = r"""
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
    double e[@NY@], r[@NR@], J[@NR@], iearr[@NR@], Jw[@NR@], limits[@NR@], best = 1e30;
    double check = 0.0;
    int alarm[@NR@], walarm[@NR@], rep;
    const double gain[] = { @GAIN@ };
    size_t k, j;
    (void)argc;
    @NAME@_params_default(&p);
    for (k = 0; k < n; ++k) {
        const double t = (double)k * dt;
        for (j = 0; j < @NY@; ++j) y[@NY@ * k + j] = @Y@;
        for (j = 0; j < @NU@; ++j) u[@NU@ * k + j] = @U@;
    }
    for (j = 0; j < @NR@; ++j) limits[j] = 1.0;
    for (rep = 0; rep < repeats; ++rep) {
        double start, seconds;
        if (@NAME@_detector_init(&det, &p, dt, gain, NULL, samples, 0, window, exact, keep,
                @NAME@_detector_work_size(samples, window), work,
                @NAME@_detector_init_work_size()) != 0) return 2;
        start = now();
        for (k = 0; k < n; ++k)
            @NAME@_detector_step(&det, &y[@NY@ * k], &u[@NU@ * k], e, r, J, iearr, limits, alarm,
                    Jw, limits, walarm);
        seconds = now() - start;
        if (seconds < best) best = seconds;
        check += r[0] + J[@NR@ - 1] + iearr[0];
    }
    printf("%.9g %g\n", best / (double)n, check);
    return 0;
}
"""

#: The signals of each model's detector driver, as C expressions in ``t`` and ``j``.
SIGNALS = {
    NAME: ("(j == 0 ? sin(t) : cos(0.7 * t))", "sin(2.0 * t)"),
    MOTOR_NAME: ("sin((30.0 - 10.0 * (double)j) * t + (double)j)", "sin(31.4 * t + (double)j)"),
}


def _compile(folder: Path, model: Path, name: str) -> ModuleType:
    """``bgc compile`` ``model`` into ``folder`` and import its Python module."""
    from bgc.cli import main

    if main(["compile", str(model), "-o", str(folder), "-q"]) != 0:
        raise SystemExit("bgc compile failed")
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}_residuals.py")
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load {folder / f'{name}_residuals.py'}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run_c(folder: Path, name: str, text: str, flags: list[str], *args: object) -> list[float]:
    """Build the driver ``text`` (after :data:`PRELUDE`) with ``flags``, run it, read it."""
    stem = "driver" + "".join(f.strip("-=") for f in flags) + str(zlib.crc32(text.encode()))
    (folder / f"{stem}.c").write_text(PRELUDE.replace("@NAME@", name) + text)
    sources = [str(folder / f"{stem}.c"), str(folder / f"{name}_residuals.c")]
    cc = ["cc", "-std=c99", *flags, "-I", str(folder), *sources, "-lm", "-o", str(folder / stem)]
    subprocess.run(cc, check=True)
    done = subprocess.run([str(folder / stem), *map(str, args)], capture_output=True, text=True)
    done.check_returncode()
    return [float(v) for v in done.stdout.split()[:-1]]


def _c_detector(
    folder: Path, name: str, module, dt: float, exact: bool, samples: int, repeats: int, flags
) -> float:
    """Seconds of one ``<name>_detector_step``, best of ``repeats``."""
    filled = {
        "NAME": name,
        "GAIN": ", ".join(repr(float(v)) for row in module.OBSERVER_GAIN for v in row),
        "NY": len(module.OUTPUTS),
        "NU": len(module.INPUTS),
        "NR": len(module.ROWS),
        "DT": repr(dt),
        "Y": SIGNALS[name][0],
        "U": SIGNALS[name][1],
    }
    text = DETECTOR_DRIVER
    for key, value in filled.items():
        text = text.replace(f"@{key}@", str(value))
    (seconds,) = _run_c(folder, name, text, flags, samples, int(exact), repeats, WINDOW)
    return seconds


def _python_detector(
    module, form: str, steps: int, block: int, repeats: int
) -> tuple[float, float, float]:
    """Median seconds of one step, and samples per second of wall and CPU time of run."""
    t = np.arange(max(steps, block)) * MOTOR_DT  # the C driver's signals
    y = np.column_stack([np.sin((30.0 - 10.0 * j) * t + j) for j in range(len(module.OUTPUTS))])
    u = np.column_stack([np.sin(31.4 * t + j) for j in range(len(module.INPUTS))])
    limits = [1.0] * len(module.ROWS)
    options = {"window": WINDOW, "thresholds": {"earrs": limits, "iearrs": limits}, "form": form}
    detector = module.Detector(MOTOR_DT, **options)
    times = []
    for k in range(steps):
        start = time.perf_counter()
        detector.step(y[k], u[k])
        times.append(time.perf_counter() - start)
    wall = cpu = float("inf")
    for _ in range(repeats):
        detector = module.Detector(MOTOR_DT, **options)
        start, start_cpu = time.perf_counter(), time.process_time()
        detector.run(y[:block], u[:block])
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    return statistics.median(times[1000:]), block / wall, block / cpu


def _throughput(folder: Path, n: int, repeats: int) -> list[tuple[str, float]]:
    """(what, seconds) of every way of computing the example's residuals over ``n`` samples."""
    module = _compile(folder, MODEL, NAME)
    rows = []
    for label, flags in FLAGS.items():
        linear, exact, arrs = _run_c(folder, NAME, DRIVER, flags, n, repeats)
        step = _c_detector(folder, NAME, module, 1e-3, False, n, repeats, flags)
        rows += [
            (f"C {label}: linear EARRs", linear),
            (f"C {label}: exact EARRs", exact),
            (f"C {label}: ARRs", arrs),
            (f"C {label}: one streaming step", step * n),
        ]
    t = np.arange(n) * 1e-3
    y = np.column_stack([np.sin(t), np.cos(0.7 * t)])
    u = np.sin(2 * t)[:, None]
    e = 1e-3 * np.column_stack([np.sin(5 * t), np.cos(3 * t)])
    for form in ("linear", "exact"):
        earrs = best_of(partial(module.earrs, t, e, y, u, form=form), repeats)
        rows.append((f"numpy module: {form} EARRs (with derivatives)", earrs))
    compiled = run(MODEL)
    if compiled.diagnosis is None:
        raise SystemExit(f"{MODEL}: no diagnosis to time")
    signals = {"y1": y[:, 0], "y2": y[:, 1], "u": u[:, 0], "e_y1": e[:, 0], "e_y2": e[:, 1]}
    for form, expressions in (
        ("linear", compiled.diagnosis.earr.linear),
        ("exact", compiled.diagnosis.earr.exact),
    ):
        kernel = getattr(module, f"_earr_{form}")
        slots = getattr(module, f"_EARR_{form.upper()}_SLOTS")
        S = np.column_stack(
            [module.causal_derivative(signals[name], 1e-3, order) for _, name, order in slots]
        )
        seconds = best_of(partial(kernel, S, module.PARAMETERS), repeats)
        rows.append((f"numpy module: {form} kernel only", seconds))
        atoms = {}
        for expression in expressions:
            atoms.update(signal_atoms(expression))
        symbols = [sympy.Symbol(f"s{j}") for j in range(len(slots))]
        to_slots = {
            atoms[name, order]: s for (_, name, order), s in zip(slots, symbols, strict=True)
        }
        values = {s: sympy.Float(v) for s, v in compiled.model.parameter_values.items()}
        body = [e_.xreplace(to_slots).xreplace(values) for e_ in expressions]
        columns = [S[:, j] for j in range(S.shape[1])]
        for cse in (False, True):
            function = sympy.lambdify(symbols, body, "numpy", cse=cse)
            seconds = best_of(partial(function, *columns), repeats)
            rows.append((f"sympy.lambdify{' (cse)' if cse else ''}: {form} kernel", seconds))
    return rows


def _cc_version() -> str:
    try:
        done = subprocess.run(["cc", "--version"], capture_output=True, text=True)
    except OSError:
        return "none"
    return done.stdout.splitlines()[0] if done.returncode == 0 and done.stdout else "unknown"


def main(argv: list[str] | None = None) -> int:
    """Print the two tables (throughput, streaming detector) and write the record."""
    parser = command_line("generated_code", __doc__)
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
    args = parser.parse_args(argv)
    if args.steps <= 1000:
        parser.error("--steps must exceed 1000 (the steps before J_L's window is full)")
    n = args.samples
    stamp = machine_stamp("sympy", cc=_cc_version())
    print(f"{n} samples, best of {args.repeats}")
    with tempfile.TemporaryDirectory() as scratch:
        measured = _throughput(Path(scratch), n, args.repeats)
    columns = ["what", "seconds", "samples/s", "ns/sample"]
    rows: Iterator[list[Cell]] = (
        [label, significant(s, 4), significant(n / s, 3), significant(1e9 * s / n, 3)]
        for label, s in measured
    )
    throughput = table("throughput", columns, rows)
    print(
        f"\nstreaming detector of {MOTOR_NAME} (dt = {MOTOR_DT}, J_L over 1000 samples, "
        f"IEARR over {WINDOW} samples, alarms)"
    )
    columns = [
        "form",
        "Python step us/step",
        "Python block samples/s (wall)",
        "(CPU time)",
        "C step ns",
    ]
    with tempfile.TemporaryDirectory() as scratch:
        module = _compile(Path(scratch), MOTOR, MOTOR_NAME)

        def row(form: str) -> list[Cell]:
            step, wall, cpu = _python_detector(module, form, args.steps, args.block, args.repeats)
            exact = form == "exact"
            c_step = _c_detector(
                Path(scratch), MOTOR_NAME, module, MOTOR_DT, exact, n, args.repeats, ["-O2"]
            )
            return [form, *map(significant, (1e6 * step, wall, cpu, 1e9 * c_step))]

        detector = table("detector", columns, map(row, ("linear", "exact")))
    save(args, argv, stamp, [throughput, detector])
    return 0


if __name__ == "__main__":
    sys.exit(main())
