"""The generated ``<name>_residuals.py``: a standalone numpy module of the compiled model.

:func:`python_module` prints the IR (:mod:`bgc.codegen.ir`): the model's constants and
``FEATURES`` (what the module offers), the runtime :mod:`bgc.codegen.runtime` copied verbatim
(argument checks, the public functions, the streaming Detector), then the model's kernels and
slot tables (:mod:`bgc.codegen.printing`). The module needs numpy only. The same model gives
the same bytes.

The generated functions are documented in ``docs/generated-code.md``.
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy
from sympy.printing.numpy import NumPyPrinter

import bgc

from .ir import RUNTIMES, ResidualKernels, SlotTable
from .kernels import Kernel
from .printing import ExpressionPrinter
from .text import with_units

#: The Python runtime, pasted verbatim into every module.
RUNTIME = RUNTIMES[0]


class _Printer(NumPyPrinter):
    """NumPy printer with numbers written as exact Python literals."""

    def _print_Rational(self, expr: sympy.Rational) -> str:
        return f"({expr.p}/{expr.q})"


def _names(k: Kernel) -> dict[sympy.Symbol, str]:
    rename = {s: f"s{j}" for j, s in enumerate(k.slots)}
    rename.update({p: f"p_{p.name}" for p in k.parameters})
    return rename


#: The expression printer (the NumPy printer above only for what it does not print itself).
_PRINT = ExpressionPrinter(
    "python", _Printer({"fully_qualified_modules": True, "allow_unknown_functions": False}).doprint
)


def _kernel_source(k: Kernel) -> list[str]:
    rename = _names(k)
    lines = [
        f"def _{k.name}(S, P):",
        f'    """Kernel {k.name}: S is an (n, slots) array or a list of slot columns; P maps',
        '    parameter names."""',
        "    if isinstance(S, numpy.ndarray):",
        "        n, S = S.shape[0], S.T",
        "    else:",
        "        n = len(S[0]) if len(S) else 1",
    ]
    lines += _parameter_lines(k, rename)
    lines += [f"    {rename[s]} = S[{j}]" for j, s in enumerate(k.slots)]
    lines += [f"    {symbol} = {_PRINT(value, rename)}" for symbol, value in k.shared]
    lines.append(f"    out = numpy.empty((n, {len(k.outputs)}), order='F')  # contiguous columns")
    lines += [f"    out[:, {j}] = {_PRINT(value, rename)}" for j, value in enumerate(k.outputs)]
    return [*lines, "    return out"]


def _parameter_lines(k: Kernel, rename: dict[sympy.Symbol, str]) -> list[str]:
    """The parameters a kernel reads and its parameter-only subexpressions."""
    lines = [f"    {rename[p]} = P[{p.name!r}]" for p in k.parameters]
    return lines + [f"    {symbol} = {_PRINT(value, rename)}" for symbol, value in k.hoisted]


def _complex_prone(k: Kernel) -> bool:
    """True when a power in ``k`` that reads a slot has an exponent other than an integer or
    +-1/2: Python floats raise such a power of a negative number to a complex number where
    numpy gives NaN."""
    parameter_only = {s for s, _ in k.hoisted} | set(k.parameters)
    expressions = [v for _, v in k.shared] + list(k.outputs)
    return any(
        not p.exp.is_Integer
        and abs(p.exp) != sympy.Rational(1, 2)
        and not p.free_symbols <= parameter_only
        for e in expressions
        for p in sympy.sympify(e).atoms(sympy.Pow)
    )


def _point_source(k: Kernel) -> list[str]:
    """``_<name>_point(P)``: the kernel at one sample, for the streaming Detector.

    Bound once to the parameters P (their subexpressions are computed then), it returns a
    function of the slot values (floats; extra trailing values are ignored, as extra
    columns are by the array kernel) that returns the outputs as a tuple. The expressions
    are those of the array kernel, printed the same way; a division by zero raises
    ZeroDivisionError on floats (the Detector then evaluates the array kernel, with numpy's
    rules), and when a non-integer power could make a complex number the slot values are
    converted to numpy.float64 first.
    """
    rename = _names(k)
    arguments = ", ".join([*(rename[s] for s in k.slots), "*unused"])
    lines = [
        f"def _{k.name}_point(P):",
        f'    """Kernel {k.name} at one sample: a function of the slot values (floats) with',
        '    the parameters P bound, returning a tuple."""',
    ]
    lines += [*_parameter_lines(k, rename), "", f"    def point({arguments}):"]
    if _complex_prone(k) and k.slots:
        names = [rename[s] for s in k.slots]
        lines.append(
            f"        {', '.join(names)}, = {', '.join(f'numpy.float64({n})' for n in names)},"
        )
    lines += [f"        {symbol} = {_PRINT(value, rename)}" for symbol, value in k.shared]
    values = ", ".join(_PRINT(v, rename) for v in k.outputs)
    lines += [
        f"        return ({values}{',' if len(k.outputs) == 1 else ''})",
        "",
        "    return point",
    ]
    return lines


def _table_source(table: SlotTable) -> list[str]:
    lines: list[str] = []
    for integrand in table.integrands:
        lines += [*_table_source(integrand), ""]
    lines += _kernel_source(table.kernel)
    pairs = "".join(
        f"(_{i.kernel.name}, _{i.kernel.name.upper()}_SLOTS), " for i in table.integrands
    )
    name = table.kernel.name.upper()
    lines += ["", f"_{name}_SLOTS = {table.sources!r}", f"_{name}_INTEGRANDS = ({pairs})"]
    return lines


def _rows(matrix: Sequence[Sequence[float]]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in matrix)


def _features(ir: ResidualKernels) -> tuple[str, ...]:
    """What the module offers, by name (the runtime's functions test these)."""
    exact = ir.exact_window
    offered = {
        "arrs": ir.arrs is not None,
        "earrs": ir.earrs is not None,
        "detector": ir.earrs is not None,
        "iearrs_window": ir.window is not None,
        "iearrs_window_exact": exact is not None,
        "detector_window_exact": exact is not None and exact.poly is not None,
        "iearrs_absolute": ir.absolute is not None,
        "arr_thresholds": ir.arr_thresholds is not None,
    }
    return tuple(name for name, present in offered.items() if present)


def python_module(ir: ResidualKernels) -> str:
    """The text of ``<name>_residuals.py`` (with the certified observer gain of ``ir``)."""
    info, plant, gain = ir.info, ir.plant, ir.gain
    slots = info.slot_units
    lines = [
        f'"""Residuals of the model {info.name!r}, generated by bgc {bgc.__version__}.',
        "",
        "Do not edit: regenerate with `bgc compile`. Needs numpy only. See docs/generated-code.md",
        "of bgc for the functions and their arguments. Every array has one row per sample and",
        "the columns named below, with the units the model declares in brackets (UNITS has the",
        "parameters', SLOT_UNITS those of states, inputs and outputs; values are in the model's",
        "units).",
        "",
        f"States (columns of x): {with_units(info.states, slots['states'], 'python')}.",
        f"Inputs (columns of u): {with_units(info.inputs, slots['inputs'], 'python')}.",
        f"Outputs (columns of y and e): {with_units(info.outputs, slots['outputs'], 'python')}.",
        f"ARR rows: {', '.join(info.arr_rows) or 'none'}; "
        f"EARR/IEARR rows: {', '.join(info.rows) or 'none'}.",
        '"""',
        "",
        "# --- the model's constants ---",
        "",
        f"MODEL = {info.name!r}",
        f"DIGEST = {info.digest!r}",
        f"STATES = {info.states!r}",
        f"INPUTS = {info.inputs!r}",
        f"OUTPUTS = {info.outputs!r}",
        f"ARR_ROWS = {info.arr_rows!r}",
        f"ARR_METHODS = {ir.arr_thresholds.methods if ir.arr_thresholds else ()!r}",
        f"ROWS = {info.rows!r}",
        f"SIGNAL_INPUTS = {info.signal_inputs!r}",
        f"PARAMETERS = {dict(info.parameters)!r}",
        f"UNITS = {dict(info.units)!r}",
        f"SLOT_UNITS = {dict(slots)!r}",
        f"OBSERVER_GAIN = {_rows(gain.L) if gain else None!r}",
        f"OBSERVER_P = {_rows(gain.P) if gain and gain.P is not None else None!r}",
        f"OBSERVER_BETA = {float(gain.beta) if gain and gain.beta is not None else None!r}",
        f"GAIN_PARAMETERS = {dict(gain.parameters) if gain and gain.parameters else None!r}",
        f"GAIN_DIGEST = {gain.digest if gain else None!r}",
        f"WINDOW_DEGREE = {ir.window.degree if ir.window else 0}",
        f"EXACT_WINDOW_DEGREE = {ir.exact_window.degree if ir.exact_window else 0}",
        f"DETECTION = {dict(info.detection)!r}",
        f"REGION = {info.region!r}",
        f"PHI_READS_STATE = {plant.phi_reads_state!r}",
        f"FEATURES = {_features(ir)!r}",
        f"_LINEAR_INDEX = {plant.linear_index!r}",
        f"_ABSOLUTE_TERMS = {ir.absolute.terms if ir.absolute else ()!r}",
        "",
        "# --- the runtime (bgc.codegen.runtime, verbatim) ---",
        "",
        RUNTIME.read_text(encoding="utf-8").rstrip(),
        "",
        "",
        "# --- kernels (generated from the symbolic IR) ---",
        "",
    ]
    for plant_kernel in (plant.state_derivative, plant.outputs):
        lines += [*_kernel_source(plant_kernel), "", ""]
    earrs = (ir.earrs.exact, ir.earrs.linear) if ir.earrs else ()
    thresholds = ir.arr_thresholds.table if ir.arr_thresholds else None
    for table in (ir.arrs, thresholds, *earrs):
        if table is not None:
            lines += [*_table_source(table), "", ""]
    window, exact, absolute = ir.window, ir.exact_window, ir.absolute
    for window_kernel in (
        *((window.weights, window.boundary) if window else ()),
        plant.linear_part,
        window.poly if window else None,
        absolute.coefficients if absolute else None,
        *((exact.weights, exact.boundary, exact.kernels, exact.poly) if exact else ()),
    ):
        if window_kernel is not None:
            lines += [*_kernel_source(window_kernel), "", ""]
    if exact is not None:
        lines += [*_table_source(exact.psi_difference), "", ""]
    if ir.earrs is not None:  # what the streaming Detector evaluates sample by sample
        lines += ["# --- the Detector's kernels at one sample (floats) ---", ""]
        for table in (*earrs, exact.psi_difference if exact else None):
            if table is not None:
                lines += [*_point_source(table.kernel), "", ""]
        lines += [*_point_source(plant.state_derivative), "", ""]
        if ir.arrs is not None:  # the streamed ARR family
            lines += [*_point_source(ir.arrs.kernel), "", ""]
        if ir.arrs is not None and thresholds is not None:
            lines += [*_point_source(thresholds.kernel), "", ""]
    return "\n".join(lines).rstrip() + "\n"
