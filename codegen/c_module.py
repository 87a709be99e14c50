"""The generated ``<name>_residuals.h`` and ``<name>_residuals.c`` (C99).

The same kernels as the Python module (:mod:`bgc.codegen.python_module`), printed by
:mod:`bgc.codegen.printing` (integer powers up to 4 become products), parameter-only
subexpressions computed once before the sample loop, and the C runtime (``c_runtime/``, what
does not depend on the model) pasted in, called by thin wrappers with constant sizes. The
exported functions are :data:`bgc.codegen.c_interface.FUNCTIONS`, their prototypes and
definition signatures printed from it: batch over ``n`` samples, arrays with a row stride in
elements, a params struct, no malloc, no globals, the model's name as prefix, a status code
from every function. The same model gives the same bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import sympy
from sympy.printing.c import C99CodePrinter

import bgc

from .c_interface import (
    BY_NAME,
    DIMENSIONS,
    FUNCTIONS,
    RUNTIME_TEXT,
    STATUS,
    CFunction,
)
from .ir import ResidualKernels, SlotTable, runtime_version
from .kernels import Kernel
from .printing import ExpressionPrinter
from .runtime import derivative_weights
from .text import with_units

#: The expression printer (sympy's C99 printer only for what it does not print itself).
_PRINT = ExpressionPrinter("c", C99CodePrinter().doprint)

#: The exact IEARR's nonlinear term Psi(y) - Psi(y - e) per row: an internal function with
#: the parameters of ``earrs`` but ``exact``.
_PSI_DIFFERENCE = CFunction(
    "psi_difference",
    "int",
    tuple(p for p in BY_NAME["earrs"].parameters if p[1] != "exact"),
    "Psi(y) - Psi(y - e) per row.",
)


def _print(expression: sympy.Expr, names: Mapping[sympy.Symbol, str] | None = None) -> str:
    return _PRINT(expression, names or {})


def _double(value: float) -> str:
    return repr(float(value))  # always with ".", "e", "inf" or "nan": a double literal


def _doubles(values) -> str:
    return ", ".join(_double(v) for v in values)


def _strided(name: str, stride: str | None = None) -> str:
    """Row k of a strided argument of a block function, or NULL when it is NULL."""
    return f"{name} == NULL ? NULL : {name} + (ptrdiff_t)k * {stride or name + '_stride'}"


def _unused(function: CFunction) -> str:
    """``(void)parameter;`` for each parameter of a function that only returns a status."""
    return "    " + " ".join(f"(void){name};" for _, name in function.parameters)


def _call(function: CFunction, runtime: str | None = None) -> list[str]:
    """The body of a wrapper that passes its arguments on to the runtime's function."""
    arguments = ", ".join(name for _, name in function.parameters)
    return [f"    return BGC_RT({runtime or function.name})({arguments});"]


def _locals(k: Kernel, slot_names: Sequence[str]) -> dict[sympy.Symbol, str]:
    """The C name of every symbol a kernel's expressions read."""
    rename = dict(zip(k.slots, slot_names, strict=True))
    rename.update({p: f"p_{p.name}" for p in k.parameters})
    for symbol, _ in (*k.hoisted, *k.shared):
        rename[symbol] = f"c_{k.name}{symbol.name}"
    return rename


def _parameters(kernels: Sequence[Kernel], indent: str) -> list[str]:
    """One ``const double p_<name>`` per parameter that any of the kernels reads."""
    names = sorted({p.name for k in kernels for p in k.parameters})
    return [f"{indent}const double p_{name} = params->p_{name};" for name in names]


def _hoisted(k: Kernel, rename, indent: str) -> list[str]:
    return [f"{indent}const double {rename[s]} = {_print(v, rename)};" for s, v in k.hoisted]


def _body(k: Kernel, rename, indent: str, targets: Sequence[str]) -> list[str]:
    lines = [f"{indent}const double {rename[s]} = {_print(v, rename)};" for s, v in k.shared]
    lines += [
        f"{indent}{target} = {_print(v, rename)};"
        for target, v in zip(targets, k.outputs, strict=True)
    ]
    return lines


class CModule:
    """Prints the header and the source of one model."""

    def __init__(self, ir: ResidualKernels):
        self.ir = ir
        gain, info = ir.gain, ir.info
        self.gain_parameters = dict(gain.parameters) if gain else {}
        self.gain = None if gain is None else [float(v) for row in gain.L for v in row]
        self.lyapunov = (
            None
            if gain is None or gain.P is None or gain.beta is None
            else ([float(v) for row in gain.P for v in row], float(gain.beta))
        )
        self.name = info.name
        self.prefix = f"{info.name}_"
        self.macro = info.name.upper() + "_"
        self.parameters = list(info.parameters)
        self.values = dict(info.parameters)
        self.states = list(info.states)
        self.inputs = list(info.inputs)
        self.outputs = list(info.outputs)
        self.signal_inputs = list(info.signal_inputs)
        self.arr_rows = list(info.arr_rows)
        self.rows = list(info.rows)
        self.digest = info.digest
        self.region: dict[str, Any] | None = (
            dict(info.region) if self.rows and info.region is not None else None
        )
        sizes = [self.states, self.inputs, self.outputs, self.signal_inputs, self.arr_rows]
        sizes += [self.rows, self.parameters]
        self.dimensions = dict(zip(DIMENSIONS, map(len, sizes), strict=True))

    def _define(self, name: str, body: Sequence[str]) -> list[str]:
        """An exported function: its signature from the interface table, then its body."""
        return [BY_NAME[name].signature(self.prefix), "{", *body, "}", ""]

    def _unavailable(self, name: str, *checks: str) -> list[str]:
        """An exported function the model lacks: ENOTAVAIL (after ``checks``)."""
        return self._define(
            name, [_unused(BY_NAME[name]), *checks, f"    return {self.macro}ENOTAVAIL;"]
        )

    # --- header -------------------------------------------------------------------------

    def header(self) -> str:
        m, M = self.prefix, self.macro
        guard = f"{M}RESIDUALS_H"
        units = self.ir.info.slot_units
        lines = [
            f"/* Residuals of the model '{self.name}', generated by bgc {bgc.__version__}. "
            "Do not edit. */",
            f"#ifndef {guard}",
            f"#define {guard}",
            "",
            "#include <stddef.h>",
            "",
            f'#define {M}DIGEST "{self.digest}"',
            *(f"#define {M}{key} {value}" for key, value in self.dimensions.items()),
            f"#define {M}READS_TIME {int(self._reads_time())}",
            "/* The estimator of every derivative of a sampled signal (detection.derivative): "
            "backward, or savitzky-golay with its window W and degree d. */",
            f'#define {M}DERIVATIVE "{self._estimator_text()}"',
            "/* How the detector takes the inputs over a sample period (detection.input_hold): "
            "foh, linear between samples; zoh, held. */",
            f'#define {M}INPUT_HOLD "{self.ir.info.detection.get("input_hold", "foh")}"',
            "/* The parameters (and their values) the model's observer gain was synthesised "
            "for, and their digest; change them and the gain no longer fits. */",
            f'#define {M}GAIN_PARAMETERS "'
            + ",".join(f"{k}={_double(v)}" for k, v in self.gain_parameters.items())
            + '"',
            f'#define {M}GAIN_DIGEST "{(self.ir.gain and self.ir.gain.digest) or ""}"',
            f"#define {M}HAS_OBSERVER_GAIN {int(self.gain is not None)}",
            "/* Whether arr_thresholds is available (declared uncertainty or noise margin). */",
            f"#define {M}HAS_ARR_THRESHOLDS {int(self.ir.arr_thresholds is not None)}",
            "",
            "/* Status codes. */",
            *(
                f"#define {M}{name} {code}" + (f" /* {what} */" if what else "")
                for code, (name, what, _) in enumerate(STATUS)
            ),
            "",
            "/* Columns, with the units the model declares in brackets. */",
            f"/* x columns (states): {with_units(self.states, units['states'], 'c')} */",
            f"/* u columns (plant inputs): {with_units(self.inputs, units['inputs'], 'c')} */",
            f"/* y and e columns (outputs): {with_units(self.outputs, units['outputs'], 'c')} */",
            "/* u columns of the residual functions: "
            f"{with_units(self.signal_inputs, units['inputs'], 'c')} */",
            "/* ARR rows: "
            + (", ".join(self.arr_rows) or "none")
            + "; EARR/IEARR rows: "
            + (", ".join(self.rows) or "none")
            + " */",
            "",
            "/* Parameters, in model order; the defaults are the model's values. */",
            f"typedef struct {m}params {{",
        ]
        lines += [
            f"    double p_{name}; /* default {_double(self.values[name])} */"
            for name in self.parameters
        ] or ["    double unused;"]
        lines += [f"}} {m}params;", "", *self._detector_struct(), *self._arr_detector_struct()]
        for function in FUNCTIONS:
            lines += [f"/* {function.doc} */", f"{function.signature(m)};", ""]
        lines += [f"#endif /* {guard} */", ""]
        return "\n".join(lines)

    def _reads_time(self) -> bool:
        ns, ni = len(self.states), len(self.inputs)
        return any(
            len(k.slots) > ns + ni for k in (self.ir.plant.state_derivative, self.ir.plant.outputs)
        )

    # --- source -------------------------------------------------------------------------

    def _features(self) -> list[str]:
        """The runtime's parts this model uses (the others are not compiled)."""
        ir = self.ir
        used = {
            "WINDOW_SUMS": ir.window is not None or ir.exact_window is not None,
            "ABSOLUTE": ir.absolute is not None and bool(ir.absolute.terms),
            "STREAM": bool(self.rows),
            "JL": bool(self.rows) or self._streams_arrs(),
            "PREDICTOR": bool(self.rows) and ir.plant.phi_reads_state,
            "REGION": self.region is not None,
            "WINDOW_MOMENTS": bool(self.rows) and ir.window is not None,
        }
        return [f"#define BGC_RT_WITH_{name}" for name, on in used.items() if on]

    def source(self) -> str:
        m, M = self.prefix, self.macro
        lines = [
            f"/* Residuals of the model '{self.name}', generated by bgc {bgc.__version__}. "
            "Do not edit. */",
            f'#include "{self.name}_residuals.h"',
            "",
            f"/* --- the bgc C runtime {runtime_version()[:16]} (codegen/c_runtime), pasted --- */",
            f"#define BGC_RT(name) {m}rt_##name",
            *self._features(),
            RUNTIME_TEXT.rstrip(),
            "",
            "/* --- the model --- */",
            "",
            *self._define(
                "params_default",
                [
                    f"    params->p_{name} = {_double(self.values[name])};"
                    for name in self.parameters
                ]
                or ["    params->unused = 0.0;"],
            ),
            *self._define("digest", [f"    return {M}DIGEST;"]),
            *self._define("param_names", [f'    return "{",".join(self.parameters)}";']),
            f"static const size_t {m}dimension_values[{len(DIMENSIONS)}] = "
            f"{{ {', '.join(f'{M}{key}' for key in DIMENSIONS)} }};",
            *self._define("dimensions", [f"    return {m}dimension_values;"]),
            *self._gain_source(),
        ]
        ir = self.ir
        lines += self._plant_function(
            "state_derivative", ir.plant.state_derivative, "dx", len(self.states)
        )
        lines += self._plant_function("outputs", ir.plant.outputs, "y", len(self.outputs))
        lines += self._residual_function("arrs", [ir.arrs], len(self.arr_rows))
        thresholds = ir.arr_thresholds.table if ir.arr_thresholds else None
        lines += self._residual_function("arr_thresholds", [thresholds], 2 * len(self.arr_rows))
        if self._streams_arrs():
            lines += self._residual_function("arrs", [ir.arrs], len(self.arr_rows), newest=True)
        if self._streams_arrs() and thresholds is not None:
            lines += self._residual_function(
                "arr_thresholds", [thresholds], 2 * len(self.arr_rows), newest=True
            )
        earrs = [ir.earrs.linear, ir.earrs.exact] if ir.earrs else [None]
        lines += self._residual_function("earrs", earrs, len(self.rows))
        if self._streams_newest() and self.rows:
            lines += self._residual_function("earrs", earrs, len(self.rows), newest=True)
        lines += self._window_function()
        if ir.exact_window is not None:
            difference = [ir.exact_window.psi_difference]
            lines += self._residual_function("psi_difference", difference, len(self.rows))
            if self._streams_newest() and self._window_columns() > len(self.outputs):
                lines += self._residual_function(
                    "psi_difference", difference, len(self.rows), newest=True
                )
        lines += self._exact_window_function()
        lines += self._absolute_function()
        lines += self._define("evaluation_function", _call(BY_NAME["evaluation_function"]))
        lines += self._define("alarms", _call(BY_NAME["alarms"]))
        lines += self._detector_source()
        lines += self._arr_detector_source()
        return "\n".join(lines).rstrip() + "\n"

    def _gain_source(self) -> list[str]:
        m = self.prefix
        if self.gain is None:
            return self._define("observer_gain", ["    return NULL;"])
        lines = [
            f"static const double {m}gain_values[{len(self.gain)}] = {{ {_doubles(self.gain)} }};",
            *self._define("observer_gain", [f"    return {m}gain_values;"]),
        ]
        if self.lyapunov is not None:
            entries, beta = self.lyapunov
            lines += [
                "/* The certified observer's Lyapunov matrix P (row-major) and decay "
                "rate beta: detector_init accepts a gain at dt when Phi' P Phi < "
                "exp(-2 beta dt) P. */",
                f"static const double {m}lyapunov_values[{len(entries)}] = "
                f"{{ {_doubles(entries)} }};",
                f"static const double {m}lyapunov_beta = {_double(beta)};",
                "",
            ]
        return lines

    def _checks(
        self,
        arrays: Sequence[tuple[str, int]],
        outputs: Sequence[tuple[str, int]],
        finite: bool = True,
    ) -> list[str]:
        """Argument checks; ``finite=False`` leaves the NaN check to the sample loop."""
        M = self.macro
        lines = ["    if (params == NULL || n == 0) return " + f"{M}EINVAL;"]
        for name, width in (*arrays, *outputs):
            if width == 0:
                lines.append(f"    (void){name}; (void){name}_stride;")
                continue
            lines.append(f"    if ({name} == NULL || {name}_stride < {width}) return {M}EINVAL;")
        for name, width in arrays if finite else ():
            if width:
                lines.append(
                    f"    if (!BGC_RT(finite_rows)(n, {width}, {name}, "
                    f"{name}_stride)) return {M}ENAN;"
                )
        return lines

    def _plant_function(self, name: str, k: Kernel, target: str, width: int) -> list[str]:
        m, M = self.prefix, self.macro
        ns, ni = len(self.states), len(self.inputs)
        timed = len(k.slots) > ns + ni
        slot_names = (
            [f"x[row_x + {j}]" for j in range(ns)]
            + [f"u[row_u + {j}]" for j in range(ni)]
            + (["t[k]"] if timed else [])
        )
        rename = _locals(k, slot_names)
        lines = [BY_NAME[name].signature(m), "{", "    size_t k;"]
        lines += self._checks([("x", ns), ("u", ni)], [(target, width)])
        if timed:
            lines += [
                f"    if (t == NULL) return {M}EINVAL; /* the equations read time */",
                f"    if (!BGC_RT(finite_rows)(n, 1, t, 1)) return {M}ENAN;",
            ]
        else:
            lines.append("    (void)t;")
        lines += _parameters([k], "    ")
        lines += _hoisted(k, rename, "    ")
        lines += [
            "    for (k = 0; k < n; ++k) {",
            "        const ptrdiff_t row_x = (ptrdiff_t)k * x_stride;",
            "        (void)row_x;",
            *(
                ["        const ptrdiff_t row_u = (ptrdiff_t)k * u_stride;", "        (void)row_u;"]
                if ni
                else []
            ),
            f"        double *out = {target} + (ptrdiff_t)k * {target}_stride;",
        ]
        lines += _body(k, rename, "        ", [f"out[{j}]" for j in range(width)])
        lines += ["    }", f"    return {M}OK;", "}", ""]
        return lines

    def _signal(self, name: str) -> tuple[str, int]:
        if name.startswith("e_") and name[2:] in self.outputs:
            return "e", self.outputs.index(name[2:])
        if name in self.outputs:
            return "y", self.outputs.index(name)
        return "u", self.signal_inputs.index(name)

    def _estimator(self) -> Mapping[str, Any]:
        """The derivative estimator of the model's detection section."""
        return self.ir.info.detection.get("derivative") or {"method": "backward"}  # type: ignore[return-value]

    def _estimator_text(self) -> str:
        estimator = self._estimator()
        if estimator["method"] == "backward":
            return "backward"
        return f"savitzky-golay W={estimator['window']} d={estimator['degree']}"

    def _span(self, order: int) -> int:
        """Samples the estimate of an ``order``-th derivative reads (1 for the sample)."""
        return 1 if order == 0 else len(derivative_weights(order, dict(self._estimator())))

    def _slot_code(
        self, table: SlotTable, integral_names: Sequence[str]
    ) -> tuple[list[str], list[str]]:
        """Declarations of the slot values of one sample, and the slot names."""
        lines, names = [], []
        for j, (kind, name, order) in enumerate(table.sources):
            slot = f"v{table.kernel.name}_{j}"
            names.append(slot)
            if kind == "time":
                lines.append(f"const double {slot} = t_start + (double)k * dt;")
            elif kind == "step":
                lines.append(f"const double {slot} = dt;")
            elif kind == "integral":
                lines.append(f"const double {slot} = {integral_names[int(name)]};")
            else:
                array, column = self._signal(name)
                stride = f"{array}_stride"
                if order == 0:
                    lines.append(
                        f"const double {slot} = {array}[(ptrdiff_t)k * {stride} + {column}];"
                    )
                    continue
                weights = derivative_weights(order, dict(self._estimator()))
                terms = " + ".join(
                    f"{_double(w)} * {array}[((ptrdiff_t)k - {i}) * {stride} + {column}]"
                    for i, w in enumerate(weights)
                    if w != 0
                )
                power = "*".join(["dt"] * order)
                lines.append(
                    f"const double {slot} = k >= {len(weights) - 1} ? ({terms}) / ({power}) : NAN;"
                )
        return lines, names

    def _streams_newest(self) -> bool:
        """Whether the detector's step evaluates the EARRs (and the exact IEARR's nonlinear
        term) at the newest row of its history only: when they hold no integral (which
        needs every row from the first)."""
        earrs, exact = self.ir.earrs, self.ir.exact_window
        tables = [earrs.linear, earrs.exact] if earrs else []
        if exact is not None:
            tables.append(exact.psi_difference)
        return bool(tables) and bool(self.rows) and not any(t.integrands for t in tables)

    def _residual_function(
        self, name: str, tables: Sequence[SlotTable | None], width: int, newest: bool = False
    ) -> list[str]:
        """A residual function over n rows; ``newest``: a static ``<name>_newest`` with the
        same parameters that computes the last row only (the detector's step; its history
        rows give the derivative estimates)."""
        m, M = self.prefix, self.macro
        ny, nu = len(self.outputs), len(self.signal_inputs)
        arrays = [("y", ny), ("u", nu)]
        if name in ("earrs", "psi_difference"):
            arrays = [("e", ny), *arrays]
        function = _PSI_DIFFERENCE if name == "psi_difference" else BY_NAME[name]
        static = function is _PSI_DIFFERENCE or newest
        if newest:
            function = CFunction(
                f"{name}_newest", "int", function.parameters, "The newest row of " + name
            )
        signature = ("static " if static else "") + function.signature(m)
        lines = [signature, "{"]
        if any(t is not None for t in tables):
            lines += [
                "    size_t k;",
                "    uint64_t bad = 0; /* non-finite inputs, checked in the sample loop */",
            ]
        else:
            lines.append(_unused(function))
            lines += [f"    return {M}ENOTAVAIL;", "}", ""]
            return lines
        lines += self._checks(arrays, [("r", width)], finite=False)
        lines.append("    if (!(dt > 0.0) || !isfinite(t_start)) return " + f"{M}EINVAL;")
        if name == "earrs":
            lines.append(f"    if (exact != 0 && exact != 1) return {M}EINVAL;")
        self._loop_arrays = [(a, w) for a, w in arrays if w]
        start = "n - 1" if newest else "0"
        loops = [self._table_loop(table, width, start) for table in tables if table is not None]
        if len(loops) == 2:  # linear and exact form
            linear, exact = (["    " + line for line in loop] for loop in loops)
            loops = [["    if (exact == 0) {", *linear, "    } else {", *exact, "    }"]]
        lines += loops[0]
        lines += [f"    return bad ? {M}ENAN : {M}OK;", "}", ""]
        return lines

    def _table_loop(self, table: SlotTable, width: int, start: str = "0") -> list[str]:
        k = table.kernel
        lines = ["    {"]
        lines += _parameters([k, *(i.kernel for i in table.integrands)], "        ")
        integral_names = [f"acc_{k.name}_{i}" for i in range(len(table.integrands))]
        for i, integrand in enumerate(table.integrands):
            rename_i = _locals(integrand.kernel, self._slot_code(integrand, [])[1])
            lines += _hoisted(integrand.kernel, rename_i, "        ")
            lines += [f"        double {integral_names[i]} = 0.0, last_{k.name}_{i} = 0.0;"]
        slot_lines, slot_names = self._slot_code(table, integral_names)
        rename = _locals(k, slot_names)
        lines += _hoisted(k, rename, "        ")
        lines.append(f"        for (k = {start}; k < n; ++k) {{")
        for i, integrand in enumerate(table.integrands):
            inner_lines, inner_names = self._slot_code(integrand, [])
            rename_i = _locals(integrand.kernel, inner_names)
            value = f"f_{k.name}_{i}"
            lines.append("            {")
            lines += ["                " + line for line in inner_lines]
            lines += [f"                (void){name};" for name in inner_names]
            lines.append(f"                double {value};")
            lines += _body(integrand.kernel, rename_i, "                ", [value])
            lines += [
                f"                if (k > 0) {integral_names[i]} += "
                f"({value} + last_{k.name}_{i}) * (dt / 2);",
                f"                last_{k.name}_{i} = {value};",
                "            }",
            ]
        lines += ["            " + line for line in slot_lines]
        lines += [f"            (void){name};" for name in slot_names]
        for array, columns in self._loop_arrays:  # one pass: check this row of every input
            lines += [
                f"            bad |= BGC_RT(nonfinite)({array}[(ptrdiff_t)k * "
                f"{array}_stride + {j}]);"
                for j in range(columns)
            ]
        lines.append("            double *out = r + (ptrdiff_t)k * r_stride;")
        lines += _body(k, rename, "            ", [f"out[{j}]" for j in range(width)])
        lines += ["        }", "    }"]
        return lines

    def _window_weights(self, kernel: Kernel, target: str, rows: int) -> list[str]:
        """The loop that tabulates a kernel of (sigma, T) over the window's q = 0 .. window,
        row j of its outputs at ``target`` + j (window + 1)."""
        rename = _locals(kernel, ["sigma", "T"])
        return [
            *_hoisted(kernel, rename, "        "),
            "        for (q = 0; q <= window; ++q) {",
            "            const double sigma = (double)q * dt;",
            "            (void)sigma;",
            *_body(
                kernel,
                rename,
                "            ",
                [f"{target}[(size_t){j} * (window + 1) + q]" for j in range(rows)],
            ),
            "        }",
        ]

    def _boundary(self, kernel: Kernel, target: str, indent: str) -> list[str]:
        rename = _locals(kernel, ["T"])
        return [
            *_hoisted(kernel, rename, indent),
            *_body(kernel, rename, indent, [f"{target}[{j}]" for j in range(len(kernel.outputs))]),
        ]

    def _window_tables(
        self, boundary: Kernel, grids: Sequence[tuple[Kernel, str, int]]
    ) -> list[str]:
        """The block that fills ``bound`` and each grid (kernel, target, rows) at T."""
        return [
            "    {",
            "        const double T = (double)window * dt;",
            *_parameters([boundary, *(kernel for kernel, _, _ in grids)], "        "),
            *self._boundary(boundary, "bound", "        "),
            *(line for grid in grids for line in self._window_weights(*grid)),
            "    }",
        ]

    def _window_function(self) -> list[str]:
        M, ir = self.macro, self.ir
        ny, nr = len(self.outputs), len(self.rows)
        lines = self._define(
            "iearrs_window_work_size", [f"    return (size_t){nr * ny} * (window + 1);"]
        )
        if ir.window is None:
            return lines + self._unavailable("iearrs_window")
        weights, boundary = ir.window.weights, ir.window.boundary
        body = [
            "    size_t q;",
            f"    double bound[{nr * ny}];",
            *self._checks([("e", ny)], [("r", nr)]),
            f"    if (!(dt > 0.0) || window == 0) return {M}EINVAL;",
            f"    if (work == NULL || work_size < {self.prefix}iearrs_window_work_size(window)) "
            f"return {M}EWORK;",
            *self._window_tables(boundary, [(weights, "work", nr * ny)]),
            f"    BGC_RT(window_sums)(n, {nr}, {ny}, window, dt, work, bound, e, e_stride, NULL, "
            "NULL, r, r_stride);",
            f"    return {M}OK;",
        ]
        return lines + self._define("iearrs_window", body)

    def _exact_window_function(self) -> list[str]:
        m, M, ir = self.prefix, self.macro, self.ir
        ny, nr = len(self.outputs), len(self.rows)
        lines = self._define(
            "iearrs_window_exact_work_size",
            [f"    return (size_t){nr * ny + nr} * (window + 1) + n * {max(nr, 1)};"],
        )
        if ir.exact_window is None:
            return lines + self._unavailable("iearrs_window_exact")
        exact = ir.exact_window
        weights, boundary, kernels = exact.weights, exact.boundary, exact.kernels
        body = [
            "    size_t q;",
            f"    double bound[{nr * ny}];",
            "    double *grid = work, *kgrid, *difference;",
            "    int status;",
            "    if (params == NULL || n == 0 || !(dt > 0.0) || window == 0)",
            f"        return {M}EINVAL;",
            f"    if (work == NULL || work_size < {m}iearrs_window_exact_work_size(window, n))"
            f" return {M}EWORK;",
            f"    kgrid = work + (size_t){nr * ny} * (window + 1);",
            f"    difference = kgrid + (size_t){nr} * (window + 1);",
            f"    status = {m}psi_difference(params, n, t_start, dt, e, e_stride, y, "
            f"y_stride, u, u_stride, difference, {max(nr, 1)});",
            f"    if (status != {M}OK) return status;",
            f"    if (r == NULL || r_stride < {nr}) return {M}EINVAL;",
            *self._window_tables(boundary, [(weights, "grid", nr * ny), (kernels, "kgrid", nr)]),
            f"    BGC_RT(window_sums)(n, {nr}, {ny}, window, dt, grid, bound, e, e_stride, kgrid, "
            "difference, r, r_stride);",
            f"    return {M}OK;",
        ]
        return lines + self._define("iearrs_window_exact", body)

    def _absolute_function(self) -> list[str]:
        M, ir = self.macro, self.ir
        ny, nr = len(self.outputs), len(self.rows)
        if ir.absolute is None or not ir.absolute.terms:
            return self._unavailable("iearrs_absolute")
        terms, coefficients = ir.absolute.terms, ir.absolute.coefficients
        levels, count = max(t[2] for t in terms) + 1, len(terms)
        rename = _locals(coefficients, [])
        columns = zip(*terms, strict=True)
        body = [
            "    /* term a: out[row[a]] += coefficient[a] * (the integrations[a]-fold integral "
            "of t^power[a] e[output[a]]) */",
            *(
                f"    static const size_t {label}[{count}] = {{ {', '.join(map(str, column))} }};"
                for label, column in zip(
                    ("row", "output", "integrations", "power"), columns, strict=True
                )
            ),
            f"    double coefficient[{count}], value[{count * levels}], last[{count * levels}];",
            *self._checks([("e", ny)], [("r", nr)]),
            f"    if (!(dt > 0.0)) return {M}EINVAL;",
            *_parameters([coefficients], "    "),
            *_hoisted(coefficients, rename, "    "),
            *_body(coefficients, rename, "    ", [f"coefficient[{j}]" for j in range(count)]),
            f"    BGC_RT(absolute_sums)(n, {nr}, {count}, {levels}, row, output, integrations, "
            "power, coefficient, dt, e, e_stride, r, r_stride, value, last);",
            f"    return {M}OK;",
        ]
        return self._define("iearrs_absolute", body)

    # --- streamed ARR family ---------------------------------------------------------------

    def _arr_tables(self) -> list[SlotTable]:
        """The tables the streamed ARR family evaluates: the ARRs, and their adaptive
        thresholds when the model has them."""
        ir = self.ir
        thresholds = [ir.arr_thresholds.table] if ir.arr_thresholds else []
        return [ir.arrs, *thresholds] if ir.arrs is not None else []

    def _streams_arrs(self) -> bool:
        """Whether the ARR family streams: ARRs (and thresholds) without an integral."""
        tables = self._arr_tables()
        return bool(tables) and bool(self.arr_rows) and not any(t.integrands for t in tables)

    def _arr_depth(self) -> int:
        if not self._streams_arrs():
            return 1
        tables = self._arr_tables()
        return max([self._span(o) for t in tables for _, _, o in t.sources] + [2])

    def _arr_detector_struct(self) -> list[str]:
        m, M = self.prefix, self.macro
        p, ms = len(self.outputs), len(self.signal_inputs)
        return [
            f"/* Streamed ARR family: depth of its derivative estimates ({M}ARR_DEPTH samples). */",
            f"#define {M}ARR_DEPTH {self._arr_depth()}",
            "",
            f"typedef struct {m}arr_detector {{",
            f"    {m}params params;",
            "    double dt;",
            "    size_t k, samples, t0;",
            "    size_t slot; /* (k - t0) % samples from sample t0 on: the J_L window's row */",
            f"    double sum[{max(len(self.arr_rows), 1)}];",
            f"    size_t nans[{max(len(self.arr_rows), 1)}]; /* NaN squares in the J_L window */",
            "    double *squares; /* caller-owned: samples x N_ARRS doubles */",
            f"    double y[{M}ARR_DEPTH][{max(p, 1)}], u[{M}ARR_DEPTH][{max(ms, 1)}];",
            f"}} {m}arr_detector;",
            "",
        ]

    def _run_head(self) -> list[str]:
        """The first lines of a block function (``detector_run``, ``arr_detector_run``): its
        counters and the checks of det, n, y and u."""
        M, p, mi = self.macro, len(self.outputs), len(self.inputs)
        return [
            "    size_t k;",
            "    int status;",
            f"    if (det == NULL || n == 0 || y == NULL || y_stride < {p}) return {M}EINVAL;",
            *(
                [f"    if (u == NULL || u_stride < {mi}) return {M}EINVAL;"]
                if mi
                else ["    (void)u_stride;"]
            ),
        ]

    def _arr_detector_source(self) -> list[str]:
        m, M = self.prefix, self.macro
        p, mi, ms, na = (
            len(self.outputs),
            len(self.inputs),
            len(self.signal_inputs),
            len(self.arr_rows),
        )
        lines = [
            *self._define("arr_detector_size", [f"    return sizeof({m}arr_detector);"]),
            *self._define("arr_detector_work_size", [f"    return samples * {max(na, 1)};"]),
        ]
        invalid = (
            "    if (det == NULL || params == NULL || !(dt > 0.0) || samples == 0) "
            f"return {M}EINVAL;"
        )
        if not self._streams_arrs():
            return [
                *lines,
                *self._unavailable("arr_detector_init", invalid),
                *self._unavailable("arr_detector_step"),
                *self._unavailable("arr_detector_run"),
            ]
        adaptive = self.ir.arr_thresholds is not None
        history = (
            f"&det->y[depth - rows][0], {p}, {'&det->u[depth - rows][0]' if ms else 'NULL'}, "
            f"{max(ms, 1)}"
        )
        init = [
            "    size_t i;",
            invalid,
            f"    if (keep == NULL || keep_size < {m}arr_detector_work_size(samples)) "
            f"return {M}EWORK;",
            "    det->params = *params;",
            "    det->dt = dt;",
            "    det->k = 0; det->samples = samples; det->t0 = t0; det->slot = 0;",
            "    det->squares = keep;",
            f"    for (i = 0; i < samples * {na}; ++i) keep[i] = 0.0;",
            f"    for (i = 0; i < {na}; ++i) {{ det->sum[i] = 0.0; det->nans[i] = 0; }}",
            "    memset(det->y, 0, sizeof det->y);",
            "    memset(det->u, 0, sizeof det->u);",
            f"    return {M}OK;",
        ]
        if adaptive:
            bounds = [
                f"    status = {m}arr_thresholds_newest(&det->params, rows, t_first, det->dt, "
                f"{history}, &th[0][0], {2 * na});",
                f"    if (status != {M}OK) return status;",
                f"    for (j = 0; bound != NULL && j < {na}; ++j) {{",
                f"        bound[j] = th[rows - 1][j] + th[rows - 1][{na} + j];",
                "        if (adaptive_alarm != NULL) adaptive_alarm[j] = fabs(r[j]) > bound[j];",
                "    }",
            ]
        else:
            bounds = [
                f"    for (j = 0; j < {na}; ++j) {{",
                "        if (bound != NULL) bound[j] = NAN;",
                "        if (adaptive_alarm != NULL) adaptive_alarm[j] = 0;",
                "    }",
            ]
        th = f", th[{M}ARR_DEPTH][{2 * na}]" if adaptive else ""
        step = [
            f"    const size_t depth = {M}ARR_DEPTH;",
            "    size_t i, j, rows;",
            "    double t_first;",
            f"    double out[{M}ARR_DEPTH][{na}]{th};",
            "    int status;",
            f"    if (det == NULL || y == NULL || r == NULL || J == NULL) return {M}EINVAL;",
            *([f"    if (u == NULL) return {M}EINVAL;"] if mi else ["    (void)u;"]),
            f"    for (j = 0; j < {p}; ++j) if (!isfinite(y[j])) return {M}ENAN;",
            *(
                [f"    for (j = 0; j < {mi}; ++j) if (!isfinite(u[j])) return {M}ENAN;"]
                if mi
                else []
            ),
            "    for (i = 0; i + 1 < depth; ++i) {",
            f"        for (j = 0; j < {p}; ++j) det->y[i][j] = det->y[i + 1][j];",
            *(
                [f"        for (j = 0; j < {ms}; ++j) det->u[i][j] = det->u[i + 1][j];"]
                if ms
                else []
            ),
            "    }",
            f"    for (j = 0; j < {p}; ++j) det->y[depth - 1][j] = y[j];",
            *([f"    for (j = 0; j < {ms}; ++j) det->u[depth - 1][j] = u[j];"] if ms else []),
            "    rows = det->k + 1 < depth ? det->k + 1 : depth;",
            "    t_first = (double)(det->k + 1 - rows) * det->dt; /* time of the oldest row */",
            f"    status = {m}arrs_newest(&det->params, rows, t_first, det->dt, {history}, "
            f"&out[0][0], {na});",
            f"    if (status != {M}OK) return status;",
            f"    for (j = 0; j < {na}; ++j) r[j] = out[rows - 1][j];",
            *bounds,
            f"    BGC_RT(jl_step)({na}, det->k, det->t0, det->samples, det->slot, det->dt, r, "
            "det->squares, det->sum, det->nans, J, thresholds, alarm);",
            "    if (det->k >= det->t0) det->slot = det->slot + 1 == det->samples ? 0 : "
            "det->slot + 1;",
            "    det->k += 1;",
            f"    return {M}OK;",
        ]

        run = [
            *self._run_head(),
            f"    if (r == NULL || r_stride < {na} || J == NULL || J_stride < {na}) "
            f"return {M}EINVAL;",
            f"    if (thresholds != NULL && (alarm == NULL || alarm_stride < {na})) "
            f"return {M}EINVAL;",
            f"    if ((bound != NULL && bound_stride < {na}) || (adaptive_alarm != NULL && "
            f"adaptive_stride < {na})) return {M}EINVAL;",
            "    for (k = 0; k < n; ++k) {",
            f"        status = {m}arr_detector_step(det, y + (ptrdiff_t)k * y_stride, "
            f"{'u + (ptrdiff_t)k * u_stride' if mi else 'NULL'}, r + (ptrdiff_t)k * r_stride, "
            "J + (ptrdiff_t)k * J_stride, thresholds,",
            "            thresholds == NULL ? NULL : alarm + (ptrdiff_t)k * alarm_stride,",
            f"            {_strided('bound')}, {_strided('adaptive_alarm', 'adaptive_stride')});",
            f"        if (status != {M}OK) return status;",
            "    }",
            f"    return {M}OK;",
        ]
        return [
            *lines,
            *self._define("arr_detector_init", init),
            *self._define("arr_detector_step", step),
            *self._define("arr_detector_run", run),
        ]

    # --- streaming detector ---------------------------------------------------------------

    def _depth(self) -> int:
        earrs, exact = self.ir.earrs, self.ir.exact_window
        table = earrs.linear if earrs else None
        tables = (
            table,
            earrs.exact if earrs else None,
            exact.psi_difference if exact and exact.poly is not None else None,
        )
        spans = [self._span(o) for t in tables if t is not None for _, _, o in t.sources]
        return max([*spans, 2]) if table is not None else 1

    def _window_columns(self) -> int:
        """Columns of the streaming IEARR window: e, then (exact form) one nonlinear term
        per row."""
        p, nr = len(self.outputs), len(self.rows)
        return p + nr if self._exact_poly() is not None else p

    def _window_order(self) -> int:
        """The degree in sigma that the streaming IEARR carries (both forms)."""
        window, exact = self.ir.window, self.ir.exact_window
        return max(window.degree if window else 0, exact.degree if exact else 0)

    def _exact_poly(self) -> Kernel | None:
        return self.ir.exact_window.poly if self.ir.exact_window else None

    def _detector_struct(self) -> list[str]:
        m, M = self.prefix, self.macro
        n, p, mi = len(self.states), len(self.outputs), len(self.inputs)
        ms, nr = len(self.signal_inputs), len(self.rows)
        width, order = self._window_columns(), self._window_order()
        one = lambda k: max(k, 1)  # noqa: E731 - C arrays may not have size 0
        return [
            f"/* Streaming detector: depth of the derivative estimator ({M}DEPTH samples). */",
            f"#define {M}DEPTH {self._depth()}",
            "",
            f"typedef struct {m}detector {{",
            f"    {m}params params;",
            "    double dt;",
            f"    double Phi[{one(n * n)}], Gamma[{one(n * n)}], Gamma1[{one(n * n)}], "
            f"L[{one(n * p)}];",
            f"    double Gdiff[{one(n * n)}], G1A[{one(n * n)}], G1L[{one(n * p)}]; /* Gamma - "
            "Gamma1, -Gamma1 A, Gamma1 L */",
            f"    double w[{one(n)}], yd_last[{one(p)}], u_last[{one(mi)}]; /* the observer's "
            "forcing at the last sample, its y - D u and u */",
            f"    double A[{one(n * n)}], C[{one(p * n)}], D[{one(p * mi)}];",
            f"    double x_hat[{one(n)}];",
            f"    double e[{M}DEPTH][{one(p)}], y[{M}DEPTH][{one(p)}], u[{M}DEPTH][{one(ms)}];",
            f"    double sum[{one(nr)}];",
            f"    size_t nans[{one(nr)}]; /* NaN squares in the J_L window */",
            "    double *squares; /* caller-owned: samples x N_ROWS doubles */",
            f"    double iearr_sum[{one(nr)}]; /* J_L of the IEARRs: the same over theirs */",
            f"    size_t iearr_nans[{one(nr)}];",
            "    double *iearr_squares; /* caller-owned: samples x N_ROWS (with a window) */",
            f"    double wc[{one(nr * width * (order + 1))}], wb[{one(nr * p)}]; /* IEARR "
            "weights (powers of q) over the window columns, boundary */",
            f"    double moments[{one((order + 1) * width)}], binom[{(order + 1) ** 2}];",
            f"    size_t ring_nans[{one(width)}]; /* NaN samples per column */",
            "    double *ring; /* caller-owned: (window + 1) rows of the window columns: e, "
            "then (exact form) Psi(y) - Psi(y - e) per row */",
            "    size_t window;",
            "    size_t k, samples, t0;",
            "    size_t slot; /* (k - t0) % samples from sample t0 on: the J_L windows' row */",
            "    int exact;",
            "    size_t outside; /* samples whose estimate (or measured outputs) left the "
            "operating region */",
            "    int last_outside; /* whether the last sample did */",
            f"}} {m}detector;",
            "",
        ]

    def _region_source(self) -> list[str]:
        """The region's rows G x >= h, their tolerances and the rows the outputs decide."""
        if self.region is None:
            return []
        m, n, p = self.prefix, len(self.states), len(self.outputs)
        G, h, measured = self.region["G"], self.region["h"], self.region["measured"]
        tol = [1e-9 * (abs(b) + sum(map(abs, g)) + 1e-300) for g, b in zip(G, h, strict=True)]
        return [
            "/* The operating region: rows G x >= h (the declared box, then the constraints: "
            + "; ".join(self.region["rows"]).replace("*/", "* /")
            + "), and the rows the outputs decide: w . (y - D u) >= h of that row. */",
            f"static const double {m}region_G[{len(h) * n}] = "
            f"{{ {_doubles(v for g in G for v in g)} }};",
            f"static const double {m}region_h[{len(h)}] = {{ {_doubles(h)} }};",
            f"static const double {m}region_tol[{len(h)}] = {{ {_doubles(tol)} }};",
            f"static const size_t {m}measured_row[{max(len(measured), 1)}] = "
            f"{{ {', '.join(str(k) for k, _ in measured) or '0'} }};",
            f"static const double {m}measured_w[{max(len(measured) * p, 1)}] = "
            f"{{ {_doubles(v for _, w in measured for v in w) or '0.0'} }};",
            f"static const BGC_RT(region) {m}region = {{ {len(h)}, {len(measured)}, "
            f"{m}region_G, {m}region_h, {m}region_tol, {m}measured_w, {m}measured_row }};",
            "",
        ]

    def _window_init(self) -> list[str]:
        """Fill wc (weights in powers of q over the window columns) and wb (boundary) for
        the linear or (det->exact) the exact form; the runtime scales them and tabulates
        the binomials."""
        window, exact = self.ir.window, self.ir.exact_window
        if window is None:
            return ["    (void)window;"]
        p, nr, D = len(self.outputs), len(self.rows), self._window_order()
        width = self._window_columns()
        forms = [(window.poly, window.boundary, p, window.degree)]
        if exact is not None and exact.poly is not None:
            forms.append((exact.poly, exact.boundary, width, exact.degree))
        lines = [
            "    if (window > 0) {",
            "        const double T = (double)window * dt;",
            f"        for (i = 0; i < {nr * width * (D + 1)}; ++i) det->wc[i] = 0.0;",
        ]
        for index, (poly, boundary, columns, degree) in enumerate(forms):
            rename_p = _locals(poly, ["T"])
            if len(forms) == 1:
                lines.append("        {")
            else:
                lines.append("        if (!det->exact) {" if index == 0 else "        } else {")
            lines += [
                f"            double c[{nr * columns * (degree + 1)}];",
                *_parameters([poly, boundary], "            "),
                *_hoisted(poly, rename_p, "            "),
                *_body(
                    poly,
                    rename_p,
                    "            ",
                    [f"c[{j}]" for j in range(nr * columns * (degree + 1))],
                ),
                *self._boundary(boundary, "det->wb", "            "),
                f"            for (i = 0; i < {nr}; ++i)",
                f"                for (j = 0; j < {columns}; ++j)",
                f"                    for (q = 0; q <= {degree}; ++q)",
                f"                        det->wc[(i * {width} + j) * {D + 1} + q] = "
                f"c[(i * {columns} + j) * {degree + 1} + q];",
            ]
        return [
            *lines,
            "        }",
            f"        BGC_RT(window_init)({nr}, {width}, {D}, window, dt, det->wc, det->binom, "
            "det->moments, det->ring_nans, det->ring);",
            "    }",
        ]

    def _detector_source(self) -> list[str]:
        m, M, n, nr = self.prefix, self.macro, len(self.states), len(self.rows)
        width = max(self._window_columns(), 1)
        lines = [
            *self._region_source(),
            *self._define("detector_init_work_size", [f"    return (size_t){81 * n * n};"]),
            *self._define("detector_size", [f"    return sizeof({m}detector);"]),
            *self._define("detector_outside", ["    return det == NULL ? 0 : det->outside;"]),
            *self._define(
                "detector_work_size",
                [
                    f"    return samples * {max(nr, 1)} + (window > 0 ? (window + 1) * {width} + "
                    f"samples * {max(nr, 1)} : 0);"
                ],
            ),
        ]
        invalid = (
            "    if (det == NULL || params == NULL || L == NULL || !(dt > 0.0) || samples == 0)"
            f" return {M}EINVAL;"
        )
        if nr == 0:  # no EARRs: no streaming detector
            return [
                *lines,
                *self._unavailable("detector_init", invalid),
                *self._unavailable("detector_step"),
                *self._unavailable("detector_run"),
            ]
        return [
            *lines,
            *self._define("detector_init", self._init_body(invalid)),
            *self._define("detector_step", self._step_body()),
            *self._define("detector_run", self._run_body()),
        ]

    def _run_body(self) -> list[str]:
        """n calls of detector_step on the rows of strided arrays."""
        m, M = self.prefix, self.macro
        p, mi, nr = len(self.outputs), len(self.inputs), len(self.rows)

        return [
            *self._run_head(),
            f"    if (e == NULL || e_stride < {p}) return {M}EINVAL;",
            f"    if (r == NULL || r_stride < {nr} || J == NULL || J_stride < {nr}) "
            f"return {M}EINVAL;",
            f"    if ((iearr != NULL && iearr_stride < {nr}) || "
            f"(J_iearr != NULL && J_iearr_stride < {nr})) return {M}EINVAL;",
            f"    if (thresholds != NULL && (alarm == NULL || alarm_stride < {nr})) "
            f"return {M}EINVAL;",
            "    if (iearr_thresholds != NULL && (iearr_alarm == NULL || "
            f"iearr_alarm_stride < {nr})) return {M}EINVAL;",
            "    for (k = 0; k < n; ++k) {",
            f"        status = {m}detector_step(det, y + (ptrdiff_t)k * y_stride, "
            f"{'u + (ptrdiff_t)k * u_stride' if mi else 'u'}, e + (ptrdiff_t)k * e_stride, "
            "r + (ptrdiff_t)k * r_stride, J + (ptrdiff_t)k * J_stride,",
            f"            {_strided('iearr')}, thresholds,",
            "            thresholds == NULL ? NULL : alarm + (ptrdiff_t)k * alarm_stride,",
            f"            {_strided('J_iearr')}, iearr_thresholds,",
            "            iearr_thresholds == NULL ? NULL : iearr_alarm + (ptrdiff_t)k * "
            "iearr_alarm_stride);",
            f"        if (status != {M}OK) return status;",
            "        if (outside != NULL) outside[k] = det->last_outside;",
            "    }",
            f"    return {M}OK;",
        ]

    def _init_body(self, invalid: str) -> list[str]:
        m, M, ir = self.prefix, self.macro, self.ir
        n, p, mi, nr = len(self.states), len(self.outputs), len(self.inputs), len(self.rows)
        width = max(self._window_columns(), 1)
        plant = ir.plant
        rename = {
            sym: f"params->p_{sym.name}" for e in plant.linear_entries for sym in e.free_symbols
        }
        columns = {"A": n, "C": n, "D": mi}
        certificate = (
            f"{m}lyapunov_values, {m}lyapunov_beta" if self.lyapunov is not None else "NULL, 0.0"
        )
        refuse = []
        if ir.window is None:
            refuse = [f"    if (window > 0) return {M}ENOTAVAIL;"]
        elif self._exact_poly() is None:
            refuse = [f"    if (window > 0 && exact) return {M}ENOTAVAIL; /* not streamable */"]
        return [
            "    size_t i, j, q;",
            invalid,
            f"    if (exact != 0 && exact != 1) return {M}EINVAL;",
            f"    if (keep == NULL || keep_size < {m}detector_work_size(samples, window)) "
            f"return {M}EWORK;",
            *refuse,
            f"    if (init_work == NULL || init_work_size < {m}detector_init_work_size()) "
            f"return {M}EWORK;",
            "    det->params = *params;",
            "    det->dt = dt; det->samples = samples; det->t0 = t0; det->exact = exact;",
            "    det->k = 0; det->slot = 0; det->squares = keep; det->window = window;",
            f"    det->ring = window > 0 ? keep + samples * {nr} : NULL;",
            f"    det->iearr_squares = window > 0 ? keep + samples * {nr} + (window + 1) * "
            f"{width} : NULL;",
            *self._window_init(),
            f"    for (i = 0; i < samples * {nr}; ++i) keep[i] = 0.0;",
            f"    for (i = 0; window > 0 && i < samples * {nr}; ++i) det->iearr_squares[i] = 0.0;",
            f"    for (i = 0; i < {nr}; ++i) {{",
            "        det->sum[i] = 0.0; det->nans[i] = 0;",
            "        det->iearr_sum[i] = 0.0; det->iearr_nans[i] = 0;",
            "    }",
            "    memset(det->A, 0, sizeof det->A);",
            "    memset(det->C, 0, sizeof det->C);",
            "    memset(det->D, 0, sizeof det->D);",
            *(
                f"    det->{label}[{i * columns[label] + j}] = {_print(value, rename)};"
                for (label, i, j), value in zip(
                    plant.linear_index, plant.linear_entries, strict=True
                )
            ),
            f"    for (i = 0; i < {n * p}; ++i) det->L[i] = L[i];",
            f"    for (i = 0; i < {n}; ++i) det->x_hat[i] = x_hat0 ? x_hat0[i] : 0.0;",
            "    det->outside = 0;",
            "    det->last_outside = 0;",
            f"    if (!BGC_RT(discretise)({n}, {p}, det->A, det->C, det->L, dt, det->Phi, "
            f"det->Gamma, det->Gamma1, init_work)) return {M}EINVAL;",
            f"    for (i = 0; i < {n}; ++i) {{ /* Gamma - Gamma1, -Gamma1 A, Gamma1 L */",
            f"        for (j = 0; j < {n}; ++j) {{",
            "            double s = 0.0;",
            f"            det->Gdiff[i * {n} + j] = det->Gamma[i * {n} + j] - "
            f"det->Gamma1[i * {n} + j];",
            f"            for (q = 0; q < {n}; ++q) s -= det->Gamma1[i * {n} + q] * "
            f"det->A[q * {n} + j];",
            f"            det->G1A[i * {n} + j] = s;",
            "        }",
            f"        for (j = 0; j < {p}; ++j) {{",
            "            double s = 0.0;",
            f"            for (q = 0; q < {n}; ++q) s += det->Gamma1[i * {n} + q] * "
            f"det->L[q * {p} + j];",
            f"            det->G1L[i * {p} + j] = s;",
            "        }",
            "    }",
            f"    if (!BGC_RT(sampled_stable)({n}, {p}, det->A, det->C, det->L, det->Phi, "
            f"det->Gamma, {certificate}, dt, init_work)) return {M}EUNSTABLE;",
            "    (void)j; (void)q;",
            f"    return {M}OK;",
        ]

    def _advance(self) -> list[str]:
        """detector_step's first part: x_hat advanced from the last sample to this one (the
        Python Detector's `_observer_setup` describes the update), u over the period held
        (zoh) or linear (foh) as the model's detection.input_hold says."""
        m, M = self.prefix, self.macro
        n, p, mi = len(self.states), len(self.outputs), len(self.inputs)
        hold = self.ir.info.detection.get("input_hold", "foh")
        held = "det->u_last" if hold == "zoh" and mi else "u"
        lines = [
            f"    if (det->k > 0) {{ /* the period from the last sample to this one ({hold}) */",
            f"        double xp[{n}], f1[{n}], ydr[{p}], dy[{p}], next[{n}];",
            "        const double now = (double)det->k * det->dt;",
            f"        BGC_RT(measured)({p}, {mi}, det->D, y, {held}, ydr);",
        ]
        if not self.ir.plant.phi_reads_state:  # the forcing is f(0, u, t) + L yd: no predictor
            lines += [
                f"        for (j = 0; j < {n}; ++j) xp[j] = 0.0;",
                "        (void)dy;",
            ]
        else:
            lines += [
                f"        BGC_RT(observer_predict)({n}, {p}, det->Phi, det->Gamma, det->G1L, "
                "det->x_hat, det->w, det->yd_last, ydr, dy, xp);",
            ]
        if self.region is not None and self.ir.plant.phi_reads_state:
            lines += [
                "        {",
                "            int outside;",
                f"            double pxp[{n}], work[{n * n + 3 * n}];",
                f"            size_t active[{n}];",
                f"            if (BGC_RT(region_step)({n}, {p}, &{m}region, xp, ydr, pxp, "
                f"&outside, active, work) != 0) return {M}EINVAL;",
                f"            for (j = 0; j < {n}; ++j) xp[j] = pxp[j];",
                "        }",
            ]
        return [
            *lines,
            f"        status = {m}state_derivative(&det->params, 1, xp, {n}, {held}, "
            f"{max(mi, 1)}, &now, f1, {n});",
            f"        if (status != {M}OK) return status;",
            f"        BGC_RT(observer_correct)({n}, {p}, det->Phi, det->Gdiff, det->Gamma1, "
            "det->G1A, det->G1L, det->w, f1, xp, ydr, det->x_hat, next);",
            "    }",
        ]

    def _step_body(self) -> list[str]:
        m, M, ir = self.prefix, self.macro, self.ir
        n, p, mi = len(self.states), len(self.outputs), len(self.inputs)
        ms, nr = len(self.signal_inputs), len(self.rows)
        width, D = self._window_columns(), self._window_order()
        newest = "_newest" if self._streams_newest() else ""
        earrs, psi = f"earrs{newest}", f"psi_difference{newest}"
        history = (
            f"&det->e[depth - rows][0], {p}, &det->y[depth - rows][0], {p}, "
            f"{'&det->u[depth - rows][0]' if ms else 'NULL'}, {max(ms, 1)}"
        )
        lines = [
            f"    const size_t depth = {M}DEPTH;",
            "    size_t j, rows;",
            "    double t_first;",
            f"    double f[{n}], px[{n}], yd[{p}], out[{M}DEPTH][{nr}];",
            "    int status;",
            "    if (det == NULL || y == NULL || e == NULL || r == NULL || J == NULL) "
            f"return {M}EINVAL;",
            *([f"    if (u == NULL) return {M}EINVAL;"] if mi else []),
            f"    for (j = 0; j < {p}; ++j) if (!isfinite(y[j])) return {M}ENAN;",
            *(
                [f"    for (j = 0; j < {mi}; ++j) if (!isfinite(u[j])) return {M}ENAN;"]
                if mi
                else []
            ),
            *self._advance(),
            f"    BGC_RT(output_error)({n}, {p}, {mi}, det->C, det->D, det->x_hat, y, u, e);",
            f"    BGC_RT(history_push)(depth, {p}, {ms}, &det->e[0][0], &det->y[0][0], "
            "&det->u[0][0], e, y, u);",
            "    rows = det->k + 1 < depth ? det->k + 1 : depth;",
            "    t_first = (double)(det->k + 1 - rows) * det->dt; /* time of the oldest row */",
            f"    status = {m}{earrs}(&det->params, rows, t_first, det->dt, det->exact, {history}, "
            f"&out[0][0], {nr});",
            f"    if (status != {M}OK) return status;",
            f"    for (j = 0; j < {nr}; ++j) r[j] = out[rows - 1][j];",
            f"    BGC_RT(jl_step)({nr}, det->k, det->t0, det->samples, det->slot, det->dt, r, "
            "det->squares, det->sum, det->nans, J, thresholds, alarm);",
        ]
        window, exact = ir.window, ir.exact_window
        no_window = [
            f"        for (j = 0; j < {nr}; ++j) {{",
            "            if (iearr != NULL) iearr[j] = NAN;",
            "            if (J_iearr != NULL) J_iearr[j] = NAN;",
            "            if (iearr_thresholds != NULL && iearr_alarm != NULL) iearr_alarm[j] = 0;",
            "        }",
        ]
        if window is None:
            lines += ["    {", *no_window, "    }"]
        else:
            moments = (
                "det->window, det->k, det->dt, z, e, det->ring, det->ring_nans, det->moments, "
                "det->binom, det->wc, det->wb, ie, scratch);"
            )
            step = f"BGC_RT(window_step)({nr}, {p}, {width}, {D}, "
            linear = f"{step}{p}, {window.degree}, {moments}"
            exact_step = f"{step}{width}, {exact.degree if exact else 0}, {moments}"
            lines += [
                "    if (det->window == 0) {",
                *no_window,
                "    } else {",
                f"        double z[{width}], scratch[{(2 * D + 3) * width}], ie[{nr}], je[{nr}];",
                f"        for (j = 0; j < {width}; ++j) z[j] = j < {p} ? e[j] : 0.0;",
            ]
            if width > p:
                lines += [
                    "        if (det->exact) { /* the nonlinear terms of this sample */",
                    f"            double psi[{M}DEPTH][{nr}];",
                    f"            status = {m}{psi}(&det->params, rows, t_first, det->dt, "
                    f"{history}, &psi[0][0], {nr});",
                    f"            if (status != {M}OK) return status;",
                    f"            for (j = 0; j < {nr}; ++j) z[{p} + j] = psi[rows - 1][j];",
                    f"            {exact_step}",
                    f"        }} else {linear}",
                ]
            else:
                lines.append(f"        {linear}")
            lines += [
                "        /* J_L of the IEARRs and their alarms */",
                f"        BGC_RT(jl_step)({nr}, det->k, det->t0, det->samples, det->slot, det->dt, "
                "ie, det->iearr_squares, det->iearr_sum, det->iearr_nans, je, iearr_thresholds, "
                "iearr_alarm);",
                f"        for (j = 0; j < {nr}; ++j) {{",
                "            if (iearr != NULL) iearr[j] = ie[j];",
                "            if (J_iearr != NULL) J_iearr[j] = je[j];",
                "        }",
                "    }",
            ]
        lines.append(f"    BGC_RT(measured)({p}, {mi}, det->D, y, u, yd);")
        lines.append("    /* the observer's forcing at this sample, for the next period */")
        if self.region is None:
            lines.append(f"    for (j = 0; j < {n}; ++j) px[j] = det->x_hat[j];")
        else:
            lines += [
                "    {",
                "        int outside;",
                f"        double work[{n * n + 3 * n}];",
                f"        size_t active[{n}];",
                f"        if (BGC_RT(region_step)({n}, {p}, &{m}region, det->x_hat, yd, px, "
                f"&outside, active, work) != 0) return {M}EINVAL;",
                "        det->last_outside = outside;",
                "        det->outside += (size_t)outside;",
                "    }",
            ]
        if not self.ir.plant.phi_reads_state:  # the forcing does not read the estimate
            lines.append(f"    for (j = 0; j < {n}; ++j) px[j] = 0.0;")
        return [
            *lines,
            "    {",
            "        const double now = (double)det->k * det->dt;",
            f"        status = {m}state_derivative(&det->params, 1, px, {n}, u, {max(mi, 1)}, "
            f"&now, f, {n});",
            "    }",
            f"    if (status != {M}OK) return status;",
            f"    BGC_RT(observer_forcing)({n}, {p}, det->A, det->L, f, px, yd, det->w);",
            f"    for (j = 0; j < {p}; ++j) det->yd_last[j] = yd[j];",
            *([f"    for (j = 0; j < {mi}; ++j) det->u_last[j] = u[j];"] if mi else []),
            "    if (det->k >= det->t0) det->slot = det->slot + 1 == det->samples ? 0 : "
            "det->slot + 1;",
            "    det->k += 1;",
            f"    return {M}OK;",
        ]


def c_files(ir: ResidualKernels) -> dict[str, str]:
    """``{<name>_residuals.h: ..., <name>_residuals.c: ...}``, with the certified observer
    gain of ``ir`` (rows of L) and its certificate (P, beta) when it has one."""
    module = CModule(ir)
    return {
        f"{module.name}_residuals.h": module.header(),
        f"{module.name}_residuals.c": module.source(),
    }
