"""Printing sympy expressions for bgc's outputs: text for JSON, names for LaTeX."""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Mapping, Sequence

import sympy


def expression_text(expression: sympy.Expr) -> str:
    """The expression as text that :func:`parse_back` reads.

    Terms are printed in sympy's canonical argument order (``order="none"``),
    which is deterministic and much faster than sorting them for display.
    """
    return sympy.sstr(expression, order="none")


def with_units(names: Sequence[str], units: Mapping[str, str], language: str) -> str:
    """``a [V], b``: the names, each with its declared unit; ``none`` for no names.

    The units are the model's free text, so they are made safe for where the list goes:
    ``language`` ``"python"`` (a docstring), ``"c"`` (a comment) or ``"markdown"``; see
    :func:`inert`.
    """
    return (
        ", ".join(f"{n} [{inert(units[n], language)}]" if n in units else n for n in names)
        or "none"
    )


def inert(text: str, language: str) -> str:
    """Free text that cannot end or change the docstring or comment it is written into.

    Control characters (line breaks among them) become spaces; in Python backslashes and
    double quotes are escaped; in C, ``*/`` and ``/*`` are split (``* /``, ``/ *``); in
    Markdown, backslashes and the characters of tables, code, emphasis, links and HTML
    (``| ` * _ [ ] < >``) are escaped.
    """
    text = "".join(" " if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") else c for c in text)
    if language == "python":
        return text.replace("\\", "\\\\").replace('"', '\\"')
    if language == "c":
        while "*/" in text or "/*" in text:
            text = text.replace("*/", "* /").replace("/*", "/ *")
        return text
    if language == "markdown":  # a table cell or a list item
        for special in ("\\", "|", "`", "*", "_", "[", "]", "<", ">"):
            text = text.replace(special, "\\" + special)
        return text
    raise ValueError(f"unknown language {language!r}")


def numeric(expression: sympy.Expr, values: Mapping[sympy.Symbol, float]) -> float | None:
    """The value of a parameter-only expression, or None if it is not a finite number.

    Only the expression's own symbols are looked up in ``values``, so the cost grows with the
    size of the expression, not with the number of parameters of the model.

    Examples
    --------
    >>> a, b, c = sympy.symbols("a b c")
    >>> numeric(a / b, {a: 1.0, b: 4.0, c: 0.0}), numeric(a / c, {a: 1.0, c: 0.0})
    (0.25, None)
    >>> numeric(a + c, {a: 1.0}) is None
    True
    """
    try:
        value = float(
            expression.xreplace(
                {s: sympy.Float(values[s]) for s in expression.free_symbols if s in values}
            )
        )
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


#: The names LaTeX writes as Greek letters.
_GREEK_NAMES = (
    "alpha beta gamma delta epsilon zeta eta theta iota kappa lambda mu nu xi pi rho sigma tau"
    " upsilon phi chi psi omega Gamma Delta Theta Lambda Xi Pi Sigma Upsilon Phi Psi Omega"
)
_GREEK = frozenset(_GREEK_NAMES.split())


def latex_name(name: str) -> str:
    """LaTeX for a bgc name: the first underscore starts the subscript.

    Examples
    --------
    >>> latex_name("p_I_m"), latex_name("theta_l"), latex_name("Jm")
    ('p_{I\\\\_m}', '\\\\theta_{l}', 'Jm')
    """
    head, _, tail = name.partition("_")

    def word(w: str) -> str:
        return f"\\{w}" if w in _GREEK else w.replace("_", "\\_")

    if not tail:
        return word(head)
    subscript = "\\_".join(word(p) for p in tail.split("_"))
    return f"{word(head)}_{{{subscript}}}"


def latex(expression: sympy.Expr) -> str:
    """LaTeX for an expression, its symbols named by :func:`latex_name`."""
    names = {s: latex_name(s.name) for s in expression.free_symbols if isinstance(s, sympy.Symbol)}
    return sympy.latex(expression, symbol_names=names)
