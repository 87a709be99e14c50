"""Clarabel as a picos solver, and a solve that never crashes.

picos 2.6 ships no interface to the Clarabel interior-point solver. This module provides one,
:class:`ClarabelSolver`, written like picos' own ``picos/solvers/solver_*.py`` interfaces
and selected through picos' ``ad_hoc_solver`` option, so picos' private solver registry is
left alone::

    problem.solve(ad_hoc_solver=ClarabelSolver)
    # or: problem.options.ad_hoc_solver = ClarabelSolver

It accepts linear programs, second-order cone programs (plain and rotated cones) and
semidefinite programs over real variables with an affine objective; picos reformulates
anything it can reduce to those (quadratic objectives, norms, ...) before handing the problem
over. The picos problem becomes Clarabel's standard form

.. math:: \\min_x\\ q^T x \\quad\\text{s.t.}\\quad s = b - A x \\in K,

with ``K`` a product of zero cones (equalities), nonnegative orthants (inequalities and
variable bounds), second-order cones and ``PSDTriangleConeT`` cones. A PSD constraint on an
``n x n`` expression ``M`` takes the ``n(n+1)/2`` entries of its upper triangle in
column-major order, the off-diagonal ones as ``(M[i, j] + M[j, i]) / sqrt(2)``, so that the
Euclidean inner product of two such vectors is the trace inner product of the matrices.

Duals follow the conventions of picos' CVXOPT interface: a nonnegative multiplier for each
affine inequality (``z`` of Clarabel), the negated multiplier for an equality, the cone
multiplier for a second-order cone, ``(z0 + zl, z0 - zl, 2 z_mid)`` for a rotated cone (the
adjoint of the map into Clarabel's second-order cone), and the symmetric matrix whose
triangle vector is ``z`` for a PSD constraint. Variable bounds are imported as inequalities
and, as with CVXOPT, get no dual of their own. Again as with CVXOPT, the duals of an
infeasible problem hold Clarabel's Farkas certificate (``A^T z = 0``, ``b^T z < 0``,
``z`` in the dual cone) and the primals of an unbounded problem its ray (``A x`` in ``-K``,
``q^T x < 0``).

The module checks at import time that picos is the 2.6 series it was written for, since it
uses picos' interface internals (``Solver``, ``Specification``, the constraint classes), which
picos does not promise to keep between minor versions.

:func:`solve_safely` runs picos' ``solve`` with either this interface or a picos built-in
solver and turns any exception (such as the ``ZeroDivisionError`` that picos + CVXOPT raise
on some nearly unbounded problems) into a :class:`SolveOutcome` with a failure status.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import cvxopt
import numpy as np
import picos
import scipy.sparse as sp

PICOS_SERIES = (2, 6)
"""The picos ``(major, minor)`` series this interface was written for."""

if tuple(picos.__version_info__[:2]) != PICOS_SERIES:
    raise ImportError(
        f"bgc's Clarabel interface was written for picos {PICOS_SERIES[0]}.{PICOS_SERIES[1]}.x "
        f"and relies on its solver-interface internals, but picos {picos.__version__} is "
        f"installed. Install picos=={PICOS_SERIES[0]}.{PICOS_SERIES[1]}.* (bgc pins 2.6.2)."
    )

# picos' interface internals are imported only once the version is known to be right.
from picos.constraints import (  # noqa: E402
    AffineConstraint,
    DummyConstraint,
    LMIConstraint,
    RSOCConstraint,
    SOCConstraint,
)
from picos.expressions import CONTINUOUS_VARTYPES, AffineExpression  # noqa: E402
from picos.modeling.footprint import Specification  # noqa: E402
from picos.modeling.solution import (  # noqa: E402
    PS_FEASIBLE,
    PS_INFEASIBLE,
    PS_UNBOUNDED,
    PS_UNKNOWN,
    PS_UNSTABLE,
    SS_FAILURE,
    SS_INFEASIBLE,
    SS_OPTIMAL,
    SS_PREMATURE,
    SS_UNKNOWN,
    Solution,
)
from picos.solvers.solver import Solver  # noqa: E402

__all__ = ["PICOS_SERIES", "ClarabelSolver", "SolveOutcome", "solve_safely"]

_SQRT2 = math.sqrt(2.0)

# Clarabel status name -> (primal status, dual status, problem status, primals?, duals?).
# Only Clarabel's full-accuracy verdicts become definite picos claims. The "Almost..."
# verdicts (met only Clarabel's reduced tolerances) are "unknown", unlike picos' ECOS and
# QICS interfaces, which call "inaccurate" or "near" answers optimal or infeasible: a synthesis
# should see that doubt. Their iterate is still returned (picos applies it with primals=None)
# and info["clarabel_status"] keeps the verdict. Limits reached are "premature", numerical
# breakdowns make the problem "unstable", and a raised exception is a "failure".
_STATUS_MAP: dict[str, tuple[str, str, str, bool, bool]] = {
    "Solved": (SS_OPTIMAL, SS_OPTIMAL, PS_FEASIBLE, True, True),
    "PrimalInfeasible": (SS_INFEASIBLE, SS_UNKNOWN, PS_INFEASIBLE, False, True),
    "DualInfeasible": (SS_UNKNOWN, SS_INFEASIBLE, PS_UNBOUNDED, True, False),
    "AlmostSolved": (SS_UNKNOWN, SS_UNKNOWN, PS_UNKNOWN, True, True),
    "AlmostPrimalInfeasible": (SS_UNKNOWN, SS_UNKNOWN, PS_UNKNOWN, False, True),
    "AlmostDualInfeasible": (SS_UNKNOWN, SS_UNKNOWN, PS_UNKNOWN, True, False),
    "MaxIterations": (SS_PREMATURE, SS_PREMATURE, PS_UNKNOWN, True, True),
    "MaxTime": (SS_PREMATURE, SS_PREMATURE, PS_UNKNOWN, True, True),
    "CallbackTerminated": (SS_PREMATURE, SS_PREMATURE, PS_UNKNOWN, True, True),
    "NumericalError": (SS_UNKNOWN, SS_UNKNOWN, PS_UNSTABLE, True, True),
    "InsufficientProgress": (SS_UNKNOWN, SS_UNKNOWN, PS_UNSTABLE, True, True),
}
_UNKNOWN_STATUS = (SS_UNKNOWN, SS_UNKNOWN, PS_UNKNOWN, False, False)
_FAILURE_STATUS = (SS_FAILURE, SS_FAILURE, PS_UNKNOWN, False, False)


def svec_operator(n: int) -> sp.csr_matrix:
    """Map a column-major ``vec(M)`` to Clarabel's scaled upper-triangle vector.

    Parameters
    ----------
    n : int
        Order of the square matrix ``M``.

    Returns
    -------
    scipy.sparse.csr_matrix
        The ``n(n+1)/2 x n^2`` matrix ``T`` with ``(T vec(M))_k = M[j, j]`` for a diagonal
        entry and ``(M[i, j] + M[j, i]) / sqrt(2)`` for ``i < j``, the entries ordered by
        column ``j`` and then row ``i <= j``. For symmetric ``M`` and ``N``,
        ``(T vec(M)) . (T vec(N)) = trace(M N)``.
    """
    rows, cols, vals = [], [], []
    k = 0
    for j in range(n):
        for i in range(j):
            rows += [k, k]
            cols += [i + j * n, j + i * n]
            vals += [1.0 / _SQRT2, 1.0 / _SQRT2]
            k += 1
        rows.append(k)
        cols.append(j + j * n)
        vals.append(1.0)
        k += 1
    return sp.csr_matrix((vals, (rows, cols)), shape=(k, n * n))


def smat(triangle: np.ndarray, n: int) -> np.ndarray:
    """Invert :func:`svec_operator` on symmetric matrices.

    Parameters
    ----------
    triangle : numpy.ndarray
        A vector of length ``n(n+1)/2`` in Clarabel's ``PSDTriangleConeT`` layout.
    n : int
        Order of the matrix.

    Returns
    -------
    numpy.ndarray
        The symmetric ``n x n`` matrix whose scaled upper triangle is ``triangle``.
    """
    matrix = np.zeros((n, n))
    rows, cols = np.triu_indices(n)
    order = np.lexsort((rows, cols))  # column-major: by column, then by row
    rows, cols = rows[order], cols[order]
    values = np.where(rows == cols, triangle, triangle / _SQRT2)
    matrix[rows, cols] = values
    matrix[cols, rows] = values
    return matrix


class ClarabelSolver(Solver):
    """picos interface to Clarabel through its official Python package.

    Select it with ``problem.solve(ad_hoc_solver=ClarabelSolver)``; see the module
    docstring for the problem classes, the cone layout and the dual conventions. picos
    options that map onto Clarabel settings: ``verbosity`` (``verbose``),
    ``rel_prim_fsb_tol`` / ``rel_dual_fsb_tol`` (``tol_feas``, the smaller of the two),
    ``abs_ipm_opt_tol`` (``tol_gap_abs``), ``rel_ipm_opt_tol`` (``tol_gap_rel``),
    ``max_iterations`` (``max_iter``) and ``timelimit`` (``time_limit``). Other Clarabel
    settings come from :meth:`with_settings`.

    Solutions carry ``info["clarabel_status"]`` (Clarabel's verdict, or ``"Exception"``),
    ``info["clarabel_solution"]`` (the raw ``DefaultSolution`` or ``None``) and
    ``info["clarabel_error"]`` (the exception Clarabel raised, or ``None``). An exception
    raised by Clarabel never escapes: it becomes a solution with status ``"failure"``.
    """

    SUPPORTED = Specification(
        objectives=[AffineExpression],
        variables=CONTINUOUS_VARTYPES,
        constraints=[
            DummyConstraint,
            AffineConstraint,
            SOCConstraint,
            RSOCConstraint,
            LMIConstraint,
        ],
    )
    """Problems handed to Clarabel directly; picos reformulates others where it can."""

    clarabel_settings: ClassVar[Mapping[str, Any]] = MappingProxyType({})
    """Clarabel settings applied after those derived from picos options."""

    int: Any
    """Clarabel's problem data ``q``, ``A``, ``b``, ``cones`` and the objective ``offset``, or
    ``None`` before the import; picos calls it the internal problem representation."""

    @classmethod
    def supports(cls, footprint: Any, explain: bool = False) -> Any:
        """Whether picos may hand a problem of this footprint to Clarabel.

        Parameters
        ----------
        footprint : picos.modeling.footprint.Footprint
            The problem type, as picos describes it.
        explain : bool, optional
            Also return a reason for a refusal.

        Returns
        -------
        bool or tuple of (bool, str or None)
            The verdict, with the reason if ``explain`` is set.
        """
        result = Solver.supports(footprint, explain)
        if not result or (explain and not result[0]):
            return result
        if footprint not in cls.SUPPORTED:
            return (False, cls.SUPPORTED.mismatch_reason(footprint)) if explain else False
        return (True, None) if explain else True

    @classmethod
    def default_penalty(cls) -> float:
        """Return picos' selection penalty for a stable free solver.

        Returns
        -------
        float
            ``1.0``, as picos gives CVXOPT, ECOS and QICS.
        """
        return 1.0

    @classmethod
    def penalty(cls, options: Any) -> float:
        """Return the selection penalty, ignoring ``options``.

        picos reads ``options["penalty_<name>"]``, which exists only for the solvers in its
        registry; an ad-hoc solver has to answer without it.

        Parameters
        ----------
        options : picos.Options
            The solution search options (unused).

        Returns
        -------
        float
            :meth:`default_penalty`.
        """
        return cls.default_penalty()

    @classmethod
    def test_availability(cls) -> None:
        """Raise :exc:`ModuleNotFoundError` if the ``clarabel`` package is missing."""
        cls.check_import("clarabel")

    @classmethod
    def names(cls) -> tuple[str, str, str, None]:
        """Return picos' name sequence ``(internal, short, long, interface)``.

        Returns
        -------
        tuple of (str, str, str, None)
            Clarabel's names; the Python package is Clarabel's own interface.
        """
        return "clarabel", "Clarabel", "Clarabel Interior Point Conic Optimization Solver", None

    @classmethod
    def is_free(cls) -> bool:
        """Report that Clarabel is free software (Apache 2.0).

        Returns
        -------
        bool
            ``True``.
        """
        return True

    @classmethod
    def with_settings(cls, **settings: Any) -> type[ClarabelSolver]:
        """Return a subclass that passes extra Clarabel settings.

        Parameters
        ----------
        **settings
            Clarabel ``DefaultSettings`` attributes, e.g. ``max_iter=50`` or
            ``direct_solve_method="qdldl"``. They are checked here, against Clarabel.

        Returns
        -------
        type[ClarabelSolver]
            A solver class to pass as ``ad_hoc_solver``.

        Raises
        ------
        ValueError
            If Clarabel has no setting of one of the names.
        TypeError
            If a value has the wrong type for its setting.
        """
        import clarabel

        probe = clarabel.DefaultSettings()
        for key, value in settings.items():
            if not hasattr(probe, key):
                raise ValueError(f"Clarabel has no setting named {key!r}.")
            setattr(probe, key, value)
        merged = MappingProxyType({**cls.clarabel_settings, **settings})
        return type(cls.__name__, (cls,), {"clarabel_settings": merged})

    def __init__(self, problem: Any) -> None:
        """Create the interface for one picos problem (or reformulation output).

        Parameters
        ----------
        problem : picos.Problem or picos.reforms.Reformulation
            What picos' solution strategy hands to its final solver node.
        """
        super().__init__(problem)
        self._var_offset: dict[Any, int] = {}
        self._con_rows: dict[Any, slice] = {}
        self._blocks: list[sp.csr_matrix] = []
        self._rhs: list[np.ndarray] = []
        self._rows = 0

    def reset_problem(self) -> None:
        """Forget the imported problem, so that the next solve imports it anew."""
        self.int = None
        self._var_offset.clear()
        self._con_rows.clear()
        self._blocks.clear()
        self._rhs.clear()
        self._rows = 0

    def _matrix_form(self, expression: Any) -> tuple[sp.csr_matrix, np.ndarray]:
        """Return ``(F, g)`` with ``vec(expression) = F x + g`` over the imported variables."""
        linear, constant = expression.scipy_sparse_matrix_form(
            varOffsetMap=self._var_offset, dense_b=True
        )
        return sp.csr_matrix(linear), np.asarray(constant, dtype=float)

    def _append(self, a: sp.spmatrix, b: np.ndarray, cone: str, size: int) -> slice:
        """Append rows ``b - a x`` in a cone of kind ``cone``; return their row range.

        ``cone`` is ``"zero"``, ``"nonneg"``, ``"soc"`` or ``"psd"`` (then ``size`` is the
        matrix order). Consecutive zero or nonnegative blocks share one Clarabel cone.
        """
        rows = slice(self._rows, self._rows + a.shape[0])
        self._blocks.append(sp.csr_matrix(a))
        self._rhs.append(b)
        self._rows = rows.stop
        cones = self.int["cones"]
        if cone in ("zero", "nonneg") and cones and cones[-1][0] == cone:
            cones[-1] = (cone, cones[-1][1] + size)
        else:
            cones.append((cone, size))
        return rows

    def _import_affine(self, constraint: Any) -> slice:
        """Import ``smaller <= greater`` (or ``==``) as ``greater - smaller`` in R+ (or 0)."""
        f_small, g_small = self._matrix_form(constraint.smaller)
        f_great, g_great = self._matrix_form(constraint.greater)
        a, b = f_small - f_great, g_great - g_small
        return self._append(a, b, "zero" if constraint.is_equality() else "nonneg", len(b))

    def _import_soc(self, constraint: Any) -> slice:
        """Import ``||ne|| <= ub`` as ``(ub, ne)`` in a second-order cone."""
        f_ne, g_ne = self._matrix_form(constraint.ne)
        f_ub, g_ub = self._matrix_form(constraint.ub)
        a = sp.vstack([-f_ub, -f_ne])
        b = np.concatenate([g_ub, g_ne])
        return self._append(a, b, "soc", len(b))

    def _import_rsoc(self, constraint: Any) -> slice:
        """Import ``||ne||^2 <= ub1 ub2`` as ``(ub1 + ub2, 2 ne, ub1 - ub2)`` in a SOC."""
        f_ne, g_ne = self._matrix_form(constraint.ne)
        f_1, g_1 = self._matrix_form(constraint.ub1)
        f_2, g_2 = self._matrix_form(constraint.ub2)
        a = sp.vstack([-(f_1 + f_2), -2.0 * f_ne, f_2 - f_1])
        b = np.concatenate([g_1 + g_2, 2.0 * g_ne, g_1 - g_2])
        return self._append(a, b, "soc", len(b))

    def _import_lmi(self, constraint: Any) -> slice:
        """Import ``greater - smaller >= 0`` (PSD) as its scaled upper triangle."""
        f_small, g_small = self._matrix_form(constraint.smaller)
        f_great, g_great = self._matrix_form(constraint.greater)
        n = constraint.size[0]
        svec = svec_operator(n)
        return self._append(svec @ (f_small - f_great), svec @ (g_great - g_small), "psd", n)

    def _import_problem(self) -> None:
        """Build Clarabel's ``(q, A, b, cones)`` from the picos problem into ``self.int``."""
        offset = 0
        for variable in self.ext.variables.values():
            self._var_offset[variable] = offset
            offset += variable.dim
        self.int = {"cones": [], "offset": 0.0}

        for variable in self.ext.variables.values():
            if variable.bound_constraint:
                self._import_affine(variable.bound_constraint)

        for constraint in self.ext.constraints.values():
            if isinstance(constraint, AffineConstraint):
                self._con_rows[constraint] = self._import_affine(constraint)
            elif isinstance(constraint, SOCConstraint):
                self._con_rows[constraint] = self._import_soc(constraint)
            elif isinstance(constraint, RSOCConstraint):
                self._con_rows[constraint] = self._import_rsoc(constraint)
            elif isinstance(constraint, LMIConstraint):
                self._con_rows[constraint] = self._import_lmi(constraint)
            else:  # picos hands over only what SUPPORTED names
                assert isinstance(constraint, DummyConstraint), type(constraint).__name__

        direction, objective = self.ext.no
        sign = 1.0 if direction == "min" else -1.0
        linear, constant = self._matrix_form(objective)
        self.int["q"] = sign * linear.toarray().ravel()
        self.int["offset"] = float(constant[0])
        self.int["A"] = (
            sp.vstack(self._blocks, format="csc") if self._blocks else sp.csc_matrix((0, offset))
        )
        self.int["b"] = np.concatenate(self._rhs) if self._rhs else np.zeros(0)
        self._blocks.clear()  # now held, stacked, by self.int
        self._rhs.clear()

    def _update_problem(self) -> None:
        """Refuse incremental updates; picos then re-imports the problem."""
        raise NotImplementedError

    def _settings(self) -> Any:
        """Clarabel settings from picos' options and :attr:`clarabel_settings`."""
        import clarabel

        options = self.ext.options
        settings = clarabel.DefaultSettings()
        settings.verbose = self.verbosity() >= 1
        feasibility = [
            tol for tol in (options.rel_prim_fsb_tol, options.rel_dual_fsb_tol) if tol is not None
        ]
        if feasibility:
            settings.tol_feas = min(feasibility)
        if options.abs_ipm_opt_tol is not None:
            settings.tol_gap_abs = options.abs_ipm_opt_tol
        if options.rel_ipm_opt_tol is not None:
            settings.tol_gap_rel = options.rel_ipm_opt_tol
        if options.max_iterations is not None:
            settings.max_iter = options.max_iterations
        if options.timelimit is not None:
            settings.time_limit = float(options.timelimit)
        self._handle_unsupported_options(
            "lp_root_method", "lp_node_method", "treememory", "max_fsb_nodes", "hotstart"
        )
        for key, value in self.clarabel_settings.items():
            setattr(settings, key, value)
        return settings

    def _cones(self) -> list[Any]:
        """Clarabel cone objects for the ``(kind, size)`` pairs in ``self.int``."""
        import clarabel

        kinds = {
            "zero": clarabel.ZeroConeT,
            "nonneg": clarabel.NonnegativeConeT,
            "soc": clarabel.SecondOrderConeT,
            "psd": clarabel.PSDTriangleConeT,
        }
        return [kinds[kind](size) for kind, size in self.int["cones"]]

    def _dual(self, constraint: Any, z: np.ndarray) -> Any:
        """The picos dual value of ``constraint`` from Clarabel's cone multipliers ``z``.

        Vectors and matrices are CVXOPT matrices, as picos' reformulations expect when they
        map duals back to the user's constraints.
        """
        if isinstance(constraint, DummyConstraint):
            return cvxopt.spmatrix([], [], [], constraint.size)
        w = z[self._con_rows[constraint]]
        if isinstance(constraint, AffineConstraint):
            dual = -w if constraint.is_equality() else w
        elif isinstance(constraint, RSOCConstraint):
            dual = np.concatenate([[w[0] + w[-1], w[0] - w[-1]], 2.0 * w[1:-1]])
        elif isinstance(constraint, LMIConstraint):
            return cvxopt.matrix(smat(w, constraint.size[0]))
        else:
            dual = w
        return float(dual[0]) if len(dual) == 1 else cvxopt.matrix(dual)

    def _solve(self) -> Solution:
        """Run Clarabel and translate its answer into a picos solution.

        Returns
        -------
        picos.modeling.Solution
            Primal values (vectorised, as picos stores variables), duals, statuses and
            :attr:`info`; a ``"failure"`` solution if Clarabel raised.
        """
        import clarabel

        data = self.int
        settings = self._settings()
        n = data["A"].shape[1]
        result, error = None, None
        with self._header(), self._stopwatch():
            try:
                solver = clarabel.DefaultSolver(
                    sp.csc_matrix((n, n)), data["q"], data["A"], data["b"], self._cones(), settings
                )
                result = solver.solve()
            except (KeyboardInterrupt, SystemExit):
                raise
            except BaseException as caught:  # Rust panics surface as BaseException
                error = caught
                self._warn(f"Clarabel raised {type(caught).__name__}: {caught}")

        if result is None:
            status_name = "Exception"
            primal, dual, problem_status, with_x, with_z = _FAILURE_STATUS
        else:
            status_name = str(result.status)
            primal, dual, problem_status, with_x, with_z = _STATUS_MAP.get(
                status_name, _UNKNOWN_STATUS
            )

        primals: dict[Any, Any] = {}
        duals: dict[Any, Any] = {}
        value = None
        if result is not None:
            x, z = np.asarray(result.x), np.asarray(result.z)
            if with_x and self.ext.options.primals is not False:
                for variable, offset in self._var_offset.items():
                    primals[variable] = list(x[offset : offset + variable.dim])
            if with_z and self.ext.options.duals is not False:
                for constraint in self.ext.constraints.values():
                    duals[constraint] = self._dual(constraint, z)
            if with_x and with_z and math.isfinite(result.obj_val):
                value = result.obj_val + data["offset"]
                if self.ext.no.direction == "max":
                    value = -value

        return Solution(
            primals=primals,
            duals=duals,
            problem=self.ext,
            solver=self.name,
            primalStatus=primal,
            dualStatus=dual,
            problemStatus=problem_status,
            searchTime=float(self.timer),
            info={
                "clarabel_status": status_name,
                "clarabel_solution": result,
                "clarabel_error": error,
            },
            vectorizedPrimals=True,
            reportedValue=value,
        )


@dataclass(frozen=True)
class SolveOutcome:
    """What :func:`solve_safely` observed.

    Attributes
    ----------
    backend : str
        The solver's picos name (``"clarabel"``, ``"cvxopt"``, ...).
    problem_status : str
        picos' problem status (``"feasible"``, ``"infeasible"``, ``"unbounded"``,
        ``"unknown"``, ``"unstable"``, ...).
    primal_status, dual_status : str
        picos' claimed solution statuses (``"optimal"``, ``"infeasible"``, ``"unknown"``,
        ``"premature"``, ``"failure"``, ``"empty"``, ...).
    value : float or None
        The objective value of an optimal primal solution, else ``None``.
    wall_time : float
        Seconds spent in picos' ``solve`` (reformulation, import and search).
    search_time : float or None
        Seconds the backend itself reported searching, ``None`` after an exception.
    solution : picos.modeling.Solution or None
        picos' solution object, ``None`` after an exception.
    error : BaseException or None
        The exception raised by picos or the backend, if any.
    """

    backend: str
    problem_status: str
    primal_status: str
    dual_status: str
    value: float | None
    wall_time: float
    search_time: float | None = None
    solution: Solution | None = None
    error: BaseException | None = None

    @property
    def optimal(self) -> bool:
        """Whether the backend claims an optimal primal solution of a feasible problem."""
        return self.primal_status == SS_OPTIMAL and self.problem_status == PS_FEASIBLE


def solve_safely(problem: Any, solver: str | type[Solver], **options: Any) -> SolveOutcome:
    """Solve a picos problem, reporting any backend exception as a failure status.

    Parameters
    ----------
    problem : picos.Problem
        The problem. On success its variables and constraint duals hold the solution, as
        after picos' own ``solve``.
    solver : str or type[picos.solvers.Solver]
        A picos built-in solver name such as ``"cvxopt"``, or a solver class such as
        :class:`ClarabelSolver` (passed as ``ad_hoc_solver``).
    **options
        Further picos options for this solve. Unless given here, ``primals`` and ``duals``
        are ``None``: picos then accepts and applies non-optimal answers instead of raising.

    Returns
    -------
    SolveOutcome
        The statuses and value; ``primal_status == "failure"`` and ``error`` set if picos
        or the backend raised.

    Raises
    ------
    TypeError
        If ``solver`` is neither a string nor a picos ``Solver`` subclass.
    """
    if isinstance(solver, str):
        selection: dict[str, Any] = {"solver": solver}
        backend = solver
    elif isinstance(solver, type) and issubclass(solver, Solver):
        selection = {"ad_hoc_solver": solver}
        backend = solver.names()[0]
    else:
        raise TypeError(f"solver must be a picos solver name or Solver subclass, not {solver!r}")
    # picos 2.6.2 cannot re-validate a cached strategy that ends in an ad-hoc solver
    # (Strategy.valid looks the solver up in its registry and raises LookupError), so the
    # strategy is always searched anew.
    del problem.strategy
    settings = {"primals": None, "duals": None, **options, **selection}
    start = time.perf_counter()
    try:
        solution = problem.solve(**settings)
        wall_time = time.perf_counter() - start
        value = (
            float(solution.value)
            if solution.primalStatus == SS_OPTIMAL and solution.value is not None
            else None
        )  # a feasibility problem has no value
    except Exception as error:
        return SolveOutcome(
            backend=backend,
            problem_status=PS_UNKNOWN,
            primal_status=SS_FAILURE,
            dual_status=SS_FAILURE,
            value=None,
            wall_time=time.perf_counter() - start,
            error=error,
        )
    return SolveOutcome(
        backend=backend,
        problem_status=solution.problemStatus,
        primal_status=solution.primalStatus,
        dual_status=solution.dualStatus,
        value=value,
        wall_time=wall_time,
        search_time=solution.searchTime,
        solution=solution,
    )
