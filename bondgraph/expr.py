"""Safe parsing of the expressions written in a model file.

A model file is untrusted input, so its expressions are never given to
``eval``, ``sympify`` or ``parse_expr``. They are parsed with :mod:`ast` and
only a whitelist of nodes is translated to sympy: finite numbers, ``+ - * / **``,
unary minus, calls of the functions in :data:`FUNCTIONS`,
and names the caller declares. Anything else is an :class:`ExpressionError`.
"""

from __future__ import annotations

import ast
import keyword
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import sympy

from .errors import ExpressionError, did_you_mean

#: Functions an expression may call: name -> (sympy function, number of arguments).
FUNCTIONS: Mapping[str, tuple[Callable[..., sympy.Expr], int]] = {
    "sin": (sympy.sin, 1),
    "cos": (sympy.cos, 1),
    "tan": (sympy.tan, 1),
    "asin": (sympy.asin, 1),
    "acos": (sympy.acos, 1),
    "atan": (sympy.atan, 1),
    "atan2": (sympy.atan2, 2),
    "sinh": (sympy.sinh, 1),
    "cosh": (sympy.cosh, 1),
    "tanh": (sympy.tanh, 1),
    "exp": (sympy.exp, 1),
    "log": (sympy.log, 1),
    "sqrt": (sympy.sqrt, 1),
    "abs": (sympy.Abs, 1),
    "sign": (sympy.sign, 1),
    "min": (sympy.Min, 2),
    "max": (sympy.Max, 2),
}

#: Named constants every expression may use.
CONSTANTS: Mapping[str, sympy.Expr] = {"pi": sympy.pi}

#: Function names that sympy's printer can write into bgc's output; a model name equal to
#: one would not parse back.
PRINTED_FUNCTIONS = frozenset(
    {
        "Abs",
        "Min",
        "Max",
        "Heaviside",
        "DiracDelta",
        "Derivative",
        "Integral",
        "Piecewise",
        "asinh",
        "acosh",
        "atanh",
        "sec",
        "csc",
        "cot",
        "LambertW",
        "re",
        "im",
        "arg",
        "conjugate",
        "floor",
        "ceiling",
        "Function",
        "Symbol",
        "Float",
        "Integer",
        "Rational",
    }
)

#: Variables of the residual forms in bgc's output (window length, local time, integration).
FORM_VARIABLES = frozenset({"T_window", "sigma_window", "tau_integration"})

#: Names a model may not give to its own parameters, inputs or signals.
RESERVED_NAMES = (
    frozenset(FUNCTIONS) | frozenset(CONSTANTS) | {"t"} | PRINTED_FUNCTIONS | FORM_VARIABLES
)

MAX_LENGTH = 10_000
MAX_DEPTH = 200
MAX_EXPONENT = 1000

_BINARY = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


def is_identifier(name: object) -> bool:
    """Whether ``name`` is a valid model name: an identifier that is not a Python keyword.

    Examples
    --------
    >>> is_identifier("theta_l"), is_identifier("lambda"), is_identifier("2x")
    (True, False, False)
    """
    return (
        isinstance(name, str)
        and name.isascii()
        and name.isidentifier()
        and not keyword.iskeyword(name)
    )


@dataclass(frozen=True)
class _Translator:
    names: Mapping[str, sympy.Symbol]

    def __call__(self, node: ast.AST, depth: int = 0) -> sympy.Expr:
        if depth > MAX_DEPTH:
            raise ExpressionError(f"expression nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, ast.Expression):
            return self(node.body, depth + 1)
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ExpressionError(f"expected a number, found {value!r}")
            if isinstance(value, float) and not math.isfinite(value):
                raise ExpressionError(f"expected a finite number, found {value!r}")
            return sympy.Integer(value) if isinstance(value, int) else sympy.Float(repr(value))
        if isinstance(node, ast.Name):
            if node.id in self.names:
                return self.names[node.id]
            if node.id in CONSTANTS:
                return CONSTANTS[node.id]
            raise ExpressionError(
                f"unknown name '{node.id}'{did_you_mean(node.id, [*self.names, *CONSTANTS])}"
            )
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            operand = self(node.operand, depth + 1)
            return -operand if isinstance(node.op, ast.USub) else operand
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitXor):
            raise ExpressionError(
                "'^' is not a power here (Python reads it as xor, with a "
                "lower precedence than +); write x**2"
            )
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            left, right = self(node.left, depth + 1), self(node.right, depth + 1)
            if (
                isinstance(node.op, ast.Pow)
                and right.is_number
                and abs(float(right)) > MAX_EXPONENT
            ):
                raise ExpressionError(f"exponent {right} is larger than {MAX_EXPONENT}")
            if isinstance(node.op, ast.Div) and right == 0:
                raise ExpressionError("division by zero")
            return _BINARY[type(node.op)](left, right)
        if isinstance(node, ast.Call):
            return self._call(node, depth)
        raise ExpressionError(
            f"expected numbers, names, + - * / ** and function calls, found {_describe(node)}"
        )

    def _call(self, node: ast.Call, depth: int) -> sympy.Expr:
        if not isinstance(node.func, ast.Name):
            raise ExpressionError(
                f"expected a call of a known function, found a call of {_describe(node.func)}"
            )
        if node.func.id not in FUNCTIONS:
            name = node.func.id
            raise ExpressionError(
                f"unknown function '{name}'{did_you_mean(name, FUNCTIONS)}; "
                f"known: {', '.join(sorted(FUNCTIONS))}"
            )
        function, arity = FUNCTIONS[node.func.id]
        if node.keywords or len(node.args) != arity:
            raise ExpressionError(
                f"{node.func.id}() takes {arity} argument{'s' if arity > 1 else ''}, "
                f"found {len(node.args) + len(node.keywords)}"
            )
        return function(*(self(arg, depth + 1) for arg in node.args))


def _describe(node: ast.AST) -> str:
    descriptions = {
        ast.Attribute: "an attribute access",
        ast.Subscript: "a subscript",
        ast.Lambda: "a lambda",
        ast.Compare: "a comparison",
        ast.BoolOp: "a boolean operator",
        ast.IfExp: "a conditional expression",
        ast.List: "a list",
        ast.Tuple: "a tuple",
        ast.Dict: "a dict",
        ast.NamedExpr: "an assignment expression",
    }
    for kind, text in descriptions.items():
        if isinstance(node, kind):
            return text
    return f"'{type(node).__name__}'"


def parse_expression(text: object, names: Mapping[str, sympy.Symbol]) -> sympy.Expr:
    """Parse one model expression into sympy, allowing only declared names.

    Parameters
    ----------
    text : str, int or float
        The expression as written in the model (YAML numbers are accepted).
    names : mapping of str to sympy.Symbol
        The names the expression may use (parameters, inputs, signals, ``t``, ...).

    Returns
    -------
    sympy.Expr

    Raises
    ------
    ExpressionError
        If the text is not an expression over the allowed names and functions.

    Examples
    --------
    >>> K = sympy.Symbol("K")
    >>> parse_expression("1/K", {"K": K})
    1/K
    >>> parse_expression("__import__('os')", {"K": K})
    Traceback (most recent call last):
    ...
    bgc.bondgraph.errors.ExpressionError: unknown function '__import__'; known: ...
    """
    if isinstance(text, bool):
        raise ExpressionError(f"expected an expression, found the boolean {text}")
    if isinstance(text, int | float):
        if isinstance(text, float) and not math.isfinite(text):
            raise ExpressionError(f"expected a finite number, found {text!r}")
        return _doubles_only(
            sympy.Integer(text) if isinstance(text, int) else sympy.Float(repr(text))
        )
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression, found {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
    if not text.strip():
        raise ExpressionError("expected an expression, found an empty string")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"not a valid expression: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError):
        raise ExpressionError("expression is too deeply nested") from None
    try:
        return _doubles_only(_Translator(names)(tree))
    except RecursionError:
        raise ExpressionError("expression is too deeply nested") from None


def _doubles_only(expression: sympy.Expr) -> sympy.Expr:
    """The expression, if every constant part of it (after sympy's folding) is a real number
    that a double holds: no division by zero, no log of 0 or of a negative number, no
    ``exp(1000)``."""
    for constant in _constant_parts(expression):
        if constant.has(sympy.zoo, sympy.oo, sympy.nan):
            raise ExpressionError(
                "expected a finite expression, found an infinite or undefined "
                "value (a division by zero or log(0))"
            )
        if constant.is_Rational:  # exact: an integer may be too long to evaluate
            try:
                value = complex(float(constant))
            except OverflowError:
                value = complex(math.inf)
        else:
            try:
                value = complex(constant.evalf(30))
            except (TypeError, ValueError, OverflowError):
                raise ExpressionError(f"expected a real number, found {constant}") from None
        if not (math.isfinite(value.real) and math.isfinite(value.imag)):
            digits = len(str(abs(constant.p))) if constant.is_Rational else None
            found = f"a number of {digits} digits" if digits else f"{constant}"
            raise ExpressionError(f"expected numbers that a double holds, found {found}")
        if abs(value.imag) > 1e-12 * max(1.0, abs(value.real)):
            raise ExpressionError(
                f"expected a real expression, found {constant}, which is "
                "complex (the root or log of a negative number?)"
            )
    return expression


def _constant_parts(expression: sympy.Basic):
    """The largest subexpressions that hold no symbol (each evaluated once)."""
    if not expression.free_symbols:
        yield expression
        return
    for argument in expression.args:
        yield from _constant_parts(argument)


def parse_law(
    text: object, allowed: Mapping[str, str], names: Mapping[str, sympy.Symbol]
) -> tuple[str, str, sympy.Expr, sympy.Symbol]:
    """Parse a constitutive law such as ``"e = R0*f + c*f**3"``.

    Parameters
    ----------
    text : str
        ``"<output> = <expression of the input>"``.
    allowed : mapping of str to str
        Allowed forms, output variable -> input variable (``{"e": "f", "f": "e"}``).
    names : mapping of str to sympy.Symbol
        Model names the right-hand side may use besides its input variable.

    Returns
    -------
    output, input : str
        The law's variables, e.g. ``"e"`` and ``"f"``.
    expression : sympy.Expr
        The right-hand side, in terms of ``variable``.
    variable : sympy.Symbol
        The symbol standing for the input variable in ``expression``.

    Raises
    ------
    ExpressionError
        If the text is not of an allowed form.
    """
    forms = " or ".join(f'"{out} = g({inp})"' for out, inp in allowed.items())
    if not isinstance(text, str) or text.count("=") != 1:
        raise ExpressionError(f"expected a law of the form {forms}, found {text!r}")
    left, right = (part.strip() for part in text.split("="))
    if left not in allowed:
        raise ExpressionError(f"expected a law of the form {forms}, found {text!r}")
    variable_name = allowed[left]
    clash = (set(allowed) | set(allowed.values())) & set(names)
    if clash:
        raise ExpressionError(
            f"the law's variables {sorted(allowed)} clash with model names {sorted(clash)}"
        )
    variable = sympy.Symbol(f"__law_{variable_name}", real=True)
    expression = parse_expression(right, {**names, variable_name: variable})
    return left, variable_name, expression, variable
