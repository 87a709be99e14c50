"""The C interface of the generated residual modules, described once.

:data:`FUNCTIONS` lists every exported function (name, return type, parameters with their C
types, doc). :mod:`bgc.codegen.c_module` prints the header's prototypes and the source's
definition signatures from it, :mod:`bgc.codegen.c_loader` builds the ctypes bindings from it,
and a test checks the function table of ``docs/generated-code.md`` against it. ``{m}`` in a
type stands for the model's prefix (``<name>_``). The model-independent numerics are the C
runtime in ``c_runtime/`` (package data), pasted into every generated source (:data:`RUNTIME_TEXT`).
"""

from __future__ import annotations

import ctypes
import re
from dataclasses import dataclass
from pathlib import Path

#: The runtime's files, in the order they are pasted into ``<name>_residuals.c``.
_RUNTIME = Path(__file__).with_name("c_runtime")
RUNTIME_FILES = (_RUNTIME / "bgc_runtime.h", _RUNTIME / "bgc_runtime.c")
#: The runtime's text, as pasted.
RUNTIME_TEXT = "".join(path.read_text(encoding="utf-8") for path in RUNTIME_FILES)

#: The dimensions ``<name>_dimensions()`` returns, in order (also ``<NAME>_<dimension>``).
_UNSTABLE = (
    "the observer is not stable at this dt: exp((A - L C) dt) meets neither the certified decay "
    "Phi' P Phi < exp(-2 beta dt) P nor the power test (a gain or parameters other than those "
    "the observer was certified for?)"
)
#: The status codes, their value their position: (name, what, the loader's message if other).
STATUS = (
    ("OK", "", "ok"),
    ("EINVAL", "a null pointer, n = 0, a stride too small, dt <= 0", "invalid argument"),
    ("ENAN", "NaN or infinity in an input (the outputs are then unspecified)", ""),
    ("ENOTAVAIL", "the model has no such residual", ""),
    ("EWORK", "work memory too small (see the size query)", "work memory too small"),
    ("EUNSTABLE", "detector_init: the sampled observer is not shown stable at this dt", _UNSTABLE),
)
_SIZES = ("STATES", "INPUTS", "OUTPUTS", "SIGNAL_INPUTS", "ARRS", "ROWS", "PARAMS")
DIMENSIONS = tuple(f"N_{size}" for size in _SIZES)


@dataclass(frozen=True)
class CFunction:
    """One exported C function: ``returns name(type parameter, ...)``."""

    name: str
    returns: str
    parameters: tuple[tuple[str, str], ...]
    doc: str

    def signature(self, prefix: str) -> str:
        """The C declarator, e.g. ``int motor_alarms(size_t n, ...)``."""
        arguments = ", ".join(
            f"{kind.format(m=prefix)}{'' if kind.endswith('*') else ' '}{name}"
            for kind, name in self.parameters
        )
        space = "" if self.returns.endswith("*") else " "
        return f"{self.returns}{space}{prefix}{self.name}({arguments or 'void'})"

    def ctypes(self) -> tuple[object, list[object]]:
        """The ctypes ``restype`` and ``argtypes``."""
        return _CTYPES[self.returns], [
            _CTYPES.get(kind, ctypes.c_void_p) for kind, _ in self.parameters
        ]


_DOUBLES = ctypes.POINTER(ctypes.c_double)
#: The ctypes of the C types (a pointer to a struct of the model: c_void_p).
_CTYPES: dict[str, object] = {
    "int": ctypes.c_int,
    "size_t": ctypes.c_size_t,
    "ptrdiff_t": ctypes.c_ssize_t,
    "double": ctypes.c_double,
    "void": None,
    "const char *": ctypes.c_char_p,
    "const double *": _DOUBLES,
    "double *": _DOUBLES,
    "int *": ctypes.POINTER(ctypes.c_int),
    "const size_t *": ctypes.POINTER(ctypes.c_size_t),
}


#: The exported functions: the C declaration (``{m}`` the prefix; continuation lines indented
#: by four spaces), then the doc (indented by two); a blank line between two functions.
_TABLE = """
void params_default({m}params *params)
  Fill params with the model's values.

const char *digest(void)
  The model's content digest (= DIGEST).

const char *param_names(void)
  The parameter names, comma-separated, in struct order.

const size_t *dimensions(void)
  The dimensions N_STATES, N_INPUTS, N_OUTPUTS, N_SIGNAL_INPUTS, N_ARRS, N_ROWS, N_PARAMS, in
  this order.

const double *observer_gain(void)
  The certified observer gain L the model was compiled with (N_STATES x N_OUTPUTS values,
  row-major; for detector_init), or NULL without one (HAS_OBSERVER_GAIN 0).

int state_derivative(const {m}params *params, size_t n, const double *x, ptrdiff_t x_stride,
    const double *u, ptrdiff_t u_stride, const double *t, double *dx, ptrdiff_t dx_stride)
  dx/dt at n samples. Row k of x is x + k*x_stride (N_STATES values), of u (N_INPUTS values; may
  be NULL when N_INPUTS is 0), of dx (N_STATES values); t (n sample times) is read only when the
  equations depend on time (READS_TIME), else it may be NULL.

int outputs(const {m}params *params, size_t n, const double *x, ptrdiff_t x_stride,
    const double *u, ptrdiff_t u_stride, const double *t, double *y, ptrdiff_t y_stride)
  y at n samples (N_OUTPUTS values per row).

int arrs(const {m}params *params, size_t n, double t_start, double dt, const double *y,
    ptrdiff_t y_stride, const double *u, ptrdiff_t u_stride, double *r, ptrdiff_t r_stride)
  ARR residuals (N_ARRS per row) from n equally spaced samples of y (N_OUTPUTS) and u
  (N_SIGNAL_INPUTS), the first at t_start, dt apart. Derivatives: the model's estimator
  (DERIVATIVE: backward differences on order + 2 samples, or Savitzky-Golay on W samples);
  rows without enough past samples are NaN.

int arr_thresholds(const {m}params *params, size_t n, double t_start, double dt,
    const double *y, ptrdiff_t y_stride, const double *u, ptrdiff_t u_stride, double *r,
    ptrdiff_t r_stride)
  The ARRs' adaptive thresholds from the same samples as arrs: 2 N_ARRS values per row of r, a(t)
  (the bound over the declared parameter uncertainty; INFINITY for an ARR without one) then the
  noise margin m(t) per ARR; ENOTAVAIL without adaptive thresholds (HAS_ARR_THRESHOLDS 0).

int earrs(const {m}params *params, size_t n, double t_start, double dt, int exact,
    const double *e, ptrdiff_t e_stride, const double *y, ptrdiff_t y_stride, const double *u,
    ptrdiff_t u_stride, double *r, ptrdiff_t r_stride)
  EARR residuals (N_ROWS per row) from e = y - y_hat (N_OUTPUTS), y and u: exact = 0 for the
  linear form (18), 1 for the exact form (16).

size_t iearrs_window_work_size(size_t window)
  Doubles of work memory that iearrs_window needs for a window of that length.

int iearrs_window(const {m}params *params, size_t n, double dt, size_t window,
    const double *e, ptrdiff_t e_stride, double *r, ptrdiff_t r_stride, double *work,
    size_t work_size)
  Sliding-window IEARRs (linear form, N_ROWS per row) over window samples (T = window*dt); rows
  before the window is full are NaN.

size_t iearrs_window_exact_work_size(size_t window, size_t n)
  Doubles of work memory for iearrs_window_exact.

int iearrs_window_exact(const {m}params *params, size_t n, double t_start, double dt,
    size_t window, const double *e, ptrdiff_t e_stride, const double *y, ptrdiff_t y_stride,
    const double *u, ptrdiff_t u_stride, double *r, ptrdiff_t r_stride, double *work,
    size_t work_size)
  Sliding-window IEARRs, exact form: the window form of sum_k M[k] e^(k) plus the window
  integral of the nonlinear term Psi(y) - Psi(y - e).

int iearrs_absolute(const {m}params *params, size_t n, double dt, const double *e,
    ptrdiff_t e_stride, double *r, ptrdiff_t r_stride)
  The paper's IEARRs (47), linear form, in time from the first sample: each term a coefficient
  times a repeated cumulative trapezoid integral of t^m e_j.

int evaluation_function(size_t n, size_t k, double dt, size_t samples, size_t t0,
    const double *r, ptrdiff_t r_stride, double *J, ptrdiff_t J_stride)
  J_L per column of r (k columns): sqrt(sum of r^2*dt over the last samples rows), from row t0;
  NaN before a full window (or where r is NaN).

int alarms(size_t n, size_t k, const double *J, ptrdiff_t J_stride, const double *thresholds,
    int *alarm, ptrdiff_t alarm_stride)
  Threshold decisions: alarm = J > thresholds (k values), NaN J raises none.

size_t arr_detector_size(void)
  sizeof(arr_detector), for callers that allocate it opaquely.

size_t arr_detector_work_size(size_t samples)
  Doubles of the memory arr_detector_init keeps for the J_L window of `samples` samples.

int arr_detector_init({m}arr_detector *det, const {m}params *params, double dt,
    size_t samples, size_t t0, double *keep, size_t keep_size)
  Initialise the streamed ARR family (no observer: the ARRs read y and u only), samples dt
  apart from t = 0, J_L over `samples` samples from sample t0 (keep: arr_detector_work_size
  doubles, the caller's, for the detector's life); ENOTAVAIL when the model has no ARRs or
  one holds an integral.

int arr_detector_step({m}arr_detector *det, const double *y, const double *u, double *r,
    double *J, const double *thresholds, int *alarm, double *bound, int *adaptive_alarm)
  One sample: y (N_OUTPUTS), u (N_INPUTS; the residuals' u come first). Writes r (N_ARRS: the
  ARRs, NaN until the derivative estimator has its samples), J (N_ARRS: their J_L, NaN until
  its window is full) and, when thresholds is not NULL, alarm (N_ARRS: J > threshold); with
  adaptive thresholds (HAS_ARR_THRESHOLDS), when not NULL, bound (N_ARRS: a(t) + m(t)) and
  adaptive_alarm (N_ARRS: |r| > bound; 0 where r is NaN), else bound is NaN and
  adaptive_alarm 0.

int arr_detector_run({m}arr_detector *det, size_t n, const double *y, ptrdiff_t y_stride,
    const double *u, ptrdiff_t u_stride, double *r, ptrdiff_t r_stride, double *J,
    ptrdiff_t J_stride, const double *thresholds, int *alarm, ptrdiff_t alarm_stride,
    double *bound, ptrdiff_t bound_stride, int *adaptive_alarm, ptrdiff_t adaptive_stride)
  n samples, the numbers of n calls of arr_detector_step (rows strided as in detector_run;
  alarm written when thresholds is not NULL, bound and adaptive_alarm when not NULL).

size_t detector_size(void)
  sizeof(detector), for callers that allocate it opaquely.

size_t detector_init_work_size(void)
  Doubles of work memory for detector_init (the matrix exponential); it can be reused after
  init.

size_t detector_work_size(size_t samples, size_t window)
  Doubles the detector keeps: the J_L window of `samples` rows, and with a window (window > 0)
  the IEARR window of `window` + 1 samples and the IEARRs' J_L window of `samples` rows.

size_t detector_outside(const {m}detector *det)
  Samples so far whose estimate, or measured outputs, left the operating region (always 0
  without a region); the last sample's flag is det->last_outside.

int detector_init({m}detector *det, const {m}params *params, double dt, const double *L,
    const double *x_hat0, size_t samples, size_t t0, size_t window, int exact, double *keep,
    size_t keep_size, double *init_work, size_t init_work_size)
  Initialise: gain L (N_STATES x N_OUTPUTS, row-major), x_hat0 (N_STATES, or NULL for zeros),
  J_L over `samples` samples from sample t0, sliding IEARR over `window` samples (0 for none),
  exact = 0/1 for the linear/exact EARR and IEARR (the exact IEARR adds the window integral of
  Psi(y) - Psi(y - e); ENOTAVAIL when the model's cannot be streamed). Phi = exp((A - L C) dt),
  Gamma = its integral and Gamma1 (the first-order hold's) are computed here (Pade 13,
  scaling and squaring) in init_work;
  returns EUNSTABLE unless the certified decay Phi' P Phi < exp(-2 beta dt) P holds (Cholesky;
  modules with a certified gain) or a power Phi^(2^q), q <= 62, has infinity norm below 1,
  ENOTAVAIL without EARRs.

int detector_step({m}detector *det, const double *y, const double *u, double *e, double *r,
    double *J, double *iearr, const double *thresholds, int *alarm, double *J_iearr,
    const double *iearr_thresholds, int *iearr_alarm)
  One sample: y (N_OUTPUTS), u (N_INPUTS; the model's inputs come first and are the residuals'
  u). The estimate advances to this sample (linear part exact, the forcing linear over the
  period, Heun's predictor-corrector on phi; u held or linear as detection.input_hold says,
  INPUT_HOLD). Writes e (N_OUTPUTS), r (N_ROWS: the EARRs), J (N_ROWS: their J_L, NaN until
  its window is full) and, when thresholds is not NULL, alarm (N_ROWS: J > threshold); when
  not NULL, iearr (N_ROWS: the sliding IEARRs, NaN until their window is full or without a
  window) and J_iearr (N_ROWS: their J_L over the same samples from t0), and when
  iearr_thresholds is not NULL, iearr_alarm (N_ROWS: J_iearr > threshold; 0 where J_iearr is NaN).

int detector_run({m}detector *det, size_t n, const double *y, ptrdiff_t y_stride,
    const double *u, ptrdiff_t u_stride, double *e, ptrdiff_t e_stride, double *r,
    ptrdiff_t r_stride, double *J, ptrdiff_t J_stride, double *iearr, ptrdiff_t iearr_stride,
    const double *thresholds, int *alarm, ptrdiff_t alarm_stride, double *J_iearr,
    ptrdiff_t J_iearr_stride, const double *iearr_thresholds, int *iearr_alarm,
    ptrdiff_t iearr_alarm_stride, int *outside)
  n samples, the numbers of n calls of detector_step: row k of y is y + k*y_stride (N_OUTPUTS
  values), of u (N_INPUTS; may be NULL when N_INPUTS is 0), of e, r, J, iearr, alarm, J_iearr,
  iearr_alarm likewise (iearr, J_iearr may be NULL; alarm is written when thresholds is not
  NULL, iearr_alarm when iearr_thresholds is not NULL); outside (n flags, or NULL): whether
  the sample left the operating region. Stops at the first sample whose step fails and
  returns its status (the samples before it are taken).
"""
_DECLARATOR = re.compile(r"(.*?[ *])(\w+)")


def _function(entry: str) -> CFunction:
    """One entry of the table."""
    lines = entry.splitlines()
    doc = [line.strip() for line in lines if re.match("  [^ ]", line)]
    signature = " ".join(line.strip() for line in lines if not re.match("  [^ ]", line))
    head, arguments = signature.rstrip(")").split("(")
    declarators = [_DECLARATOR.fullmatch(a.strip()) for a in [head, *arguments.split(",")]]
    (returns, name), *parameters = [d.groups() for d in declarators if d is not None]
    return CFunction(
        name, returns.strip(), tuple((k.strip(), p) for k, p in parameters), " ".join(doc)
    )


FUNCTIONS = tuple(_function(entry) for entry in _TABLE.strip().split("\n\n"))
#: The functions by name.
BY_NAME = {function.name: function for function in FUNCTIONS}
