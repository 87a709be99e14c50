"""Lipschitz H-infinity observer synthesis: pose the LMI, solve it, check the answer.

:func:`design` takes the numeric plant (:class:`~bgc.synthesis.lmi.PlantData`) and the
settings of the model's ``observer`` section and returns a :class:`Design`: the gain ``L``,
the decision values under their paper names, the solver's statuses and the independent
checks. A design is *certified* only when every check passes; otherwise ``status`` and
``reason`` say why in words. Nothing here raises for a plant that has no solution: that is a
result, reported with exit status 3 by the command line.

Strict inequalities ``M < 0`` are posed as ``M <= -delta I`` and ``P > 0`` as
``P >= delta I`` with ``delta = settings.strictness``; the check then asks the numeric
matrix's largest eigenvalue to be negative, with no tolerance. When the solver's answer misses
only by round-off (the LMI or P check fails), the problem is solved again with delta times
:data:`RETRY_FACTOR` (at most :data:`RETRIES` times); the delta used is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bgc.bondgraph.sections import OBSERVER_CHOICES

from . import farkas
from . import lmi as forms
from .lti import Mode, hinf_norm, sigma_min_band, unobservable_modes
from .threads import one_blas_thread

OBJECTIVES = OBSERVER_CHOICES["objective"]
SOLVERS = OBSERVER_CHOICES["solver"]

#: Status words of a design.
CERTIFIED = "certified"
INFEASIBLE = "infeasible"
NOT_COVERED = "not-covered"
UNDETECTABLE = "undetectable"
SOLVER_FAILED = "solver-failed"
CHECK_FAILED = "check-failed"
NOT_LIPSCHITZ = "not-lipschitz"
TOO_LARGE = "too-large"

#: When the solver's answer misses the strict LMI by round-off, solve again with the margin
#: delta multiplied by RETRY_FACTOR, at most RETRIES times.
RETRIES = 2
RETRY_FACTOR = 100.0
#: Relative slack of the check ``||G_d||_inf <= mu``.
NORM_RTOL = 1e-6


@dataclass(frozen=True)
class Settings:
    """The ``observer`` section (see ``docs/model-format.md``)."""

    form: str = "dilated"
    objective: str = "min-mu"
    beta: float = 1.0
    lam: float = 0.2
    #: min-mu fixes gamma at the Lipschitz bound times (1 + margin).
    margin: float = 0.01
    #: delta of the strict inequalities.
    strictness: float = 1e-7
    #: Bound on ||L||_2 (direct and structured forms).
    gain_bound: float | None = None
    solver: str = "clarabel"
    #: Upper end (rad/s) of the band of the H-minus index; None: the observer's slowest mode.
    band: float | None = None
    #: the largest LMI (rows) posed to Clarabel: its interior-point step factors a dense block
    #: of (m(m+1)/2)^2 doubles (1.3 GB at m = 160 by that formula; the dilated form at n = 40,
    #: 123 rows, took 102 s in benchmarks/observer_synthesis.py)
    max_lmi_rows: int = 160


@dataclass(frozen=True)
class Check:
    """One independent check of a design."""

    name: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class Design:
    """The result of :func:`design`; the arrays are None when there is no solution."""

    settings: Settings
    status: str
    reason: str | None
    L: np.ndarray | None = None
    variables: dict[str, Any] = field(default_factory=dict)
    gamma: float | None = None
    mu: float | None = None
    lipschitz: float | None = None
    eigenvalues: np.ndarray | None = None
    lmi_max_eigenvalue: float | None = None
    hinf_disturbance: float | None = None
    hinf_fault: float | None = None
    hminus_fault: float | None = None
    hminus_band: float | None = None
    hminus_at: float | None = None
    checks: tuple[Check, ...] = ()
    unobservable: tuple[Mode, ...] = ()
    solver: dict[str, Any] = field(default_factory=dict)
    solve_seconds: float = 0.0

    @property
    def certified(self) -> bool:
        return self.status == CERTIFIED


def printed_reason(beta: float) -> str:
    """Why (30) as printed has no solution, in words (ERRATA 13)."""
    return (f"the printed LMI (30) cannot hold: its (1,1) block C^T C + 2*beta*P (beta = {beta:g})"
            " is positive definite for every P > 0, and a negative definite matrix has negative"
            " definite diagonal blocks (ERRATA 13; use form 'dilated', the repaired"
            " projection-lemma form)")


@one_blas_thread
def design(plant: forms.PlantData, settings: Settings) -> Design:
    """Synthesise and check the observer gain.

    Parameters
    ----------
    plant : PlantData
    settings : Settings

    Returns
    -------
    Design
        ``status`` is :data:`CERTIFIED` when the LMI was solved and every check passed.
    """
    s = settings
    bound = plant.psi_lipschitz if s.form == "structured" else plant.lipschitz
    undetectable = unobservable_modes(plant.A, plant.C)
    slow = [m for m in undetectable if m.eigenvalue.real >= -s.beta]
    if slow:
        worst = slow[0].eigenvalue
        kind = "not detectable" if worst.real >= 0 else f"decay rate beta = {s.beta:g} unreachable"
        return Design(s, UNDETECTABLE, f"(A, C) is {kind}: the mode {_complex(worst)} is not "
                      f"seen by the outputs (PBH test), so no gain L moves it",
                      lipschitz=bound, unobservable=undetectable)
    fixed_gamma = s.objective == "min-mu"
    if fixed_gamma and not math.isfinite(bound):
        return Design(s, NOT_LIPSCHITZ, "phi is not globally Lipschitz in x, so min-mu has no "
                      "gamma to fix (declare bounded ranges or use objective 'paper')",
                      lipschitz=bound, unobservable=undetectable)
    gamma_value = bound * (1 + s.margin) if fixed_gamma else None
    nonlinear = not (fixed_gamma and bound == 0) and plant.G.shape[1] > 0
    rows = forms.lmi_rows(s.form, plant, fixed_gamma, nonlinear,
                          s.form == "structured" and fixed_gamma and nonlinear)
    if s.solver == "clarabel" and rows > s.max_lmi_rows:
        triangle = rows * (rows + 1) // 2
        return Design(s, TOO_LARGE, f"the {s.form} LMI has {rows} rows, more than "
                      f"observer.max_lmi_rows = {s.max_lmi_rows}: Clarabel's interior-point "
                      f"step would factor a dense block of {triangle}^2 doubles (about "
                      f"{8 * triangle ** 2 / 1e9:.3g} GB, {triangle ** 3 / 3e12:.3g} TFLOP per "
                      f"iteration); use the structured form, a smaller model, or raise "
                      f"max_lmi_rows", lipschitz=bound, unobservable=undetectable)
    seconds = 0.0
    result = None
    for attempt in range(RETRIES + 1):
        strictness = s.strictness * RETRY_FACTOR ** attempt
        problem, values = _pose(plant, s, gamma_value, nonlinear, strictness)
        outcome = _solve(problem, s.solver)
        seconds += outcome.wall_time
        info = getattr(outcome.solution, "info", None) or {}
        solver = {"name": outcome.backend, "problem_status": outcome.problem_status,
                  "backend_status": info.get("clarabel_status"),
                  "primal_status": outcome.primal_status, "dual_status": outcome.dual_status,
                  "strictness_used": strictness, "attempts": attempt + 1,
                  "certificate": None, "wall_s": seconds, "search_s": outcome.search_time}
        common = dict(lipschitz=bound, unobservable=undetectable, solver=solver,
                      solve_seconds=seconds)
        if not outcome.optimal:
            claimed = outcome.error is None and (
                outcome.problem_status == "infeasible"
                or solver["backend_status"] == "AlmostPrimalInfeasible")
            # An answer without an optimality claim is still a certificate if it passes
            # every check (the checks do not depend on the solver's claims).
            iterate = _iterate(values) if not claimed and outcome.error is None else None
            if iterate is not None:
                checked = _checked(plant, s, iterate, nonlinear, common)
                if checked.certified:
                    return checked
            # infeasible only with a Farkas certificate that passes bgc's own check
            proof = _infeasibility_proof(plant, s, gamma_value, nonlinear, problem, outcome)
            solver["certificate"] = proof.record()
            reason = _no_solution_reason(plant, s, outcome, gamma_value,
                                         solver["backend_status"], proof)
            if proof.verified:
                return Design(s, INFEASIBLE, reason, **common)
            return result if result is not None and attempt else Design(s, SOLVER_FAILED,
                                                                       reason, **common)
        result = _checked(plant, s, _numbers(values), nonlinear, common)
        numerical = {"lmi", "P"}
        if result.certified or not all(c.name in numerical for c in result.checks
                                       if not c.passed):
            return result
    assert result is not None
    return result


def _complex(z: complex) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-12 else f"{z.real:.6g}{z.imag:+.6g}j"


def _pose(plant: forms.PlantData, s: Settings, gamma_value: float | None, nonlinear: bool,
          delta: float):
    import picos

    n, p, k = plant.n, plant.outputs, plant.disturbances
    P = picos.SymmetricVariable("P", n)
    gamma: Any = picos.RealVariable("gamma") if gamma_value is None else gamma_value
    eps: Any = picos.RealVariable("eps") if k else 0.0
    X = N = Y = tau = None
    if s.form in ("printed", "dilated"):
        X, N = picos.RealVariable("X", (n, n)), picos.RealVariable("N", (n, p))
    else:
        Y = picos.RealVariable("Y", (n, p))
    tau_free = s.form == "structured" and gamma_value is not None and nonlinear
    if tau_free:
        tau = picos.RealVariable("tau")
    values = forms.Values(P=P, gamma=gamma, eps=eps, X=X, N=N, Y=Y, tau=tau)
    matrix = forms.lmi(s.form, plant, values, s.beta, s.lam, forms.picos_mul, nonlinear,
                       tau_free)
    size = sum(size for _, size in matrix.rows)
    problem = picos.Problem()
    problem += P >> delta * np.eye(n)
    problem += forms.assemble(matrix, "picos") << -delta * np.eye(size)
    if gamma_value is None:
        problem += gamma >= 0
    if k:
        problem += eps >= 0
    if tau is not None:
        problem += tau >= delta
    if s.gain_bound is not None:
        assert Y is not None, "a gain bound needs the direct or structured form"
        problem += P >> np.eye(n)
        problem += picos.block([[s.gain_bound * np.eye(n), Y],
                                [Y.T, s.gain_bound * np.eye(p)]]) >> 0
    objective: Any = (eps if k else 0) - (gamma if gamma_value is None else 0)
    if isinstance(objective, int | float):
        problem.set_objective("find")
    else:
        problem.minimize = objective
    return problem, values


#: Clarabel settings for the observer LMIs: chordal decomposition without the compact
#: reformulation, with the complete dual (measured 20-25 % faster on these block LMIs than
#: Clarabel's defaults; see docs/performance.md), and one thread, so that the same model gives
#: the same digits (the second thread gained nothing measurable).
CLARABEL_SETTINGS: dict[str, Any] = {"chordal_decomposition_compact": False,
                                     "chordal_decomposition_complete_dual": True,
                                     "max_threads": 1}


def _solve(problem: Any, solver: str):
    from .clarabel_picos import ClarabelSolver, solve_safely

    backend = ClarabelSolver.with_settings(**CLARABEL_SETTINGS) if solver == "clarabel" \
        else solver
    return solve_safely(problem, backend)


#: The scalar decision variables; the others are matrices, 1 x 1 ones included.
_SCALARS = ("gamma", "eps", "tau")


def _numbers(values: forms.Values) -> forms.Values:
    def number(name: str, v: Any) -> Any:
        if v is None or isinstance(v, float | int):
            return v
        value = v.value
        return float(value) if name in _SCALARS \
            else np.array(value, dtype=float).reshape(v.shape)

    return forms.Values(**{name: number(name, getattr(values, name))
                           for name in ("P", "gamma", "eps", "X", "N", "Y", "tau")})


def _iterate(values: forms.Values) -> forms.Values | None:
    """The solver's last iterate, when it left one in every variable."""
    try:
        numbers = _numbers(values)
    except (TypeError, ValueError, AttributeError):
        return None
    arrays = [getattr(numbers, k) for k in ("P", "X", "N", "Y") if getattr(numbers, k)
              is not None]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return None
    return numbers


def _infeasibility_proof(plant: forms.PlantData, s: Settings, gamma_value: float | None,
                         nonlinear: bool, problem: Any, outcome: Any) -> farkas.Certificate:
    """A verified Farkas certificate of the strict LMI (without delta), or why there is none.

    The candidates are the solver's duals (a Farkas certificate when it reports the problem
    infeasible) and then the auxiliary problem of :func:`bgc.synthesis.farkas.auxiliary`;
    :func:`bgc.synthesis.farkas.verify` decides, whatever the solver said.
    """
    tau_free = s.form == "structured" and gamma_value is not None and nonlinear
    system = farkas.lmi_system(plant, s.form, s.beta, s.lam, gamma_value, nonlinear, tau_free,
                               s.gain_bound)
    candidates = []
    duals = _duals(problem) if outcome.error is None else None
    if duals is not None:
        candidates.append((f"{outcome.backend}'s duals", duals))
    return farkas.certify(system, candidates)


def _duals(problem: Any) -> list[np.ndarray] | None:
    """The dual values of the constraints in the order :func:`_pose` added them."""
    try:
        duals = [c.dual for c in problem.constraints.values()]
        if any(d is None for d in duals):
            return None
        return [np.atleast_2d(np.array(d, dtype=float)) for d in duals]
    except (TypeError, ValueError, AttributeError):
        return None


def _no_solution_reason(plant: forms.PlantData, s: Settings, outcome: Any,
                        gamma_value: float | None, backend_status: str | None,
                        proof: farkas.Certificate) -> str:
    if outcome.error is not None:
        said = (f"the solver {outcome.backend} failed ({type(outcome.error).__name__}: "
                f"{outcome.error})")
    elif backend_status == "AlmostPrimalInfeasible":
        said = (f"the solver {outcome.backend} finds the problem infeasible to reduced "
                f"accuracy ({backend_status})")
    else:
        said = (f"the solver {outcome.backend} reports the problem {outcome.problem_status} "
                f"(primal {outcome.primal_status}"
                + (f", {backend_status})" if backend_status else ")"))
    if proof.verified:
        said += (f"; proven infeasible by a Farkas certificate ({proof.source}) that bgc checked"
                 f" itself (margin {proof.margin:.3g}, radius {proof.radius:.3g})")
    else:
        said += (f"; no certificate of infeasibility passes bgc's check ({proof.detail}), so "
                 f"this is no proof: numerical trouble or bad scaling is as likely; try another "
                 f"solver, rescaled units, a gain bound or other beta/lambda")
    if s.form == "printed":
        return f"{printed_reason(s.beta)}; {said}"
    if s.form == "dilated" and gamma_value is not None and gamma_value >= 1 / s.lam - s.beta:
        return (f"{said}: gamma = {gamma_value:.6g} is at or above 1/lambda - beta = "
                f"{1 / s.lam - s.beta:.6g}, more than the dilated form can certify (ERRATA 14);"
                f" lower lambda or use the direct or structured form")
    if gamma_value is not None:
        which = "psi" if s.form == "structured" else "phi"
        claim = "no gain gives" if proof.verified else "posed with"
        return (f"{said}: {claim} decay rate beta = {s.beta:g} with gamma = "
                f"{gamma_value:.6g} ({which}'s Lipschitz bound times 1 + {s.margin:g}) in the "
                f"{s.form} form")
    return f"{said} in the {s.form} form"


def _gain(plant: forms.PlantData, s: Settings, v: forms.Values) -> np.ndarray:
    if s.form in ("printed", "dilated"):
        return np.linalg.solve(v.X.T, v.N)  # L = X^-T N
    return np.linalg.solve(v.P, v.Y)  # L = P^-1 Y


def _checked(plant: forms.PlantData, s: Settings, v: forms.Values, nonlinear: bool,
             common: dict[str, Any]) -> Design:
    gain = _gain(plant, s, v)
    tau_free = v.tau is not None
    matrix = forms.assemble(forms.lmi(s.form, plant, v, s.beta, s.lam, forms.numpy_mul,
                                      nonlinear, tau_free), "numpy")
    lmi_max = float(np.linalg.eigvalsh(matrix).max())
    p_min = float(np.linalg.eigvalsh((v.P + v.P.T) / 2).min())
    a_cl = plant.A - gain @ plant.C
    eigenvalues = np.linalg.eigvals(a_cl)
    eigenvalues = eigenvalues[np.lexsort((eigenvalues.imag, eigenvalues.real))]
    abscissa = float(eigenvalues.real.max())
    gamma = float(v.gamma)
    mu = math.sqrt(max(float(v.eps), 0.0)) if plant.disturbances else None
    stable = abscissa < 0
    hinf_d = hinf_norm(a_cl, plant.D1 - gain @ plant.D2, plant.C, plant.D2) if stable else None
    hinf_f = hinf_norm(a_cl, plant.Q1 - gain @ plant.Q2, plant.C, plant.Q2) if stable else None
    band = s.band if s.band is not None else float(np.abs(eigenvalues).min())
    hminus, at = sigma_min_band(a_cl, plant.Q1 - gain @ plant.Q2, plant.C, plant.Q2, band) \
        if stable else (None, None)
    bound = common["lipschitz"]
    checks = [
        Check("lmi", lmi_max < 0, f"largest eigenvalue of the LMI matrix at the solution: "
                                  f"{lmi_max:.6g}"),
        Check("P", p_min > 0, f"smallest eigenvalue of P: {p_min:.6g}"),
        Check("decay", abscissa < -s.beta, f"largest real part of eig(A - L C): "
                                           f"{abscissa:.6g} (needs < -beta = {-s.beta:g})"),
    ]
    if mu is not None and hinf_d is not None:
        checks.append(Check("hinf", hinf_d <= mu * (1 + NORM_RTOL),
                            f"H-infinity norm d -> e_y of the linear error system "
                            f"{hinf_d:.6g} <= mu = {mu:.6g}"))
    which = "psi" if s.form == "structured" else "phi"
    checks.append(Check("covers", gamma >= bound,
                        f"gamma = {gamma:.6g} >= Lipschitz bound of {which} {bound:.6g}"))
    if s.gain_bound is not None:
        norm = float(np.linalg.norm(gain, 2))
        checks.append(Check("gain", norm <= s.gain_bound * (1 + NORM_RTOL),
                            f"||L|| = {norm:.6g} <= {s.gain_bound:g}"))
    failed = [c for c in checks if not c.passed]
    if not failed:
        status, reason = CERTIFIED, None
    elif all(c.name == "covers" for c in failed):
        status = NOT_COVERED
        reason = (f"the design does not cover the plant: gamma = {gamma:.6g} is below the "
                  f"Lipschitz bound {bound:.6g} of {which}")
    else:
        status = CHECK_FAILED
        reason = "the solver's answer fails the check: " + "; ".join(c.detail for c in failed)
    variables = {name: getattr(v, name) for name in ("P", "X", "N", "Y", "eps", "tau")
                 if getattr(v, name) is not None and not (name == "eps" and mu is None)}
    return Design(s, status, reason, L=gain, variables=variables, gamma=gamma, mu=mu,
                  eigenvalues=eigenvalues, lmi_max_eigenvalue=lmi_max,
                  hinf_disturbance=hinf_d, hinf_fault=hinf_f, hminus_fault=hminus,
                  hminus_band=band, hminus_at=at, checks=tuple(checks), **common)
