"""Expression printers for the generated C and Python: a direct walk of the expression tree.

sympy's code printers sort the terms of every sum and the factors of every product before
printing them, and bgc had to rename symbols with ``xreplace`` (which rebuilds the
expression) before each call; for a model of a few hundred states that was most of the time
of code generation. :class:`ExpressionPrinter` prints sums, products, powers, numbers,
symbols and the elementary functions directly, in sympy's stored argument order (its
canonical order, the same in every run), with the names of symbols looked up in a mapping.
``Min`` and ``Max`` become nested two-argument calls, constants such as pi the nearest
double. Any other node (``Piecewise``,
relations, special functions) is printed
by sympy's printer for the language, in parentheses.

The printers only print: they make no algebraic decisions (the kernels of
:mod:`bgc.codegen.kernels` did). Integer powers up to :data:`EXPAND_POWERS` are written as
products in C, as sympy's ``create_expand_pow_optimization`` did before.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import sympy

#: Integer powers up to this exponent are printed as products in C (``x*x*x``).
EXPAND_POWERS = 4

#: The elementary functions printed by name; the name each language uses is read from
#: sympy's own printer for that language (so both routes agree on it).
_FUNCTION_NAMES = (
    "Abs sin cos tan asin acos atan atan2 sinh cosh tanh asinh acosh atanh exp log floor ceiling"
    " sign"
)
_FUNCTIONS = _FUNCTION_NAMES.split()

#: Min and Max, printed as nested two-argument calls (sympy's NumPy printer writes them with
#: ``functools``, which the generated module does not import).
_EXTREMA = {
    "c": {"Min": "fmin", "Max": "fmax"},
    "python": {"Min": "numpy.minimum", "Max": "numpy.maximum"},
}

_ATOM, _POWER, _PRODUCT, _SUM = 4, 3, 2, 1  # binding strength of the printed text


def _wrap(text: str, strength: int, minimum: int) -> str:
    """``text`` in parentheses unless it binds at least as ``minimum`` and has no sign."""
    return text if strength >= minimum and not text.startswith("-") else f"({text})"


def _function_names(fallback: Callable[[sympy.Basic], str]) -> dict[str, str]:
    """sympy function name -> the callee the fallback printer writes for it."""
    a, b = sympy.symbols("a b")
    names = {}
    for name in _FUNCTIONS:
        function = getattr(sympy, name)
        call = function(a, b) if name == "atan2" else function(a)
        if call.func is not function:  # evaluated to something else: leave it to sympy
            continue
        text = fallback(call)
        arguments = "(a, b)" if name == "atan2" else "(a)"
        if text.endswith(arguments) and "(" not in text[: -len(arguments)]:
            names[name] = text[: -len(arguments)]
    return names


class ExpressionPrinter:
    """Prints expressions for one language, symbols named through a mapping.

    Parameters
    ----------
    language : {"c", "python"}
    fallback : callable
        sympy's printer for the language (``doprint`` of a configured printer), for the
        nodes this printer does not handle.
    """

    def __init__(self, language: str, fallback: Callable[[sympy.Basic], str]):
        if language not in ("c", "python"):
            raise ValueError(f"unknown language {language!r}")
        self.c = language == "c"
        self.fallback = fallback
        self.functions = _function_names(fallback)
        self.extrema = _EXTREMA[language]

    def __call__(self, expression: sympy.Basic, names: Mapping[sympy.Symbol, str]) -> str:
        """The text of ``expression``; a symbol in ``names`` is written as its value there."""
        return self._print(sympy.sympify(expression), names)[0]

    # --- nodes ------------------------------------------------------------------------

    def _print(self, e: sympy.Basic, names: Mapping[sympy.Symbol, str]) -> tuple[str, int]:
        if isinstance(e, sympy.Symbol):
            return names.get(e, e.name), _ATOM
        if e.is_Number:
            return self._number(e)
        if e.is_NumberSymbol:  # pi, E: the nearest double (C99 has no M_PI)
            return self._number(sympy.Float(float(e)))
        if e.is_Add:
            return self._sum(e, names), _SUM
        if e.is_Mul:
            return self._product(e, names, negate=False), _PRODUCT
        if e.is_Pow:
            return self._power(e.base, e.exp, names)
        if e.is_Function and type(e).__name__ in self.functions:
            arguments = ", ".join(self._print(a, names)[0] for a in e.args)
            return f"{self.functions[type(e).__name__]}({arguments})", _ATOM
        if type(e).__name__ in self.extrema:
            callee = self.extrema[type(e).__name__]
            printed = [self._print(a, names)[0] for a in e.args]
            text = printed[-1]
            for argument in reversed(printed[:-1]):
                text = f"{callee}({argument}, {text})"
            return text, _ATOM
        renamed = e.xreplace({s: sympy.Symbol(names[s]) for s in e.free_symbols if s in names})
        return f"({self.fallback(renamed)})", _ATOM

    def _number(self, e: sympy.Basic) -> tuple[str, int]:
        if e.is_Integer:
            integer = int(e)
            # C: an int literal past 32 bits would change type (or overflow): write a double
            text = repr(float(integer)) if self.c and abs(integer) >= 2**31 else str(integer)
        elif e.is_Rational:
            text = f"({e.p}.0/{e.q}.0)" if self.c else f"({e.p}/{e.q})"
            return text, _ATOM
        elif e.is_Float:
            value = float(e)
            text = repr(value)
            if self.c and not any(c in text for c in ".en"):
                text += ".0"
            if text in ("inf", "-inf", "nan"):
                return f"({self.fallback(e)})", _ATOM
        else:  # oo, nan, zoo
            return f"({self.fallback(e)})", _ATOM
        return text, (_PRODUCT if text.startswith("-") else _ATOM)

    def _sum(self, e: sympy.Basic, names: Mapping[sympy.Symbol, str]) -> str:
        parts: list[str] = []
        for term in e.args:
            if term.is_Number and term.is_negative:
                text, sign = self._number(-term)[0], "-"
            elif term.is_Mul and term.args[0].is_Number and term.args[0].is_negative:
                text, sign = self._product(term, names, negate=True), "-"
            else:
                text, sign = self._print(term, names)[0], "+"
            if parts:
                parts.append(f" {sign} {text}")
            else:
                parts.append(text if sign == "+" else f"-{text}")
        return "".join(parts)

    def _product(self, e: sympy.Basic, names: Mapping[sympy.Symbol, str], negate: bool) -> str:
        coefficient, rest = e.as_coeff_Mul()
        if negate:
            coefficient = -coefficient
        numerator: list[str] = []
        denominator: list[tuple[str, int]] = []
        for factor in sympy.Mul.make_args(rest):
            if factor.is_Pow and factor.exp.is_Rational and factor.exp.is_negative:
                denominator.append(self._power(factor.base, -factor.exp, names))
            else:
                numerator.append(_wrap(*self._print(factor, names), _PRODUCT))
        sign = ""
        if coefficient == -1:
            sign = "-"
        elif coefficient != 1:
            text, _ = self._number(abs(coefficient))
            sign = "-" if coefficient.is_negative else ""
            numerator.insert(0, text)
        top = "*".join(numerator) if numerator else ("1.0" if self.c else "1")
        if not denominator:
            return sign + top
        if len(denominator) == 1 and denominator[0][1] >= _POWER:
            bottom = denominator[0][0]
        else:
            bottom = "(" + "*".join(_wrap(t, s, _PRODUCT) for t, s in denominator) + ")"
        return f"{sign}{top}/{bottom}"

    def _power(
        self, base: sympy.Basic, exponent: sympy.Basic, names: Mapping[sympy.Symbol, str]
    ) -> tuple[str, int]:
        if exponent.is_Rational and exponent.is_negative:
            text, strength = self._power(base, -exponent, names)
            divisor = text if strength >= _POWER else f"({text})"
            return f"{'1.0' if self.c else '1'}/{divisor}", _PRODUCT
        if exponent == 1:
            return self._print(base, names)
        if exponent == sympy.Rational(1, 2):
            return f"{'sqrt' if self.c else 'numpy.sqrt'}({self._print(base, names)[0]})", _ATOM
        b_text = _wrap(*self._print(base, names), _ATOM)
        if self.c:
            if exponent.is_Integer and 2 <= int(exponent) <= EXPAND_POWERS:
                return "*".join([b_text] * int(exponent)), _PRODUCT
            return f"pow({b_text}, {self._print(exponent, names)[0]})", _ATOM
        e_text = _wrap(*self._print(exponent, names), _ATOM)
        return f"{b_text}**{e_text}", _POWER
