"""Exceptions raised by bgc, and the problem records that model errors carry.

Every user-facing failure is a :class:`BgcError`. Problems in the model file are
collected into :class:`Problem` records and raised together as one
:class:`ModelError`; a model that is well formed but whose problem has no
solution (an algebraic loop that cannot be solved, later an infeasible LMI)
raises :class:`NoSolutionError`. A bug in bgc is any other exception and keeps
its traceback.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True, order=True)
class Problem:
    """One thing wrong with a model, in the user's words.

    Parameters
    ----------
    file : str
        The model file (or ``"<string>"``).
    line : int or None
        1-based line in the file, when known.
    where : str
        What the problem is about: an element id, ``"parameters.K"``, ``"bonds[3]"``.
    message : str
        What was expected and what was found.
    """

    file: str
    line: int | None
    where: str
    message: str

    def __str__(self) -> str:
        location = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{location}: {self.where}: {self.message}"


class BgcError(Exception):
    """Root of every error bgc reports to its user."""


class ModelError(BgcError, ValueError):
    """The model file is invalid; ``problems`` lists everything that is wrong.

    Examples
    --------
    >>> err = ModelError([Problem("m.yaml", 3, "elements.R1", "unknown type 'Q'")])
    >>> print(err)
    m.yaml:3: elements.R1: unknown type 'Q'
    """

    def __init__(self, problems: Iterable[Problem]):
        self.problems: tuple[Problem, ...] = tuple(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class CausalityError(ModelError):
    """The bond graph admits no causal assignment (a causal conflict)."""


class NoSolutionError(BgcError, ArithmeticError):
    """The model is well formed but its problem has no solution.

    Examples: an algebraic loop that cannot be solved symbolically, dependent
    storage whose constitutive law cannot be inverted.
    """


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest candidate, or ``""``.

    Examples
    --------
    >>> did_you_mean("Jn", ["Jm", "Jl", "K"])
    " (did you mean 'Jm'?)"
    >>> did_you_mean("zzz", ["Jm"])
    ''
    """
    import difflib

    close = difflib.get_close_matches(name, sorted(set(candidates)), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""
