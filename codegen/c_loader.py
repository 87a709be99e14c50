"""Compile and bind the generated C residuals: :func:`load_c`.

``load_c(outdir)`` finds ``<name>_residuals.c`` in ``outdir``, compiles it with the system C
compiler (``$CC``, else ``cc``) into a shared library cached under ``outdir/.bgc-cache/`` by
the digest of the source, the flags and the C runtime's version, rejects a cached library whose
embedded digest differs, and binds the functions of :data:`bgc.codegen.c_interface.FUNCTIONS`
through ctypes (their sizes from ``<name>_dimensions()``), with numpy arrays in and out. It raises
:class:`CompileError` with the compiler's message when the source does not compile.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bgc.bondgraph.errors import CompileError, CResidualError

from .c_interface import DIMENSIONS, FUNCTIONS
from .c_interface import STATUS as C_STATUS

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")
_DOUBLE_P = ctypes.POINTER(ctypes.c_double)
#: The message of each status code.
STATUS = {code: message or what for code, (_, what, message) in enumerate(C_STATUS)}
_ENOTAVAIL = [name for name, _, _ in C_STATUS].index("ENOTAVAIL")


def generated_file(outdir: Path, name: str | None, suffix: str) -> Path:
    """The one generated ``<name>_residuals<suffix>`` of ``outdir`` (FileNotFoundError else)."""
    pattern = f"*_residuals{suffix}"
    paths = sorted(outdir.glob(pattern)) if name is None else [outdir / f"{name}_residuals{suffix}"]
    if len(paths) != 1 or not paths[0].exists():
        raise FileNotFoundError(
            f"expected one generated <name>_residuals{suffix} in {outdir}, "
            f"found {[p.name for p in paths]}"
        )
    return paths[0]


def compiler() -> str | None:
    """The C compiler :func:`load_c` runs: ``$CC``, else ``cc`` or ``gcc`` on the PATH (None
    when there is none)."""
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def _library(source: Path, cache: Path) -> Path:
    # the source holds the pasted runtime, so a new runtime is a new key
    key = source.read_bytes() + " ".join(CFLAGS).encode()
    digest = hashlib.sha256(key).hexdigest()[:16]
    target = cache / f"{source.stem}_{digest}.so"
    if target.exists():
        return target
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as scratch:
        built = Path(scratch) / target.name
        cc = compiler()
        if not cc:
            raise CompileError("no C compiler found (set CC)")
        result = subprocess.run(
            [cc, *CFLAGS, "-o", str(built), str(source), "-lm"],
            capture_output=True,
            text=True,
        )
        if result.returncode != 0:
            raise CompileError(f"cannot compile {source}:\n{result.stderr}")
        os.replace(built, target)
    return target


def _array(a, width: int, what: str, n: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(a, dtype=float))
    if a.ndim == 1 and width == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[1] != width or (n is not None and a.shape[0] != n):
        raise ValueError(
            f"{what} needs shape ({n if n is not None else 'n'}, {width}), found {a.shape}"
        )
    return a


def _limits(values, rows: int, kind: str) -> np.ndarray:
    limits = np.ascontiguousarray(np.asarray(values, dtype=float))
    if limits.shape != (rows,):
        raise ValueError(f"the {kind} thresholds need shape ({rows},), found {limits.shape}")
    return limits


class CResiduals:
    """The generated C functions of one model, called with numpy arrays."""

    def __init__(self, library: ctypes.CDLL, name: str):
        self._lib = library
        self.name = name
        #: the bound functions of :data:`bgc.codegen.c_interface.FUNCTIONS`, by name
        self.functions = {}
        for function in FUNCTIONS:
            bound = getattr(library, f"{name}_{function.name}")
            bound.restype, bound.argtypes = function.ctypes()
            self.functions[function.name] = bound
        self.digest = self.functions["digest"]().decode()
        names = self.functions["param_names"]().decode()
        self.parameter_names = tuple(names.split(",")) if names else ()
        fields = [(f"p_{p}", ctypes.c_double) for p in self.parameter_names] or [
            ("unused", ctypes.c_double)
        ]
        self._params_type = type(f"{name}_params", (ctypes.Structure,), {"_fields_": fields})
        sizes = dict(
            zip(DIMENSIONS, self.functions["dimensions"]()[: len(DIMENSIONS)], strict=True)
        )
        self.n_states, self.n_inputs = sizes["N_STATES"], sizes["N_INPUTS"]
        self.n_outputs, self.n_signal_inputs = sizes["N_OUTPUTS"], sizes["N_SIGNAL_INPUTS"]
        self.n_arrs, self.n_rows = sizes["N_ARRS"], sizes["N_ROWS"]
        #: whether the ARRs have adaptive thresholds (HAS_ARR_THRESHOLDS; load_c reads it)
        self.has_arr_thresholds = False
        pointer = self.functions["observer_gain"]()
        #: the certified observer gain compiled into the library, (states, outputs), or None
        self.observer_gain = (
            None
            if not pointer
            else np.ctypeslib.as_array(pointer, shape=(self.n_states * self.n_outputs,))
            .reshape(self.n_states, self.n_outputs)
            .copy()
        )

    def params(self, overrides: Mapping[str, float] | None = None):
        """The params struct: the model's values, with ``overrides``."""
        params = self._params_type()
        self.functions["params_default"](ctypes.byref(params))
        for key, value in (overrides or {}).items():
            if key not in self.parameter_names:
                raise ValueError(f"unknown parameter {key!r}")
            setattr(params, f"p_{key}", float(value))
        return params

    def _call(self, function: str, *args) -> None:
        status = self.functions[function](*args)
        if status != 0:
            raise CResidualError(f"{self.name}_{function}: {STATUS.get(status, status)}")

    @staticmethod
    def _p(a: np.ndarray | None):
        """A pointer to the array's first double, or NULL for None or an empty array."""
        return None if a is None or not a.size else a.ctypes.data_as(_DOUBLE_P)

    def _rows(self, a: np.ndarray) -> tuple:
        """A row-major array as the C functions take it: (pointer, row stride)."""
        return self._p(a), a.shape[1]

    def _plant(self, function: str, width: int, x, u, params, t=None) -> np.ndarray:
        x = _array(x, self.n_states, "x")
        n = len(x)
        u = _array(np.zeros((n, 0)) if u is None else u, self.n_inputs, "u", n)
        times = None if t is None else np.ascontiguousarray(np.asarray(t, dtype=float))
        if times is not None and times.shape != (n,):
            raise ValueError(f"t needs shape ({n},), found {times.shape}")
        out = np.empty((n, width))
        p = ctypes.byref(self.params(params))
        self._call(function, p, n, *self._rows(x), *self._rows(u), self._p(times), *self._rows(out))
        return out

    def state_derivative(self, x, u=None, params=None, t=None) -> np.ndarray:
        return self._plant("state_derivative", self.n_states, x, u, params, t)

    def outputs(self, x, u=None, params=None, t=None) -> np.ndarray:
        return self._plant("outputs", self.n_outputs, x, u, params, t)

    def alarms(self, J, thresholds) -> np.ndarray:
        J = np.ascontiguousarray(np.atleast_2d(np.asarray(J, dtype=float)))
        limits = np.ascontiguousarray(np.asarray(thresholds, dtype=float))
        if limits.shape != (J.shape[1],):
            raise ValueError(f"thresholds need shape ({J.shape[1]},), found {limits.shape}")
        out = (ctypes.c_int * J.size)()
        self._call("alarms", *J.shape, *self._rows(J), self._p(limits), out, J.shape[1])
        return np.array(out[:], dtype=bool).reshape(J.shape)

    def _signals(self, t, y, u):
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise ValueError("t must be a 1-D array of at least two samples")
        y = _array(y, self.n_outputs, "y", len(t))
        u = _array(np.zeros((len(t), 0)) if u is None else u, self.n_signal_inputs, "u", len(t))
        return t, float(t[1] - t[0]), y, u

    def arrs(self, t, y, u=None, params=None) -> np.ndarray:
        t, dt, y, u = self._signals(t, y, u)
        out = np.empty((len(t), self.n_arrs))
        p = ctypes.byref(self.params(params))
        self._call("arrs", p, len(t), t[0], dt, *self._rows(y), *self._rows(u), *self._rows(out))
        return out

    def arr_thresholds(self, t, y, u=None, params=None) -> np.ndarray:
        """a(t) then m(t) per ARR: (n, 2 n_arrs)."""
        t, dt, y, u = self._signals(t, y, u)
        out = np.empty((len(t), 2 * self.n_arrs))
        p = ctypes.byref(self.params(params))
        self._call(
            "arr_thresholds", p, len(t), t[0], dt, *self._rows(y), *self._rows(u), *self._rows(out)
        )
        return out

    def earrs(self, t, e, y, u=None, form="linear", params=None) -> np.ndarray:
        t, dt, y, u = self._signals(t, y, u)
        e = _array(e, self.n_outputs, "e", len(t))
        if form not in ("linear", "exact"):
            raise ValueError(f"form must be 'linear' or 'exact', found {form!r}")
        out = np.empty((len(t), self.n_rows))
        arrays = (*self._rows(e), *self._rows(y), *self._rows(u), *self._rows(out))
        p = ctypes.byref(self.params(params))
        self._call("earrs", p, len(t), t[0], dt, int(form == "exact"), *arrays)
        return out

    def iearrs_window(self, t, e, window: int, params=None) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        e = _array(e, self.n_outputs, "e", len(t))
        size = self.functions["iearrs_window_work_size"](window)
        work = np.empty(max(size, 1))
        out = np.empty((len(t), self.n_rows))
        p, dt = ctypes.byref(self.params(params)), float(t[1] - t[0])
        arrays = (*self._rows(e), *self._rows(out), self._p(work), size)
        self._call("iearrs_window", p, len(t), dt, window, *arrays)
        return out

    def detector(self, dt: float, gain=None, **options) -> CDetector:
        """A streaming detector (the C struct, held by Python); ``gain`` defaults to the
        certified gain compiled into the library (:attr:`observer_gain`)."""
        if gain is None:
            gain = self.observer_gain
        if gain is None:
            raise ValueError(f"model {self.name!r} has no certified observer gain: pass gain=")
        return CDetector(self, dt, gain, **options)

    def iearrs_window_exact(self, t, e, window: int, y, u=None, params=None) -> np.ndarray:
        t, dt, y, u = self._signals(t, y, u)
        e = _array(e, self.n_outputs, "e", len(t))
        size = self.functions["iearrs_window_exact_work_size"](window, len(t))
        work = np.empty(max(size, 1))
        out = np.empty((len(t), self.n_rows))
        arrays = (*self._rows(e), *self._rows(y), *self._rows(u), *self._rows(out))
        p = ctypes.byref(self.params(params))
        self._call("iearrs_window_exact", p, len(t), t[0], dt, window, *arrays, self._p(work), size)
        return out

    def iearrs_absolute(self, t, e, params=None) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        e = _array(e, self.n_outputs, "e", len(t))
        out = np.empty((len(t), self.n_rows))
        p, dt = ctypes.byref(self.params(params)), float(t[1] - t[0])
        self._call("iearrs_absolute", p, len(t), dt, *self._rows(e), *self._rows(out))
        return out

    def evaluation_function(self, r, dt: float, samples: int, t0: int = 0) -> np.ndarray:
        r = np.ascontiguousarray(np.atleast_2d(np.asarray(r, dtype=float).T).T)
        out = np.empty_like(r)
        self._call(
            "evaluation_function", *r.shape, dt, samples, t0, *self._rows(r), *self._rows(out)
        )
        return out


class CDetector:
    """The generated C streaming detector, one sample at a time (see ``docs/generated-code.md``)."""

    def __init__(
        self,
        residuals: CResiduals,
        dt: float,
        gain,
        x_hat0=None,
        samples: int = 1000,
        t0: int = 0,
        form: str = "linear",
        params=None,
        window: int = 0,
        arrs: bool | None = None,
    ):
        functions = residuals.functions
        self._r = residuals
        self._arr_setup(residuals, dt, params, arrs, samples, t0)
        self._outside = functions["detector_outside"]
        self._state = (ctypes.c_char * functions["detector_size"]())()
        self._keep = np.zeros(functions["detector_work_size"](samples, window))
        self.window = window
        work = np.zeros(functions["detector_init_work_size"]())
        gain = np.ascontiguousarray(
            np.asarray(gain, dtype=float).reshape(residuals.n_states, residuals.n_outputs)
        )
        start = None if x_hat0 is None else np.ascontiguousarray(np.asarray(x_hat0, float))
        keep, exact = (residuals._p(self._keep), len(self._keep)), int(form == "exact")
        arguments = (dt, residuals._p(gain), residuals._p(start), samples, t0, window, exact)
        p = ctypes.byref(residuals.params(params))
        residuals._call(
            "detector_init", self._state, p, *arguments, *keep, residuals._p(work), len(work)
        )
        rows = max(residuals.n_rows, 1)
        self._e = np.zeros(max(residuals.n_outputs, 1))
        self._rbuf, self._J, self._iearr = np.zeros(rows), np.zeros(rows), np.zeros(rows)
        self._J_iearr = np.zeros(rows)
        self._alarm, self._iearr_alarm = (ctypes.c_int * rows)(), (ctypes.c_int * rows)()

    def _arr_setup(
        self, residuals: CResiduals, dt: float, params, arrs: bool | None, samples: int, t0: int
    ) -> None:
        """The streamed ARR family (``<name>_arr_detector_*``): None streams it when the module
        has adaptive ARR thresholds, True requires it (for the ARRs' J_L against thresholds),
        False leaves it out (the Python Detector's ``arrs``)."""
        self._arr_state: Any = None
        self._adaptive = residuals.has_arr_thresholds
        if arrs is False or (arrs is None and not self._adaptive):
            return
        functions = residuals.functions
        state = (ctypes.c_char * functions["arr_detector_size"]())()
        self._arr_keep = np.zeros(max(functions["arr_detector_work_size"](samples), 1))
        p = ctypes.byref(residuals.params(params))
        keep = (residuals._p(self._arr_keep), len(self._arr_keep))
        status = functions["arr_detector_init"](state, p, float(dt), samples, t0, *keep)
        if status == _ENOTAVAIL and arrs is None:
            return
        if status != 0:
            raise CResidualError(
                f"{residuals.name}_arr_detector_init: {STATUS.get(status, status)}"
            )
        self._arr_state = state
        na = max(residuals.n_arrs, 1)
        self._arr_r, self._arr_J, self._arr_bound = np.zeros(na), np.zeros(na), np.zeros(na)
        self._arr_alarm, self._arr_adaptive = (ctypes.c_int * na)(), (ctypes.c_int * na)()

    def _arr_keys(self, r, J, alarm, bound, adaptive, limits) -> dict[str, Any]:
        """The ARR family's keys (as the Python Detector's) from the C outputs (rows first)."""
        k = self._r.n_arrs
        result: dict[str, Any] = {"arr": r[..., :k], "J_arr": J[..., :k]}
        if limits is not None:
            result["alarm_arr"] = alarm[..., :k].astype(bool)
        if self._adaptive:
            flags = adaptive[..., :k].astype(bool)
            result["arr_bound"] = bound[..., :k]
            result["alarm_arr_adaptive"] = flags
            result["fired_arr_adaptive"] = flags.any(axis=-1)
        return result

    def _arr_step(self, y: np.ndarray, u: np.ndarray, limits) -> dict[str, Any]:
        r = self._r
        r._call(
            "arr_detector_step",
            self._arr_state,
            r._p(y),
            r._p(u),
            r._p(self._arr_r),
            r._p(self._arr_J),
            r._p(limits),
            self._arr_alarm,
            r._p(self._arr_bound),
            self._arr_adaptive,
        )
        result = self._arr_keys(
            self._arr_r.copy(),
            self._arr_J.copy(),
            np.array(self._arr_alarm[:]),
            self._arr_bound.copy(),
            np.array(self._arr_adaptive[:]),
            limits,
        )
        if "fired_arr_adaptive" in result:
            result["fired_arr_adaptive"] = bool(result["fired_arr_adaptive"])
        return result

    def _arr_run(self, y: np.ndarray, u: np.ndarray, limits) -> dict[str, Any]:
        r, n = self._r, len(y)
        rows = max(r.n_arrs, 1)
        out, J, bound = np.empty((n, rows)), np.empty((n, rows)), np.empty((n, rows))
        alarm, adaptive = np.zeros((n, rows), np.intc), np.zeros((n, rows), np.intc)
        ints = ctypes.POINTER(ctypes.c_int)
        r._call(
            "arr_detector_run",
            self._arr_state,
            n,
            *r._rows(y),
            *r._rows(u),
            *r._rows(out),
            *r._rows(J),
            r._p(limits),
            alarm.ctypes.data_as(ints),
            rows,
            *r._rows(bound),
            adaptive.ctypes.data_as(ints),
            rows,
        )
        return self._arr_keys(out, J, alarm, bound, adaptive, limits)

    def step(self, y, u=None, thresholds=None) -> dict[str, np.ndarray]:
        """One sample; ``thresholds``: the EARRs' (N_ROWS values), or a mapping kind
        (``earrs``, ``iearrs``: N_ROWS values; ``arrs``: N_ARRS values, with the ARRs
        streamed) -> thresholds. The keys of the Python ``Detector.step``."""
        r = self._r
        y = np.ascontiguousarray(np.asarray(y, dtype=float).reshape(r.n_outputs))
        u = np.ascontiguousarray(np.zeros(0) if u is None else np.asarray(u, dtype=float))
        given = {} if thresholds is None else thresholds
        if not isinstance(given, Mapping):
            given = {"earrs": given}
        limits, iearr_limits = (
            None if given.get(kind) is None else np.ascontiguousarray(given[kind], dtype=float)
            for kind in ("earrs", "iearrs")
        )
        arr_limits = self._arr_limits(given)
        before = self.outside
        buffers = map(r._p, (self._e, self._rbuf, self._J, self._iearr))
        r._call(
            "detector_step",
            self._state,
            r._p(y),
            r._p(u),
            *buffers,
            r._p(limits),
            self._alarm,
            r._p(self._J_iearr),
            r._p(iearr_limits),
            self._iearr_alarm,
        )
        result = {
            "e": self._e[: r.n_outputs].copy(),
            "r": self._rbuf[: r.n_rows].copy(),
            "J": self._J[: r.n_rows].copy(),
        }
        if self.window:
            result["iearr"] = self._iearr[: r.n_rows].copy()
            result["J_iearr"] = self._J_iearr[: r.n_rows].copy()
        if self._arr_state is not None:
            result.update(self._arr_step(y, u, arr_limits))
        fired = np.zeros(3, dtype=bool)
        for k, (key, flags, given_limits) in enumerate(
            (("alarm", self._alarm, limits), ("alarm_iearr", self._iearr_alarm, iearr_limits))
        ):
            if given_limits is not None:
                result[key] = np.array(flags[: r.n_rows], dtype=bool)
                fired[k] = result[key].any()
        if arr_limits is not None:
            fired[2] = result["alarm_arr"].any()
        if limits is not None or iearr_limits is not None or arr_limits is not None:
            result["fired"] = fired
        result["outside"] = np.array(self.outside > before)
        return result

    def _arr_limits(self, given: Mapping[str, Any]) -> np.ndarray | None:
        """The ARRs' thresholds of a ``thresholds`` mapping (None without)."""
        if given.get("arrs") is None:
            return None
        if self._arr_state is None:
            raise ValueError("ARR thresholds need the streamed ARRs (detector(..., arrs=True))")
        return _limits(given["arrs"], self._r.n_arrs, "arrs")

    def run(self, y, u=None, thresholds=None) -> dict[str, np.ndarray]:
        """A block of n samples in one C call (``<name>_detector_run``): y (n, N_OUTPUTS),
        u (n, N_INPUTS); ``thresholds`` as for :meth:`step`. The keys of the Python
        ``Detector.run`` (and ``outside``, per sample), one row per sample: the numbers of n
        calls of :meth:`step`; the detector continues from its state and keeps it."""
        r = self._r
        y = _array(y, r.n_outputs, "y")
        n = len(y)
        if n == 0:
            raise ValueError("y has no samples")
        u = _array(np.zeros((n, 0)) if u is None else u, r.n_inputs, "u", n)
        given = {} if thresholds is None else thresholds
        if not isinstance(given, Mapping):
            given = {"earrs": given}
        limits, iearr_limits = (
            None if given.get(kind) is None else _limits(given[kind], r.n_rows, kind)
            for kind in ("earrs", "iearrs")
        )
        arr_limits = self._arr_limits(given)
        rows = max(r.n_rows, 1)
        e = np.empty((n, max(r.n_outputs, 1)))
        res, J = np.empty((n, rows)), np.empty((n, rows))
        iearr, J_iearr = (np.empty((n, rows)), np.empty((n, rows))) if self.window else (None, None)
        alarm, iearr_alarm = np.zeros((n, rows), np.intc), np.zeros((n, rows), np.intc)
        outside = np.zeros(n, np.intc)
        ints = ctypes.POINTER(ctypes.c_int)
        r._call(
            "detector_run",
            self._state,
            n,
            *r._rows(y),
            *r._rows(u),
            *r._rows(e),
            *r._rows(res),
            *r._rows(J),
            r._p(iearr),
            rows,
            r._p(limits),
            alarm.ctypes.data_as(ints),
            rows,
            r._p(J_iearr),
            rows,
            r._p(iearr_limits),
            iearr_alarm.ctypes.data_as(ints),
            rows,
            outside.ctypes.data_as(ints),
        )
        k = r.n_rows
        result = {"e": e[:, : r.n_outputs], "r": res[:, :k], "J": J[:, :k]}
        if iearr is not None and J_iearr is not None:
            result["iearr"], result["J_iearr"] = iearr[:, :k], J_iearr[:, :k]
        if self._arr_state is not None:
            result.update(self._arr_run(y, u, arr_limits))
        fired = np.zeros((n, 3), dtype=bool)
        for column, (key, flags, given_limits) in enumerate(
            (("alarm", alarm, limits), ("alarm_iearr", iearr_alarm, iearr_limits))
        ):
            if given_limits is not None:
                result[key] = flags[:, :k].astype(bool)
                fired[:, column] = result[key].any(axis=1)
        if arr_limits is not None:
            fired[:, 2] = result["alarm_arr"].any(axis=1)
        if limits is not None or iearr_limits is not None or arr_limits is not None:
            result["fired"] = fired
        result["outside"] = outside.astype(bool)
        return result

    @property
    def outside(self) -> int:
        """Samples so far whose estimate or measured outputs left the operating region."""
        return int(self._outside(self._state))


def load_c(outdir: str | Path, name: str | None = None) -> CResiduals:
    """Compile (when needed) and bind the generated C residuals in ``outdir``.

    Parameters
    ----------
    outdir : str or Path
        The folder ``bgc compile`` wrote.
    name : str, optional
        The model's name, when the folder holds more than one model.

    Raises
    ------
    FileNotFoundError
        No generated C in the folder.
    CompileError
        The compiler failed, or a cached library does not match the source's digest.
    """
    outdir = Path(outdir)
    source = generated_file(outdir, name, ".c")
    model = source.stem[: -len("_residuals")]
    header = source.with_suffix(".h").read_text(encoding="utf-8")
    library = ctypes.CDLL(str(_library(source, outdir / ".bgc-cache")))
    bound = CResiduals(library, model)
    flag = re.search(rf"#define {model.upper()}_HAS_ARR_THRESHOLDS (\d)", header)
    bound.has_arr_thresholds = flag is not None and flag.group(1) == "1"
    expected = re.search(rf'#define {model.upper()}_DIGEST "(\w+)"', header)
    if expected is None or bound.digest != expected.group(1):
        raise CompileError(
            f"the cached library for {source} is stale (digest "
            f"{bound.digest} != the header's); delete {outdir / '.bgc-cache'}"
        )
    return bound
