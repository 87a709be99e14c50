"""The expression printers of the generated code against sympy's own arithmetic.

Each printed expression is evaluated (Python: ``eval`` with numpy; C: compiled with the
strict flags and called through ctypes) and compared with ``evalf(30)`` of the expression at
the same point; the expressions are fixed corner cases (signs, divisions, powers,
parenthesisation, functions, the fallback) and seeded random trees.
"""

from __future__ import annotations

import ctypes
import random

import numpy as np
import pytest
import sympy
from sympy.printing.c import C99CodePrinter

from bgc.codegen.c_module import _PRINT as C
from bgc.codegen.printing import ExpressionPrinter
from bgc.codegen.python_module import _PRINT as PYTHON

from .conftest import STRICT, build_c, needs_cc

x, y, z = sympy.symbols("x y z")
POINT = {x: sympy.Rational(7, 10), y: sympy.Rational(13, 10), z: sympy.Rational(23, 10)}

CORNERS = [
    x + y,
    x - 2 * y,
    -x * y / z,
    x**2 / (y * z**3),
    1 / x,
    1 / (x + y),
    -((x + y) ** 3),
    sympy.sqrt(x),
    1 / sympy.sqrt(x + y),
    x ** sympy.Rational(1, 3),
    sympy.sin(x) ** 2,
    sympy.Rational(1, 3) * x - sympy.Float(0.5) * y,
    sympy.Abs(x - y),
    sympy.pi * x,
    x**y,
    2**x,
    x**-y,
    x**6,
    x**-6,
    sympy.exp(-x / y),
    sympy.atan2(x, y),
    sympy.Integer(-3),
    sympy.Float(1e300) * x,
    sympy.Float(1.5) * x**-2,
    -(x**2),
    (-x) ** 3,
    (x - y) ** -2,
    -1 / (x * y),
    x / (y / z),
    sympy.Mul(-1, x + y, evaluate=False),
    sympy.Rational(-5, 7),
    sympy.Piecewise((x, x > 1), (y, True)),
    sympy.sign(x - y) * z,
    sympy.log(x * y + z),
    sympy.cos(x) ** -1,
    y ** sympy.Rational(-3, 2),
    sympy.tanh(x - z) / (1 + x**2),
    sympy.Max(x, y),
    sympy.Min(x, y, z - 1),
    sympy.Max(x, -y) * 2,
    x - (y - z),
    sympy.Integer(10) ** 20 * x,
    x - sympy.Integer(2) ** 40,
    sympy.Integer(3) ** 50 / y,
    x * (y - z) ** 2 - (x + y) / (z - x),
]


def _random_expression(rng: random.Random, depth: int) -> sympy.Expr:
    if depth == 0 or rng.random() < 0.2:
        return rng.choice(
            [
                x,
                y,
                z,
                sympy.Integer(rng.randint(-4, 4)) or sympy.Integer(1),
                sympy.Rational(rng.randint(-9, 9) or 1, rng.randint(2, 7)),
                sympy.Float(rng.uniform(-3, 3)),
            ]
        )
    a, b = _random_expression(rng, depth - 1), _random_expression(rng, depth - 1)
    kind = rng.randrange(8)
    if kind == 0:
        return a + b
    if kind == 1:
        return a - b
    if kind == 2:
        return a * b
    if kind == 3:
        return a / (b**2 + 1)
    if kind == 4:
        return a ** rng.randint(-4, 6) if a != 0 else b
    if kind == 5:
        return sympy.sqrt(a**2 + 1)
    if kind == 6:
        return rng.choice([sympy.sin, sympy.cos, sympy.atan, sympy.tanh])(a)
    return sympy.exp(-(a**2)) * b


RANDOM = [_random_expression(random.Random(seed), 4) for seed in range(60)]
EXPRESSIONS = [e for e in CORNERS + RANDOM if e.free_symbols or e.is_number]


def _reference(e: sympy.Expr) -> float:
    return float(e.subs(POINT).evalf(30))


def _close(value: float, reference: float) -> bool:
    return bool(np.isclose(value, reference, rtol=1e-12, atol=1e-300))


def test_python_text_evaluates_to_the_expression():
    names = {x: "a", y: "b", z: "c"}
    scope = {"numpy": np, "a": np.array([0.7]), "b": np.array([1.3]), "c": np.array([2.3])}
    for e in EXPRESSIONS:
        text = PYTHON(e, names)
        value = np.asarray(eval(text, scope), dtype=float).ravel()[0]
        assert _close(value, _reference(e)), (e, text, value)


@needs_cc
def test_c_text_evaluates_to_the_expression(tmp_path):
    names = {x: "p->x", y: "p->y", z: "p->z"}
    lines = ["#include <math.h>", "struct point { double x, y, z; };"]
    for i, e in enumerate(EXPRESSIONS):
        lines.append(f"double f{i}(const struct point *p) {{ (void)p; return {C(e, names)}; }}")
    source = tmp_path / "printed.c"
    source.write_text("\n".join(lines) + "\n", encoding="utf-8")
    lib = ctypes.CDLL(
        str(build_c(tmp_path / "printed.so", *STRICT, "-shared", "-fPIC", source, "-lm"))
    )

    class Point(ctypes.Structure):
        _fields_ = [("x", ctypes.c_double), ("y", ctypes.c_double), ("z", ctypes.c_double)]

    point = Point(0.7, 1.3, 2.3)
    for i, e in enumerate(EXPRESSIONS):
        function = getattr(lib, f"f{i}")
        function.restype = ctypes.c_double
        function.argtypes = [ctypes.POINTER(Point)]
        value = function(ctypes.byref(point))
        assert _close(value, _reference(e)), (e, C(e, names), value)


def test_text_is_the_same_in_every_run_and_names_are_substituted():
    e = x * (y - z) ** 2 - (x + y) / (z - x)
    assert C(e, {x: "p->x"}) == C(e, {x: "p->x"})
    assert "p->x" in C(e, {x: "p->x"}) and "x" not in C(e, {x: "q"}).replace("q", "")
    assert ExpressionPrinter("c", C99CodePrinter().doprint).functions["Abs"] == "fabs"
    with pytest.raises(ValueError, match="unknown language"):
        ExpressionPrinter("fortran", C99CodePrinter().doprint)
