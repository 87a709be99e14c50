"""Lipschitz H-infinity observer synthesis: pose the LMI, solve it, check the answer.

:func:`design` takes the numeric plant (:class:`~bgc.synthesis.lmi.PlantData`) and the
settings of the model's ``observer`` section and returns a :class:`Design`: the gain ``L``,
the decision values under their paper names, the solver's statuses and the independent
checks. A design is *certified* only when every check passes; otherwise ``status`` and
``reason`` say why in words. Nothing here raises for a plant that has no solution: that is a
result, reported with exit status 3 by the command line.

The LMI is posed and solved on the plant in balanced coordinates
(:func:`bgc.synthesis.scaling.balance`: an exact power-of-two congruence of the same LMI, so
gamma, mu and the verdict are the user's), the gain is mapped back, ``L = Tx Ls Ty^-1``, and
the checks run from the user's ``L`` (:func:`_checked` says how). A certified design is then,
by default, given the gain of least norm for the same LMI (:func:`_least_norm`), and for a
model with ``detection.dt`` the figure ``max|eig(A - L C)| * dt`` (:func:`_sampled`).

Strict inequalities ``M < 0`` are posed as ``M <= -delta I`` and ``P > 0`` as
``P >= delta I`` with ``delta = settings.strictness``; the check then asks the numeric
matrix's largest eigenvalue to be negative, with no tolerance (delta applies in the balanced
coordinates). When the solver's answer misses
only by round-off (the LMI or P check fails), the problem is solved again with delta times
:data:`RETRY_FACTOR` (at most :data:`RETRIES` times); the delta used is reported.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import farkas
from . import lmi as forms
from .lti import Mode, hinf_norm, sigma_min_band, unobservable_modes
from .scaling import Scaling, balance
from .threads import one_blas_thread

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
#: The eliminated route poses its LMIs with the margin ELIM_FACTOR * delta, so that the
#: recovered gain can make the full LMI < -(ELIM_FACTOR - 1) delta I (exact arithmetic).
ELIM_FACTOR = 2.0
#: The eliminated route's infeasibility certificate is checked only for eliminated problems
#: of at most this many variables (svec P and the scalars: the dilated form at n = 40 has
#: 823, n = 80 has 3,242, n = 83 3,488); above, the full route decides. The check's
#: Gauss-Newton steps on the eliminated system grow as about the sixth power of n, their
#: Jacobian (variables times the entries of the factors) as the fourth: the dilated form's
#: verdict at n = 80 took 126 s (benchmarks/observer_synthesis.py --n 80 --forms dilated;
#: about 70 s of it the check and 5.7 GB at its peak, in a scratch run), where the full
#: route is not posed to Clarabel (max_lmi_rows) and picos + CVXOPT had no verdict after
#: 900 s.
CERTIFY_MAX_VARIABLES = 3500
#: Relative slack of the check ``||G_d||_inf <= mu``.
NORM_RTOL = 1e-6
#: A sampled detector is warned about when max|eig(A - L C)| * dt exceeds this: the fastest
#: observer mode then moves by more than 1 - exp(-0.5) = 39 % within one sample, and the
#: linear interpolation of phi(x_hat) and y over the step is no longer a small perturbation of the
#: continuous error system the LMI certifies (docs/observer.md).
SAMPLED_LIMIT = 0.5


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
    #: For the P found, replace the gain by the one of least norm (in the balanced
    #: coordinates) that still satisfies the LMI, when it certifies.
    least_norm: bool = True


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
    #: The balanced coordinates the LMI was posed in.
    scaling: Scaling | None = None
    #: The least-norm step: ``applied``, the norms before and after (``||L||_2`` in the
    #: user's units, ``||Ls||_2`` in the balanced coordinates), why it was not applied.
    least_norm: dict[str, Any] = field(default_factory=dict)
    least_norm_seconds: float = 0.0
    #: ``{"dt": ..., "max_abs_eig_dt": ...}`` for a model with ``detection.dt``.
    sampling: dict[str, float] | None = None
    warnings: tuple[str, ...] = ()

    @property
    def certified(self) -> bool:
        return self.status == CERTIFIED


def printed_reason(beta: float) -> str:
    """Why (30) as printed has no solution, in words (ERRATA 13)."""
    return (
        f"the printed LMI (30) cannot hold: its (1,1) block C^T C + 2*beta*P (beta = {beta:g})"
        " is positive definite for every P > 0, and a negative definite matrix has negative"
        " definite diagonal blocks (ERRATA 13; use form 'dilated', the repaired"
        " projection-lemma form)"
    )


@one_blas_thread
def design(plant: forms.PlantData, settings: Settings, dt: float | None = None) -> Design:
    """Synthesise and check the observer gain.

    Parameters
    ----------
    plant : PlantData
        The plant in the user's units.
    settings : Settings
    dt : float, optional
        The detection sample time (``detection.dt``): the design reports
        ``max|eig(A - L C)| * dt`` and warns when it exceeds :data:`SAMPLED_LIMIT`.

    Returns
    -------
    Design
        ``status`` is :data:`CERTIFIED` when the LMI was solved and every check passed.
    """
    s = settings
    bound = plant.psi_lipschitz if s.form == "structured" else plant.lipschitz
    scaled, scaling = balance(plant)
    undetectable = unobservable_modes(scaled.A, scaled.C)
    slow = [m for m in undetectable if m.eigenvalue.real >= -s.beta]
    if slow:
        worst = slow[0].eigenvalue
        kind = "not detectable" if worst.real >= 0 else f"decay rate beta = {s.beta:g} unreachable"
        return Design(
            s,
            UNDETECTABLE,
            f"(A, C) is {kind}: the mode {_complex(worst)} is not "
            f"seen by the outputs (PBH test), so no gain L moves it",
            lipschitz=bound,
            unobservable=undetectable,
            scaling=scaling,
        )
    fixed_gamma = s.objective == "min-mu"
    if fixed_gamma and not math.isfinite(bound):
        return Design(
            s,
            NOT_LIPSCHITZ,
            "phi is not Lipschitz in x (over the operating region, "
            "or globally when none is declared), so min-mu has no gamma to fix "
            "(declare an operating region with observer.ranges and observer.region, "
            "or use objective 'paper')",
            lipschitz=bound,
            unobservable=undetectable,
            scaling=scaling,
        )
    gamma_value = bound * (1 + s.margin) if fixed_gamma else None
    nonlinear = not (fixed_gamma and bound == 0) and plant.G.shape[1] > 0
    rows = forms.lmi_rows(
        s.form, plant, fixed_gamma, nonlinear, s.form == "structured" and fixed_gamma and nonlinear
    )
    context = _Context(plant, scaled, scaling, s, nonlinear)
    fast = _eliminated_route(context, gamma_value, undetectable, bound)
    if fast is not None:  # the gain eliminated (synthesis/eliminated.py): certified, or
        result, values, delta = fast  # infeasible with a verified certificate
        if s.least_norm and values is not None:
            result = _least_norm(context, result, values, delta)
        return _sampled(_with_figures(context, result), dt)
    if s.solver == "clarabel" and rows > s.max_lmi_rows:  # the full LMI, too large
        triangle = rows * (rows + 1) // 2
        return Design(
            s,
            TOO_LARGE,
            f"the {s.form} LMI has {rows} rows, more than "
            f"observer.max_lmi_rows = {s.max_lmi_rows}, and the gain could not be "
            f"eliminated: Clarabel's interior-point step would factor a dense block of "
            f"{triangle}^2 doubles (about {8 * triangle**2 / 1e9:.3g} GB, "
            f"{triangle**3 / 3e12:.3g} TFLOP per iteration); use the structured form, a "
            f"smaller model, or raise max_lmi_rows",
            lipschitz=bound,
            unobservable=undetectable,
            scaling=scaling,
        )
    result, solution = _solve_and_check(context, gamma_value, undetectable, bound)
    if result.certified and s.least_norm and solution is not None:
        result = _least_norm(context, result, *solution)
    return _sampled(_with_figures(context, result), dt)


@dataclass(frozen=True)
class _Context:
    """What every step of a design reads: the plant in both coordinates, the settings."""

    plant: forms.PlantData
    scaled: forms.PlantData
    scaling: Scaling
    settings: Settings
    nonlinear: bool


def _solve_and_check(
    c: _Context, gamma_value: float | None, undetectable: tuple[Mode, ...], bound: float
) -> tuple[Design, tuple[forms.Values, float] | None]:
    """Pose, solve and check, with the strictness retries; the design and, when it is
    certified, its values in balanced coordinates and the delta used."""
    s = c.settings
    seconds = 0.0
    result = None
    for attempt in range(RETRIES + 1):
        strictness = s.strictness * RETRY_FACTOR**attempt
        problem, values = _pose(c.scaled, s, gamma_value, c.nonlinear, strictness)
        outcome = _solve(problem, s.solver)
        seconds += outcome.wall_time
        info = getattr(outcome.solution, "info", None) or {}
        solver = {
            "name": outcome.backend,
            "route": "full",
            "problem_status": outcome.problem_status,
            "backend_status": info.get("clarabel_status"),
            "primal_status": outcome.primal_status,
            "dual_status": outcome.dual_status,
            "strictness_used": strictness,
            "attempts": attempt + 1,
            "certificate": None,
            "wall_s": seconds,
            "search_s": outcome.search_time,
        }
        common = dict(
            lipschitz=bound,
            unobservable=undetectable,
            solver=solver,
            solve_seconds=seconds,
            scaling=c.scaling,
        )
        if not outcome.optimal:
            claimed = outcome.error is None and (
                outcome.problem_status == "infeasible"
                or solver["backend_status"] == "AlmostPrimalInfeasible"
            )
            # An answer without an optimality claim is still a certificate if it passes
            # every check (the checks do not depend on the solver's claims).
            iterate = _iterate(values) if not claimed and outcome.error is None else None
            if iterate is not None:
                checked = _checked(c, iterate, common)
                if checked.certified:
                    return checked, (iterate, strictness)
            # infeasible only with a Farkas certificate that passes bgc's own check (of the
            # balanced system that was solved: an exact congruence of the user's)
            proof = _infeasibility_proof(
                c.scaled, s, gamma_value, c.nonlinear, problem, outcome, c.plant
            )
            solver["certificate"] = proof.record()
            reason = _no_solution_reason(
                c.plant, s, outcome, gamma_value, solver["backend_status"], proof
            )
            if proof.verified:
                return Design(s, INFEASIBLE, reason, **common), None
            if result is not None and attempt:
                return result, None
            return Design(s, SOLVER_FAILED, reason, **common), None
        numbers = _numbers(values)
        result = _checked(c, numbers, common)
        numerical = {"lmi", "P"}
        if result.certified:
            return result, (numbers, strictness)
        if not all(check.name in numerical for check in result.checks if not check.passed):
            return result, None
    assert result is not None
    return result, None


# --- the route with the gain eliminated (projection lemma) ---------------------------------


def _eliminated_route(
    c: _Context, gamma_value: float | None, undetectable: tuple[Mode, ...], bound: float
) -> tuple[Design, forms.Values | None, float] | None:
    """A certified design from the eliminated LMI (:mod:`bgc.synthesis.eliminated`), its
    values in balanced coordinates and the delta used; None when there is none.

    The eliminated LMIs are posed on the balanced plant ``c.scaled`` with the weights that
    :func:`bgc.synthesis.lmi.lmi` writes there (``W_x = Tx^2``, ``W_y = Ty^2``, ``W_d =
    Td^2``; psi's blocks unweighted, ``Hs = H Tx`` already carries the scale), so they are
    the projection lemma's conditions for the very LMI the full route poses (its ``p`` row
    differs by the congruence ``diag(Tx)``, which changes no sign). The gain recovered in
    closed form goes through :func:`_checked`, the full route's checks in the user's units,
    with the same strictness retries. An infeasible eliminated problem gives an
    ``infeasible`` design only when CVXOPT's Farkas vector, mapped to the full LMI, passes
    bgc's own check (:func:`_eliminated_infeasible`). Anything else (a form or setting the
    elimination does not cover, an undecided solve, a certificate that does not verify, a
    failed check) returns None: the full LMI is then posed and decides, with its verified
    Farkas certificates.
    """
    from . import eliminated

    s = c.settings
    if not eliminated.ENABLED or s.form not in eliminated.FORMS or s.gain_bound is not None:
        return None
    structure = _structure(c, gamma_value)
    if gamma_value is None and "gamma" not in structure.scalars:
        return None  # gamma enters nowhere: the full problem reports it unbounded
    problem = eliminated.eliminate(structure, c.scaled.n)
    if not problem.solvable():
        return None
    seconds = 0.0
    for attempt in range(RETRIES + 1):
        strictness = s.strictness * RETRY_FACTOR**attempt
        bounds = {"eps": 0.0, "gamma": 0.0, "tau": strictness}
        # the margin 2 delta on the bases leaves room for a gain with the full LMI
        # < -delta I (eliminated.recover_gain, in exact arithmetic): the full route's margin
        found = eliminated.solve(
            problem, {"eps": 1.0, "gamma": -1.0}, ELIM_FACTOR * strictness, bounds
        )
        seconds += found.seconds
        if found.status == "primal infeasible":
            return _eliminated_infeasible(
                c, structure, problem, found, gamma_value, seconds, bound, undetectable
            )
        if found.status != "optimal" or found.P is None:
            return None
        start = time.perf_counter()
        try:
            K, _ = eliminated.recover_gain(
                structure, found.P, found.scalars, (ELIM_FACTOR - 1) * strictness
            )
        except np.linalg.LinAlgError:
            return None
        gain_seconds = time.perf_counter() - start
        solver: dict[str, Any] = {
            "name": "cvxopt",
            "route": "eliminated",
            "problem_status": "feasible",
            "backend_status": found.status,
            "primal_status": "optimal",
            "dual_status": "optimal",
            "strictness_used": strictness,
            "attempts": attempt + 1,
            "certificate": None,
            "variables": problem.variables,
            "kkt": found.extra.get("kkt"),
            "wall_s": seconds,
            "search_s": 0.0,
            "gain_s": gain_seconds,
        }
        common: dict[str, Any] = dict(
            lipschitz=bound,
            unobservable=undetectable,
            solver=solver,
            solve_seconds=seconds,
            scaling=c.scaling,
        )
        values = eliminated.values_of(structure, found.P, found.scalars, K, gamma_value)
        result = _checked(c, values, common)
        if result.certified:
            return result, values, strictness
        if not all(check.name in ("lmi", "P") for check in result.checks if not check.passed):
            return None
    return None


def _eliminated_infeasible(
    c: _Context,
    structure: Any,
    problem: Any,
    found: Any,
    gamma_value: float | None,
    seconds: float,
    bound: float,
    undetectable: tuple[Mode, ...],
) -> tuple[Design, None, float] | None:
    """An ``infeasible`` design when CVXOPT's Farkas vector of the eliminated LMIs, verified
    on them and mapped to the full LMI, is a verified certificate of the full system; None
    otherwise.

    1. The duals ``Z_b`` of the eliminated LMIs ``W_b^T S(x) W_b <= 0``, of ``P >= delta I``
       and of the scalars' bounds are checked by :func:`bgc.synthesis.farkas.verify` on the
       eliminated system without delta (:func:`bgc.synthesis.eliminated.farkas_system`: svec
       P and the scalars, 823 variables for the dilated form at n = 40 where the full system
       has 2,501). That gives factors ``Z_b = V_b V_b^T`` meeting its equalities to
       round-off.
    2. They are mapped to the full system (:func:`bgc.synthesis.farkas.lmi_system`, the
       margin-free strict LMI the full route poses): ``V_S = [W_1 V_1, W_2 V_2]``
       (:func:`bgc.synthesis.eliminated.lifted`) and ``V_M = T V_S`` with ``T`` the identity
       but ``Tx`` on the ``p`` row (``S = T M T`` for the balanced full matrix ``M``), ``P``'s
       and the scalars' factors unchanged.
    3. :func:`bgc.synthesis.farkas.measure` measures ``Z = V V^T`` on the full system as it
       is, with its rigorous round-off bounds, and decides. No step of the argument rests on
       the projection lemma or on the bases: ``Z_M = V_M V_M^T`` is positive semidefinite by
       construction, and its residuals on the gain variables, ``2 Gamma^T Z_S Lambda^T`` in
       exact arithmetic, of the order of ``u`` since ``W_G^T Gamma`` and ``Lambda W_L`` are
       zero to round-off, are computed and bounded like every other residual, as are those
       on ``P`` and the scalars (the eliminated ones, up to the rounding of ``W_b V_b``). So
       the record's margin, residual and radius are those of the full strict LMI, as for a
       certificate of the full route.
    """
    from . import eliminated

    s = c.settings
    if len(found.duals) != len(problem.bases) + 1:
        return None
    if problem.variables > CERTIFY_MAX_VARIABLES:
        return None
    began = time.perf_counter()
    bound_duals = found.extra.get("bound_duals", {})
    if any(name not in bound_duals for name in structure.scalars):
        return None
    reduced = eliminated.farkas_system(problem)
    candidate = [*found.duals, *(np.array([[bound_duals[name]]]) for name in structure.scalars)]
    source = "cvxopt's duals on the eliminated LMIs"
    first = farkas.verify(reduced, candidate, source)
    if not first.verified:
        return None
    count = len(problem.bases)
    diagonal = np.ones(structure.size)
    start = 0
    for name, size in structure.rows:
        if name == "p":
            diagonal[start : start + size] = c.scaled.scales()[0]
        start += size
    tau_free = "tau" in structure.scalars
    system = farkas.lmi_system(
        c.scaled, s.form, s.beta, s.lam, gamma_value, c.nonlinear, tau_free, None
    )
    if system.blocks[1].size != structure.size:
        return None
    of_scalar = dict(zip(structure.scalars, first.factors[count + 1 :], strict=True))
    if any(block.name not in of_scalar for block in system.blocks[2:]):
        return None
    factors = [
        first.factors[count],
        diagonal[:, None] * eliminated.lifted(problem, first.factors[:count]),
        *(of_scalar[block.name] for block in system.blocks[2:]),
    ]
    proof = farkas.measure(system, factors, source, first.dropped)
    if not proof.verified:
        return None
    seconds += time.perf_counter() - began
    solver: dict[str, Any] = {
        "name": "cvxopt",
        "route": "eliminated",
        "problem_status": "infeasible",
        "backend_status": found.status,
        "primal_status": "infeasible",
        "dual_status": "unknown",
        "strictness_used": s.strictness,
        "attempts": 1,
        "certificate": proof.record(),
        "variables": problem.variables,
        "kkt": found.extra.get("kkt"),
        "wall_s": seconds,
        "search_s": 0.0,
    }
    outcome = _Said(None, "cvxopt (the eliminated LMIs)", "infeasible", "infeasible")
    reason = _no_solution_reason(c.plant, s, outcome, gamma_value, None, proof)
    design = Design(
        s,
        INFEASIBLE,
        reason,
        lipschitz=bound,
        unobservable=undetectable,
        solver=solver,
        solve_seconds=seconds,
        scaling=c.scaling,
    )
    return design, None, s.strictness


@dataclass(frozen=True)
class _Said:
    """What :func:`_no_solution_reason` reads of a solve's outcome."""

    error: Exception | None
    backend: str
    problem_status: str
    primal_status: str


def _structure(c: _Context, gamma_value: float | None) -> Any:
    """The eliminated route's :class:`~bgc.synthesis.eliminated.Structure` of the balanced
    LMI (the weights ``W_x = Tx^2``, ``W_y = Ty^2``, ``W_d = Td^2``)."""
    from . import eliminated

    s = c.settings
    tx, ty, td = c.scaled.scales()
    weights = eliminated.Weights(x=np.diag(tx * tx), y=np.diag(ty * ty), d=np.diag(td * td))
    return eliminated.structure(s.form, c.scaled, s.beta, s.lam, gamma_value, c.nonlinear, weights)


def _complex(z: complex) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-12 else f"{z.real:.6g}{z.imag:+.6g}j"


def _gain_bound(problem: Any, plant: forms.PlantData, P: Any, Y: Any, bound: float) -> None:
    """``P >= I`` and ``||Y|| <= bound`` in the user's units, so ``||L|| <= bound``: in
    balanced coordinates ``Ps >= Tx^2`` and ``[[bound Tx^2, Ys], [Ys^T, bound Ty^2]] >= 0``
    (the congruence by ``diag(Tx, Ty)``)."""
    import picos

    tx, ty, _ = plant.scales()
    if not isinstance(P, np.ndarray):  # a fixed P (the least-norm step) already satisfies it
        problem += P >> np.diag(tx * tx)
    problem += picos.block([[bound * np.diag(tx * tx), Y], [Y.T, bound * np.diag(ty * ty)]]) >> 0


def _pose(
    plant: forms.PlantData, s: Settings, gamma_value: float | None, nonlinear: bool, delta: float
):
    """The LMI problem on ``plant`` (in balanced coordinates) and its variables."""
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
    matrix = forms.lmi(s.form, plant, values, s.beta, s.lam, forms.picos_mul, nonlinear, tau_free)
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
        _gain_bound(problem, plant, P, Y, s.gain_bound)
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
CLARABEL_SETTINGS: dict[str, Any] = {
    "chordal_decomposition_compact": False,
    "chordal_decomposition_complete_dual": True,
    "max_threads": 1,
}


def _solve(problem: Any, solver: str, **options: Any):
    from .clarabel_picos import ClarabelSolver, solve_safely

    backend = ClarabelSolver.with_settings(**CLARABEL_SETTINGS) if solver == "clarabel" else solver
    return solve_safely(problem, backend, **options)


#: picos options of the least-norm steps posed in picos and solved by CVXOPT. picos retries
#: a CVXOPT solve that ends undecided with CVXOPT's LDL KKT solver, which factors the whole
#: KKT system densely: on the full route's fixed-P step of the direct form at n = 80 (an LMI
#: of 243 rows, a KKT system of about 33,000) it ran for more than ten minutes, where the
#: same step had taken 8 s with Cholesky. The least-norm steps take Cholesky alone, as the
#: eliminated route's dense step does (:data:`bgc.synthesis.eliminated.GAIN_KKT_SOLVERS`);
#: an undecided answer is not used (the solve's gain stays).
LEAST_NORM_CVXOPT: dict[str, Any] = {"cvxopt_kktsolver": "chol"}


#: The scalar decision variables; the others are matrices, 1 x 1 ones included.
_SCALARS = ("gamma", "eps", "tau")


def _numbers(values: forms.Values) -> forms.Values:
    def number(name: str, v: Any) -> Any:
        if v is None or isinstance(v, float | int):
            return v
        if isinstance(v, np.ndarray):
            return v
        value = v.value
        return float(value) if name in _SCALARS else np.array(value, dtype=float).reshape(v.shape)

    return forms.Values(
        **{
            name: number(name, getattr(values, name))
            for name in ("P", "gamma", "eps", "X", "N", "Y", "tau")
        }
    )


def _iterate(values: forms.Values) -> forms.Values | None:
    """The solver's last iterate, when it left one in every variable."""
    try:
        numbers = _numbers(values)
    except (TypeError, ValueError, AttributeError):
        return None
    arrays = [getattr(numbers, k) for k in ("P", "X", "N", "Y") if getattr(numbers, k) is not None]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return None
    return numbers


def _infeasibility_proof(
    plant: forms.PlantData,
    s: Settings,
    gamma_value: float | None,
    nonlinear: bool,
    problem: Any,
    outcome: Any,
    user: forms.PlantData | None = None,
) -> farkas.Certificate:
    """A verified Farkas certificate of the strict LMI (without delta), or why there is none.

    ``plant`` is the plant the problem was posed on (balanced), ``user`` the same in the
    user's units. The candidates are the solver's duals (a Farkas certificate when it reports
    the problem infeasible) and then the auxiliary problem of
    :func:`bgc.synthesis.farkas.auxiliary`, on the balanced system (an exact congruence of the
    user's: a certificate of one proves the other); when neither verifies there, the auxiliary
    problem of the user's system (the check's radius is not invariant under a congruence, and
    some certificates verify only in one of the two coordinates).
    :func:`bgc.synthesis.farkas.verify` decides, whatever the solver said.
    """
    tau_free = s.form == "structured" and gamma_value is not None and nonlinear
    system = farkas.lmi_system(
        plant, s.form, s.beta, s.lam, gamma_value, nonlinear, tau_free, s.gain_bound
    )
    candidates = []
    duals = _duals(problem) if outcome.error is None else None
    if duals is not None:
        candidates.append((f"{outcome.backend}'s duals", duals))
    proof = farkas.certify(system, candidates)
    if proof.verified or user is None or user is plant:
        return proof
    again = farkas.certify(
        farkas.lmi_system(
            user, s.form, s.beta, s.lam, gamma_value, nonlinear, tau_free, s.gain_bound
        ),
        [],
    )
    return again if again.verified else proof


def _duals(problem: Any) -> list[np.ndarray] | None:
    """The dual values of the constraints in the order :func:`_pose` added them."""
    try:
        duals = [c.dual for c in problem.constraints.values()]
        if any(d is None for d in duals):
            return None
        return [np.atleast_2d(np.array(d, dtype=float)) for d in duals]
    except (TypeError, ValueError, AttributeError):
        return None


def _no_solution_reason(
    plant: forms.PlantData,
    s: Settings,
    outcome: Any,
    gamma_value: float | None,
    backend_status: str | None,
    proof: farkas.Certificate,
) -> str:
    if outcome.error is not None:
        said = (
            f"the solver {outcome.backend} failed ({type(outcome.error).__name__}: {outcome.error})"
        )
    elif backend_status == "AlmostPrimalInfeasible":
        said = (
            f"the solver {outcome.backend} finds the problem infeasible to reduced "
            f"accuracy ({backend_status})"
        )
    else:
        said = (
            f"the solver {outcome.backend} reports the problem {outcome.problem_status} "
            f"(primal {outcome.primal_status}" + (f", {backend_status})" if backend_status else ")")
        )
    if proof.verified:
        said += (
            f"; proven infeasible by a Farkas certificate ({proof.source}) that bgc checked"
            f" itself (margin {proof.margin:.3g}, radius {proof.radius:.3g})"
        )
    else:
        said += (
            f"; no certificate of infeasibility passes bgc's check ({proof.detail}), so "
            f"this is no proof: numerical trouble or bad scaling is as likely; try another "
            f"solver, rescaled units, a gain bound or other beta/lambda"
        )
    if s.form == "printed":
        return f"{printed_reason(s.beta)}; {said}"
    if s.form == "dilated" and gamma_value is not None and gamma_value >= 1 / s.lam - s.beta:
        return (
            f"{said}: gamma = {gamma_value:.6g} is at or above 1/lambda - beta = "
            f"{1 / s.lam - s.beta:.6g}, more than the dilated form can certify (ERRATA 14);"
            f" lower lambda or use the direct or structured form"
        )
    if gamma_value is not None:
        which = "psi" if s.form == "structured" else "phi"
        claim = "no gain gives" if proof.verified else "posed with"
        return (
            f"{said}: {claim} decay rate beta = {s.beta:g} with gamma = "
            f"{gamma_value:.6g} ({which}'s Lipschitz bound times 1 + {s.margin:g}) in the "
            f"{s.form} form"
        )
    return f"{said} in the {s.form} form"


def _gain(s: Settings, v: forms.Values) -> np.ndarray:
    """The gain in the coordinates of ``v``; raises LinAlgError for a singular X or P."""
    if s.form in ("printed", "dilated"):
        return np.linalg.solve(v.X.T, v.N)  # L = X^-T N
    return np.linalg.solve(v.P, v.Y)  # L = P^-1 Y


def _user_variables(c: _Context, v: forms.Values, mu: float | None) -> dict[str, Any]:
    """The decision values in the user's units: ``P = Tx^-1 Ps Tx^-1``, ``X`` alike,
    ``N = Tx^-1 Ns Ty^-1``, ``Y`` alike; the scalars as they are."""
    to_user = {
        "P": c.scaling.states_to_user,
        "X": c.scaling.states_to_user,
        "N": c.scaling.state_output_to_user,
        "Y": c.scaling.state_output_to_user,
    }
    variables = {}
    for name in ("P", "X", "N", "Y", "eps", "tau"):
        value = getattr(v, name)
        if value is None or (name == "eps" and mu is None):
            continue
        variables[name] = (
            to_user[name](np.asarray(value, dtype=float)) if name in to_user else value
        )
    return variables


def _checked(c: _Context, v: forms.Values, common: dict[str, Any]) -> Design:
    """Check the values ``v`` (balanced coordinates) of a solution.

    The gain is mapped to the user's units, ``L = Tx Ls Ty^-1``, and everything is computed
    from the user's ``L`` and plant. The eigenvalue computations run on the balanced
    realisation: the LMI matrix is ``T^T M T`` for the user's matrix ``M`` and P is ``Tx P
    Tx`` (congruences: Sylvester's law keeps the signs of the eigenvalues), ``A - L C`` is
    taken as ``Tx^-1 (A - L C) Tx`` (a similarity: the same eigenvalues) and the transfer
    functions from d and f to e_y are the user's, realised with the state ``Tx^-1 e``.
    The scalings are powers of two, so these transformations are exact.
    """
    s, scaling = c.settings, c.scaling
    which_gain = "X" if s.form in ("printed", "dilated") else "P"
    try:
        balanced_gain = _gain(s, v)
    except np.linalg.LinAlgError as exc:
        return Design(
            s,
            SOLVER_FAILED,
            f"the gain cannot be recovered from the solver's "
            f"answer: {which_gain} is singular (numpy: {exc}); no certificate",
            **common,
        )
    if not np.all(np.isfinite(balanced_gain)):
        return Design(
            s,
            SOLVER_FAILED,
            f"the gain recovered from the solver's answer is not "
            f"finite ({which_gain} is numerically singular); no certificate",
            **common,
        )
    gain = scaling.gain_to_user(balanced_gain)
    try:
        return _checks(c, v, gain, common)
    except np.linalg.LinAlgError as exc:  # an eigensolver that does not converge
        return Design(
            s,
            SOLVER_FAILED,
            f"a check of the solver's answer failed in linear "
            f"algebra (numpy: {exc}); no certificate",
            L=gain,
            **common,
        )


def _checks(c: _Context, v: forms.Values, gain: np.ndarray, common: dict[str, Any]) -> Design:
    s, plant, scaled = c.settings, c.plant, c.scaled
    tau_free = v.tau is not None
    matrix = forms.assemble(
        forms.lmi(s.form, scaled, v, s.beta, s.lam, forms.numpy_mul, c.nonlinear, tau_free), "numpy"
    )
    lmi_max = float(np.linalg.eigvalsh(matrix).max())
    p_min = float(np.linalg.eigvalsh((v.P + v.P.T) / 2).min())
    a_cl, b_d, c_s = _error_system(c, gain, plant.D1, plant.D2)
    eigenvalues = np.linalg.eigvals(a_cl)
    eigenvalues = eigenvalues[np.lexsort((eigenvalues.imag, eigenvalues.real))]
    abscissa = float(eigenvalues.real.max())
    gamma = float(v.gamma)
    mu = math.sqrt(max(float(v.eps), 0.0)) if plant.disturbances else None
    stable = abscissa < 0
    hinf_d = hinf_norm(a_cl, b_d, c_s, plant.D2) if stable else None
    bound = common["lipschitz"]
    checks = [
        Check(
            "lmi",
            lmi_max < 0,
            f"largest eigenvalue of the LMI matrix at the solution, in "
            f"balanced coordinates (congruent to the user's): "
            f"{lmi_max:.6g}",
        ),
        Check(
            "P",
            p_min > 0,
            f"smallest eigenvalue of P in balanced coordinates (Tx P Tx): {p_min:.6g}",
        ),
        Check(
            "decay",
            abscissa < -s.beta,
            f"largest real part of eig(A - L C): {abscissa:.6g} (needs < -beta = {-s.beta:g})",
        ),
    ]
    if mu is not None and hinf_d is not None:
        checks.append(
            Check(
                "hinf",
                hinf_d <= mu * (1 + NORM_RTOL),
                f"H-infinity norm d -> e_y of the linear error system "
                f"{hinf_d:.6g} <= mu = {mu:.6g}",
            )
        )
    which = "psi" if s.form == "structured" else "phi"
    checks.append(
        Check(
            "covers",
            gamma >= bound,
            f"gamma = {gamma:.6g} >= Lipschitz bound of {which} {bound:.6g}",
        )
    )
    if s.gain_bound is not None:
        norm = float(np.linalg.norm(gain, 2))
        checks.append(
            Check(
                "gain",
                norm <= s.gain_bound * (1 + NORM_RTOL),
                f"||L|| = {norm:.6g} <= {s.gain_bound:g}",
            )
        )
    failed = [check for check in checks if not check.passed]
    if not failed:
        status, reason = CERTIFIED, None
    elif all(check.name == "covers" for check in failed):
        status = NOT_COVERED
        reason = (
            f"the design does not cover the plant: gamma = {gamma:.6g} is below the "
            f"Lipschitz bound {bound:.6g} of {which}"
        )
    else:
        status = CHECK_FAILED
        reason = "the solver's answer fails the check: " + "; ".join(
            check.detail for check in failed
        )
    return Design(
        s,
        status,
        reason,
        L=gain,
        variables=_user_variables(c, v, mu),
        gamma=gamma,
        mu=mu,
        eigenvalues=eigenvalues,
        lmi_max_eigenvalue=lmi_max,
        hinf_disturbance=hinf_d,
        checks=tuple(checks),
        **common,
    )


def _error_system(
    c: _Context, gain: np.ndarray, inputs: np.ndarray, feedthrough: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A - L C, B - L D, C)`` of the linear error system from an input with columns
    ``B`` (state) and ``D`` (output) to e_y, in the user's ``L`` and plant, realised with the
    balanced state ``Tx^-1 e`` (:func:`_checked`)."""
    plant, tx = c.plant, c.scaling.tx
    a_cl = (plant.A - gain @ plant.C) / tx[:, None] * tx[None, :]
    return a_cl, (inputs - gain @ feedthrough) / tx[:, None], plant.C * tx[None, :]


def _with_figures(c: _Context, found: Design) -> Design:
    """``found`` with its fault-sensitivity figures: the H-infinity norm f -> e_y and the
    H-minus index over the band (``hinf_fault``, ``hminus_*``; reported, not checked).

    They are computed once, for the design :func:`design` returns, not for each answer the
    checks and the least-norm step weigh (about half the time of the checks at n = 20), on
    the balanced realisation of :func:`_checked` (the user's transfer function from f to
    e_y). A design without a gain, or whose ``A - L C`` is not Hurwitz, has none."""
    if found.L is None or found.eigenvalues is None or not found.eigenvalues.size:
        return found
    if not float(found.eigenvalues.real.max()) < 0:
        return found
    s, plant = c.settings, c.plant
    a_cl, b_f, c_s = _error_system(c, found.L, plant.Q1, plant.Q2)
    band = s.band if s.band is not None else float(np.abs(found.eigenvalues).min())
    try:
        hinf_f = hinf_norm(a_cl, b_f, c_s, plant.Q2)
        hminus, at = sigma_min_band(a_cl, b_f, c_s, plant.Q2, band)
    except np.linalg.LinAlgError as exc:  # an eigensolver that does not converge
        return replace(
            found,
            warnings=(
                *found.warnings,
                f"the fault-sensitivity figures could not be computed (numpy: {exc})",
            ),
        )
    return replace(found, hinf_fault=hinf_f, hminus_fault=hminus, hminus_band=band, hminus_at=at)


def carried(found: Design) -> dict[str, Any]:
    """What a design derived from ``found`` for the same plant (the least-norm steps) carries
    over unchanged: the Lipschitz bound, the unobservable modes, the solver record, the solve's
    seconds and the scaling (the ``common`` fields of :func:`_checked`)."""
    return dict(
        lipschitz=found.lipschitz,
        unobservable=found.unobservable,
        solver=found.solver,
        solve_seconds=found.solve_seconds,
        scaling=found.scaling,
    )


def _norm(matrix: np.ndarray) -> float:
    return float(np.linalg.norm(matrix, 2)) if matrix.size else 0.0


def _least_norm(c: _Context, found: Design, v: forms.Values, delta: float) -> Design:
    """A gain of small norm for the same LMI, gamma, and a mu no larger than found.

    Two small convex problems in balanced coordinates (where the states are of comparable
    size, so the norm means the speed of the observer rather than the size of the entries in
    the largest unit), each checked like any answer; the certified gain of least balanced
    norm ``||Ls||_2`` among the found one and theirs is used:

    1. *normalised*: P free with ``Ps >= I`` (``Xs + Xs^T >= 2 I`` for the printed and
       dilated forms), gamma fixed, ``eps <= `` the eps found, minimise ``k`` with ``||Ys||
       <= k`` (``||Ns|| <= k``), which bounds ``||Ls|| = ||Ps^-1 Ys|| <= k``. The LMI has
       constant terms (``Cs^T Ty^2 Cs``) that a small P must beat with a large gain; this step
       weights them by a free ``sigma > 0`` and maps its answer back to ``z / sigma``
       (:func:`_normalised_step`), which lets P grow instead.
    2. *fixed P*: P (and X), gamma and eps fixed at the best values so far, the gain ``Ls``
       free (``Ys = Ps Ls``, ``Ns = Xs^T Ls``; tau free), minimise ``t`` with ``||Ls|| <= t``,
       the LMI equilibrated and the variables scaled (:func:`_fixed_p_picos`,
       :func:`bgc.synthesis.eliminated.least_norm_gain`).

    The normalised step keeps the LMI ``<= -delta I`` with the delta of the solve (``<=
    -delta / sigma I`` once mapped back), the fixed-P step the margin of
    :func:`_fixed_p_margin` (relative to its matrix's size, at most half the margin the found
    matrix reaches, so that the found gain is inside). The normalised step runs for
    feasibility problems (no disturbances) and the ``paper`` objective; at min-mu's optimum
    with disturbances P is pinned by eps, and the step, as large as the solve, gained nothing
    measurable (benchmarks/observer_least_norm.py). The fixed-P step is a small dense SDP
    solved by CVXOPT directly, picos its fallback (:func:`_fixed_p_step`).
    """
    began = time.perf_counter()
    s = c.settings
    assert found.L is not None
    common = carried(found)
    best, best_values = found, v
    steps: dict[str, str] = {}
    # with disturbances, min-mu's optimum pins P (eps may not grow), so the normalised step
    # has next to no freedom and costs as much as the solve: only the fixed-P step runs
    chain = (
        (("normalised", _normalised_step), ("fixed_p", _fixed_p_step))
        if not c.plant.disturbances or s.objective != "min-mu"
        else (("fixed_p", _fixed_p_step),)
    )
    routes: dict[str, str] = {}
    for name, step in chain:
        starts = [(name, best, best_values)]
        if name == "fixed_p" and best is not found:
            # from the normalised step's P and from the solve's: neither P is better for
            # every plant (the dilated form at n = 20, benchmarks/observer_least_norm.py)
            starts.append(("fixed_p_solve", found, v))
        for key, start, start_values in starts:
            try:
                candidate, values, said, routes[key], earlier = step(
                    c, start, start_values, delta, common
                )
            except (TypeError, ValueError, AttributeError, np.linalg.LinAlgError) as exc:
                candidate, values, said = None, None, f"failed ({type(exc).__name__}: {exc})"
                routes[key], earlier = "picos", None
            if candidate is not None and candidate.L is not None and candidate.certified:
                if _norm(c.scaling.gain_to_balanced(candidate.L)) < _norm(
                    c.scaling.gain_to_balanced(best.L)  # type: ignore[arg-type]
                ):
                    best, best_values = candidate, values
                    said = "applied"
                else:
                    said = "certified, not smaller"
            elif candidate is not None:
                said = f"does not certify ({candidate.status}: {candidate.reason})"
            steps[key] = (
                said if earlier is None else f"{said}; the dense CVXOPT step before: {earlier}"
            )
    assert best.L is not None
    record = {
        "applied": best is not found,
        "norm_solved": _norm(found.L),
        "balanced_norm_solved": _norm(c.scaling.gain_to_balanced(found.L)),
        "norm": _norm(best.L),
        "balanced_norm": _norm(c.scaling.gain_to_balanced(best.L)),
        "steps": steps,
        "routes": routes,
    }
    return replace(best, least_norm=record, least_norm_seconds=time.perf_counter() - began)


def _norm_block(picos: Any, t: Any, gain: Any, n: int, p: int) -> Any:
    """``[[t I, G], [G^T, t I]] >= 0``, i.e. ``||G||_2 <= t``."""
    return picos.block([[t * np.eye(n), gain], [gain.T, t * np.eye(p)]]) >> 0


def _normalised_step(
    c: _Context, found: Design, v: forms.Values, delta: float, common: dict[str, Any]
):
    """The normalised step: P free with ``Ps >= I`` (``Xs + Xs^T >= 2 I``), minimise ``k``
    with ``||Ys|| <= k`` (``||Ns|| <= k``), the LMI's constant terms weighted by a free
    ``sigma > 0``.

    Every term of the LMI at fixed gamma is linear in the decision values ``z = (P, Y | X, N,
    eps, tau)`` but the constants ``M(0)`` (``Cs^T Ty^2 Cs``, ``D2s^T Ty^2 D2s``, a fixed
    gamma's ``gamma^2 Tx^2``, the ``-I`` of the Schur rows): ``M(z) = M_z(z) + M(0)``. So
    ``sigma M(z / sigma) = M_z(z) + sigma M(0)``, an LMI in ``(z, sigma)``, and a solution
    ``z`` maps back to ``z / sigma`` with the same gain ``Ls = Ps^-1 Ys`` (``Xs^-T Ns``) and
    ``M(z / sigma) <= -delta / sigma I``. Without ``sigma`` (``sigma = 1``) the constants pin
    the scale of P: ``He(Ys Cs) >= Cs^T Ty^2 Cs`` asks ``||Ys||`` of the size of the
    largest output weight whatever P is (7e9 on the SI hydraulic cylinder, whose least
    certified balanced gain is below 1e3), and constants ten orders above the rest of the
    matrix made the interior point call the problem infeasible. ``sigma`` enters as ``s =
    sigma m0`` (``m0`` the largest entry of ``M(0)``) with ``s >= min(delta, m0)``, so its
    coefficient is of size 1; an upper bound ``s <= m0`` would keep ``sigma <= 1``, but such
    a bound, ten orders above the other data, again made Clarabel claim infeasibility in its
    first iteration, and the map back only needs ``sigma > 0``. eps (with disturbances)
    enters as ``sigma eps``: ``0 <= eps_s <= sigma eps_found``. The gain bound
    (``gain_bound``) is a condition on the ratio ``Ps^-1 Ys`` and holds for ``z`` as for
    ``z / sigma``.
    """
    import picos

    s, scaled = c.settings, c.scaled
    n, p, k = scaled.n, scaled.outputs, scaled.disturbances
    P = picos.SymmetricVariable("P", n)
    eps: Any = picos.RealVariable("eps") if k else 0.0
    tau = picos.RealVariable("tau") if v.tau is not None else None
    bound = picos.RealVariable("k")
    problem = picos.Problem()
    if s.form in ("printed", "dilated"):
        X, N = picos.RealVariable("X", (n, n)), picos.RealVariable("N", (n, p))
        values = forms.Values(P=P, gamma=float(v.gamma), eps=eps, X=X, N=N)
        zero = forms.Values(
            P=np.zeros((n, n)),
            gamma=float(v.gamma),
            eps=0.0,
            X=np.zeros((n, n)),
            N=np.zeros((n, p)),
        )
        problem += X + X.T >> 2 * np.eye(n)  # sigma_min(X) >= 1: ||X^-T N|| <= ||N||
        problem += _norm_block(picos, bound, N, n, p)
    else:
        Y = picos.RealVariable("Y", (n, p))
        values = forms.Values(P=P, gamma=float(v.gamma), eps=eps, Y=Y, tau=tau)
        zero = forms.Values(
            P=np.zeros((n, n)),
            gamma=float(v.gamma),
            eps=0.0,
            Y=np.zeros((n, p)),
            tau=None if tau is None else 0.0,
        )
        problem += P >> np.eye(n)  # ||P^-1 Y|| <= ||Y||
        problem += _norm_block(picos, bound, Y, n, p)
        if s.gain_bound is not None:
            _gain_bound(problem, scaled, P, Y, s.gain_bound)
    tau_free = tau is not None
    matrix = forms.assemble(
        forms.lmi(s.form, scaled, values, s.beta, s.lam, forms.picos_mul, c.nonlinear, tau_free),
        "picos",
    )
    constant = forms.assemble(
        forms.lmi(s.form, scaled, zero, s.beta, s.lam, forms.numpy_mul, c.nonlinear, tau_free),
        "numpy",
    )
    size = constant.shape[0]
    m0 = float(np.abs(constant).max())
    weight: Any = None
    if m0 > 0:
        weight = picos.RealVariable("sigma_m0")
        matrix = matrix - constant + weight * (constant / m0)
        problem += weight >= min(delta, m0)
    problem += P >> delta * np.eye(n)
    problem += matrix << -delta * np.eye(size)
    if k:
        problem += eps >= 0
        problem += eps <= (float(v.eps) / m0) * weight if weight is not None else float(v.eps)
    if tau is not None:
        problem += tau >= delta
    problem.minimize = bound

    def mapped_back(numbers: forms.Values) -> forms.Values:
        sigma = 1.0 if weight is None else float(weight.value) / m0
        if not (math.isfinite(sigma) and sigma > 0):
            raise ValueError(f"the weight of the constants sigma = {sigma:g} is not positive")

        def unscaled(value: Any) -> Any:
            return None if value is None else value / sigma

        return replace(
            numbers,
            **{name: unscaled(getattr(numbers, name)) for name in ("P", "X", "N", "Y", "tau")},
            eps=numbers.eps / sigma if k else numbers.eps,
        )

    return (*_solved_step(c, problem, values, common, mapped_back), "picos", None)


def _fixed_p_step(
    c: _Context, found: Design, v: forms.Values, delta: float, common: dict[str, Any]
):
    """The fixed-P step: the small dense SDP in the gain alone (:func:`_fixed_p_cvxopt`)
    first; the same problem posed in picos (:func:`_fixed_p_picos`) when that gives no
    certified gain. Returns the checked design, its values, what happened and the route
    (``"cvxopt"`` or ``"picos"``), and, when picos ran after the dense step, what that gave.
    """
    from . import eliminated

    earlier = None
    if eliminated.ENABLED and c.settings.form in eliminated.FORMS:
        try:
            candidate, values, earlier = _fixed_p_cvxopt(c, found, v, delta, common)
        except (ValueError, np.linalg.LinAlgError) as exc:
            candidate, values, earlier = None, None, f"failed ({type(exc).__name__}: {exc})"
        if candidate is not None and candidate.certified:
            return candidate, values, earlier, "cvxopt", None
        if candidate is not None:
            earlier = f"does not certify ({candidate.status}: {candidate.reason})"
    return (*_fixed_p_picos(c, found, v, delta, common), "picos", earlier)


def _fixed_p_cvxopt(
    c: _Context, found: Design, v: forms.Values, delta: float, common: dict[str, Any]
):
    """The fixed-P step on the eliminated route's structure: P (X), gamma and eps fixed, the
    full LMI ``M0 + He(U Ls V) (+ tau F_tau) <= -margin I`` is affine in the gain ``Ls``
    (:func:`bgc.synthesis.eliminated.gain_map`), a dense SDP in ``n p + 1`` (``+ tau``)
    variables solved by CVXOPT directly (:func:`bgc.synthesis.eliminated.least_norm_gain`).
    The margin is :func:`_fixed_p_margin`'s: relative to ``M0``'s size, at most half the
    one the found gain reaches on that matrix."""
    from . import eliminated

    s, scaled = c.settings, c.scaled
    if s.gain_bound is not None and s.form == "dilated":
        return None, None, "not posed (a gain bound in the dilated form)"
    gamma_value = float(v.gamma) if s.objective == "min-mu" else None
    structure = _structure(c, gamma_value)
    P = np.asarray(v.P, dtype=float)
    X = np.asarray(v.X, dtype=float) if s.form == "dilated" else None
    scalars = {"eps": float(v.eps), "gamma": float(v.gamma)}
    M0, U, V = eliminated.gain_map(structure, P, scalars, X)
    found_gain = _gain(s, v)
    term = U @ found_gain @ V
    matrix = M0 + term + term.T
    tau_free = "tau" in structure.scalars
    if tau_free:
        matrix = matrix + float(v.tau) * structure.coefficients[structure.scalars.index("tau")]
    reached = float(np.linalg.eigvalsh((matrix + matrix.T) / 2).max())
    if not reached < 0:
        return None, None, f"not posed (the found gain reaches {reached:.3g} on its matrix)"
    bound = None
    if s.gain_bound is not None:
        tx, ty, _ = scaled.scales()
        bound = (float(s.gain_bound), np.diag(tx * tx), np.diag(ty * ty))
    step = eliminated.least_norm_gain(
        structure,
        P,
        scalars,
        _fixed_p_margin(delta, reached, M0),
        X,
        min(delta, float(v.tau)) if tau_free else None,
        bound,
        (found_gain, float(v.tau) if tau_free else None),
    )
    if step.Ls is None:
        return None, None, f"not solved (CVXOPT status {step.status}, not checked)"
    if s.form == "dilated":
        assert X is not None
        values = replace(v, N=X.T @ step.Ls)
    else:
        values = replace(v, Y=P @ step.Ls, tau=step.tau if tau_free else v.tau)
    said = "solved" if step.status == "optimal" else f"CVXOPT's last iterate ({step.status})"
    return _checked(c, values, common), values, said


def _fixed_p_picos(
    c: _Context, found: Design, v: forms.Values, delta: float, common: dict[str, Any]
):
    """The fixed-P step posed in picos on :func:`bgc.synthesis.lmi.lmi`'s matrix ``M(Ls,
    tau)``, equilibrated and scaled as the dense step is
    (:func:`bgc.synthesis.eliminated.least_norm_gain`): ``diag(d) M diag(d) <= -margin
    diag(d)^2`` with ``d`` from ``M(0, tau_found)``
    (:func:`bgc.synthesis.eliminated.row_scales`), each gain entry and tau a power of two
    times its variable so that its largest coefficient there is about 1; the margin is
    :func:`_fixed_p_margin`'s."""
    import picos

    from .eliminated import row_scales

    s, scaled = c.settings, c.scaled
    n, p = scaled.n, scaled.outputs
    P = np.asarray(v.P, dtype=float)
    dilated = s.form in ("printed", "dilated")
    X = np.asarray(v.X, dtype=float) if dilated else None
    tau_found = None if v.tau is None else float(v.tau)
    tau_free = tau_found is not None

    def numeric(gain: np.ndarray, tau: float | None) -> np.ndarray:
        values = (
            forms.Values(P=P, gamma=float(v.gamma), eps=float(v.eps), X=X, N=X.T @ gain)
            if X is not None
            else forms.Values(P=P, gamma=float(v.gamma), eps=float(v.eps), Y=P @ gain, tau=tau)
        )
        matrix = forms.lmi(
            s.form, scaled, values, s.beta, s.lam, forms.numpy_mul, c.nonlinear, tau_free
        )
        return forms.assemble(matrix, "numpy")

    base = numeric(np.zeros((n, p)), tau_found)
    d = row_scales(base)
    equilibrated = d[:, None] * base * d[None, :]

    def largest(other: np.ndarray) -> float:
        return float(np.abs(d[:, None] * other * d[None, :] - equilibrated).max())

    entries = np.ones((n, p))
    for i in range(n):
        for j in range(p):
            unit = np.zeros((n, p))
            unit[i, j] = 1.0
            entries[i, j] = largest(numeric(unit, tau_found))
    gain_scale = row_scales(np.diag(entries.ravel())).reshape(n, p) ** 2
    t_scale = float(gain_scale.max()) if gain_scale.size else 1.0
    z = picos.RealVariable("Ls", (n, p))
    ls = picos.Constant(gain_scale) ^ z
    tau: Any = None
    if tau_free:
        assert tau_found is not None
        tau_scale = row_scales(np.array([[largest(numeric(np.zeros((n, p)), tau_found + 1))]]))
        tau = float(tau_scale[0] ** 2) * picos.RealVariable("tau")
    t = picos.RealVariable("t")
    values = (
        forms.Values(P=P, gamma=float(v.gamma), eps=float(v.eps), X=X, N=forms.picos_mul(X.T, ls))
        if X is not None
        else forms.Values(
            P=P, gamma=float(v.gamma), eps=float(v.eps), Y=forms.picos_mul(P, ls), tau=tau
        )
    )
    matrix = forms.assemble(
        forms.lmi(s.form, scaled, values, s.beta, s.lam, forms.picos_mul, c.nonlinear, tau_free),
        "picos",
    )
    assert found.lmi_max_eigenvalue is not None
    margin = _fixed_p_margin(delta, found.lmi_max_eigenvalue, base)
    problem = picos.Problem()
    problem += forms.picos_mul(forms.picos_mul(np.diag(d), matrix), np.diag(d)) << np.diag(
        -margin * d * d
    )
    # ||Ls|| <= t_scale t
    problem += _norm_block(picos, t, picos.Constant(gain_scale / t_scale) ^ z, n, p)
    if tau is not None:
        assert tau_found is not None
        problem += tau >= min(delta, tau_found)
    if s.gain_bound is not None:
        _gain_bound(problem, scaled, P, values.Y, s.gain_bound)
    problem.minimize = t
    numbers = forms.Values(P=P, gamma=float(v.gamma), eps=float(v.eps), X=X)

    def mapped(_: forms.Values) -> forms.Values:
        gain = gain_scale * np.array(z.value, dtype=float).reshape(n, p)
        if X is not None:
            return replace(numbers, N=X.T @ gain)
        return replace(numbers, Y=P @ gain, tau=None if tau is None else float(tau.value))

    return _solved_step(c, problem, numbers, common, mapped)


#: The fixed-P step's margin, relative to the largest entry of its matrix at zero gain: the
#: matrix at the least-norm gain is a difference of terms of that size, so its largest
#: eigenvalue is known to about 1e-16 of it, and a margin of delta alone may be below that
#: (the SI hydraulic cylinder's LMI has entries of 1e10 at P = I, 1e21 after the normalised
#: step).
MARGIN_RTOL = 1e-12


def _fixed_p_margin(delta: float, reached: float, matrix: np.ndarray) -> float:
    """The margin of the fixed-P step: ``delta``, or :data:`MARGIN_RTOL` of the largest entry
    of ``matrix`` when that is more, and at most half the margin ``-reached`` the found
    gain reaches (which stays inside)."""
    scale = float(np.abs(matrix).max()) if matrix.size else 0.0
    return min(max(delta, MARGIN_RTOL * scale), -reached / 2)


def _solved_step(
    c: _Context,
    problem: Any,
    values: forms.Values,
    common: dict[str, Any],
    mapped: Callable[[forms.Values], forms.Values] | None = None,
):
    """Solve one least-norm problem: its checked design, its values (through ``mapped``,
    the map of the problem's variables to the LMI's, when there is one) and what happened."""
    options = LEAST_NORM_CVXOPT if c.settings.solver == "cvxopt" else {}
    outcome = _solve(problem, c.settings.solver, **options)
    if not outcome.optimal:
        return None, None, f"not solved (solver status {outcome.problem_status}, not checked)"
    numbers = _numbers(values)
    if mapped is not None:
        numbers = mapped(numbers)
    return _checked(c, numbers, common), numbers, "solved"


def _sampled(found: Design, dt: float | None) -> Design:
    """Report max|eig(A - L C)| * dt for the detection sample time, warning when it is
    above :data:`SAMPLED_LIMIT`."""
    if dt is None or found.eigenvalues is None or not found.eigenvalues.size:
        return found
    fastest = float(np.abs(found.eigenvalues).max())
    product = fastest * dt
    warnings = found.warnings
    if product > SAMPLED_LIMIT:
        warnings = (
            *warnings,
            f"max|eig(A - L C)| * dt = {product:.3g} (the fastest observer "
            f"mode, {fastest:.3g} rad/s, at detection.dt = {dt:g}) is above "
            f"{SAMPLED_LIMIT:g}: the continuous certificate says little about the "
            f"sampled detector; lower dt, bound the gain (gain_bound, direct or "
            f"structured form) or lower beta",
        )
    return replace(found, sampling={"dt": float(dt), "max_abs_eig_dt": product}, warnings=warnings)
