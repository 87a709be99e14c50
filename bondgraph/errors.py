"""Every exception bgc raises for its user, and the problem records that model errors carry.

Every user-facing failure is a :class:`BgcError`, and each class also inherits the built-in
that fits it, so ``except ValueError`` keeps working::

    BgcError
    ├── ModelError (ValueError): the model file is invalid; every problem listed
    │   └── CausalityError: the bond graph admits no causal assignment
    ├── ExpressionError (ValueError): an expression or a law is not valid
    ├── NoSolutionError (ArithmeticError): well formed, but the problem has no solution
    │   └── NotLipschitzError (also ValueError): Psi is not globally Lipschitz, no Upsilon
    ├── CompileError (RuntimeError): the generated C did not compile
    └── CResidualError (ValueError): a generated C function returned an error status

Problems in the model file are collected into :class:`Problem` records and raised together as
one :class:`ModelError`; a model that is well formed but whose problem has no solution (an
algebraic loop that cannot be solved) raises :class:`NoSolutionError`. The command line turns
a :class:`NoSolutionError` into exit status 3 and every other :class:`BgcError` into exit
status 2, without a traceback; a bug in bgc is any other exception and keeps its traceback.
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
        What the problem is about: ``"elements.R1"``, ``"parameters.K"``, ``"bond 4"``
        (bonds are numbered from 1 in file order).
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


class NotLipschitzError(NoSolutionError, ValueError):
    """Psi is not globally Lipschitz in y: no Upsilon exists."""


class ExpressionError(BgcError, ValueError):
    """An expression is not valid; the message says what was expected and found."""


class CompileError(BgcError, RuntimeError):
    """The generated C did not compile (the message holds the compiler's output)."""


class CResidualError(BgcError, ValueError):
    """A generated C function returned an error status."""


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest candidates, or ``""``.

    A candidate is close when difflib's similarity ratio is at least 0.6 or when it is one
    edit away (a letter replaced, added, removed, or two neighbours swapped): the ratio alone
    misses one-letter slips in short names, such as ``Jn`` for ``Jm`` (ratio 0.5). The
    closest candidates by ratio are named, all of them when several are equally close (up
    to three, sorted).

    Examples
    --------
    >>> did_you_mean("Jn", ["Jm", "K"])
    " (did you mean 'Jm'?)"
    >>> did_you_mean("Jn", ["Jm", "Jl", "K"])
    " (did you mean 'Jl' or 'Jm'?)"
    >>> did_you_mean("capacitanse", ["capacitance", "law"])
    " (did you mean 'capacitance'?)"
    >>> did_you_mean("zzz", ["Jm"])
    ''
    """
    import difflib

    scored = []
    for candidate in sorted(set(candidates)):
        ratio = difflib.SequenceMatcher(None, name, candidate).ratio()
        if ratio >= 0.6 or (len(name) > 1 and _one_edit_apart(name, candidate)):
            scored.append((ratio, candidate))
    if not scored:
        return ""
    best = max(ratio for ratio, _ in scored)
    closest = [candidate for ratio, candidate in scored if ratio == best][:3]
    return " (did you mean " + " or ".join(f"'{c}'" for c in closest) + "?)"


def _one_edit_apart(a: str, b: str) -> bool:
    """Whether ``b`` is ``a`` with one letter replaced, added or removed, or two neighbouring
    letters swapped (and ``a != b``)."""
    if a == b or abs(len(a) - len(b)) > 1:
        return False
    if len(a) == len(b):
        differ = [i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
        return len(differ) == 1 or (
            len(differ) == 2
            and differ[1] == differ[0] + 1
            and a[differ[0]] == b[differ[1]]
            and a[differ[1]] == b[differ[0]]
        )
    short, long = (a, b) if len(a) < len(b) else (b, a)
    return any(long[:i] + long[i + 1 :] == short for i in range(len(long)))
