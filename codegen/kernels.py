"""The symbolic IR of generated code: kernels, apart from the printers.

A :class:`Kernel` is a vectorised function of named sample slots (one array per slot) and
parameters, returning a tuple of expressions. :func:`kernel` runs ``sympy.cse`` over all its
expressions together and sorts the common subexpressions into those that read only
parameters (computed once, outside the sample loop) and those that read samples. The IR of
a whole module (:mod:`bgc.codegen.ir`) is made of kernels; the printers
(:mod:`bgc.codegen.python_module`, :mod:`bgc.codegen.c_module`) only print them and make no
algebraic decisions.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass

import sympy
from sympy.core.function import UndefinedFunction

from bgc.bondgraph.model import TIME


@dataclass(frozen=True)
class Kernel:
    """``outputs = f(slots; parameters)`` after common-subexpression elimination.

    Attributes
    ----------
    name : str
        The function's name in generated code.
    slots : tuple of sympy.Symbol
        Per-sample inputs, in argument order.
    parameters : tuple of sympy.Symbol
        The parameters the kernel reads, sorted by name.
    hoisted : tuple of (Symbol, Expr)
        Subexpressions of parameters only, in dependency order.
    shared : tuple of (Symbol, Expr)
        Subexpressions that read slots, in dependency order.
    outputs : tuple of Expr
        The results, in terms of slots, parameters and the two kinds of subexpressions.
    """

    name: str
    slots: tuple[sympy.Symbol, ...]
    parameters: tuple[sympy.Symbol, ...]
    hoisted: tuple[tuple[sympy.Symbol, sympy.Expr], ...]
    shared: tuple[tuple[sympy.Symbol, sympy.Expr], ...]
    outputs: tuple[sympy.Expr, ...]


def kernel(
    name: str,
    expressions: Sequence[sympy.Expr],
    slots: Sequence[sympy.Symbol],
    parameters: Collection[sympy.Symbol],
) -> Kernel:
    """Build a kernel; every free symbol of ``expressions`` must be a slot or a parameter.

    ``parameters`` is only asked whether it holds a symbol: a set (or frozenset) is used as
    it is, so that a caller building many kernels of one model pays for its parameters once;
    any other collection is made into a set. The cost is then that of ``sympy.cse`` over
    ``expressions``, whatever the number of parameters of the model.

    Examples
    --------
    >>> x, k = sympy.symbols("x k")
    >>> K = kernel("f", [sympy.sin(x) * k**2, sympy.cos(x) * k**2], [x], [k])
    >>> K.hoisted, len(K.outputs)
    (((_p0, k**2),), 2)
    """
    parameter_set = parameters if isinstance(parameters, AbstractSet) else frozenset(parameters)
    slot_set = set(slots)
    free = set().union(*(sympy.sympify(e).free_symbols for e in expressions), set())
    unknown = {s for s in free if s not in slot_set and s not in parameter_set}
    if unknown:
        raise ValueError(
            f"kernel {name}: symbols that are neither slots nor parameters: "
            f"{sorted(map(str, unknown))}"
        )
    temporaries = sympy.numbered_symbols("_t")
    replacements, reduced = sympy.cse(list(expressions), symbols=temporaries, order="canonical")
    parameter_only: set[sympy.Symbol] = set()
    hoisted, shared = [], []
    renamed_p = sympy.numbered_symbols("_p")
    renamed_s = sympy.numbered_symbols("_s")
    rename: dict[sympy.Symbol, sympy.Symbol] = {}
    for symbol, value in replacements:
        value = value.xreplace(rename)
        if all(s in parameter_set or s in parameter_only for s in value.free_symbols):
            new = next(renamed_p)
            parameter_only.add(new)
            hoisted.append((new, value))
        else:
            new = next(renamed_s)
            shared.append((new, value))
        rename[symbol] = new
    used = {s for s in free if s in parameter_set}
    return Kernel(
        name=name,
        slots=tuple(slots),
        parameters=tuple(sorted(used, key=lambda s: s.name)),
        hoisted=tuple(hoisted),
        shared=tuple(shared),
        outputs=tuple(e.xreplace(rename) for e in reduced),
    )


def signal_atoms(expression: sympy.Expr) -> dict[tuple[str, int], sympy.Expr]:
    """The sampled signals an ARR-style expression reads: ``(name, derivative order) -> atom``.

    Measured and known signals are undefined functions of time, ``y1(t)``, and their
    derivatives; a known function such as ``sin(t)`` is not a signal.

    Examples
    --------
    >>> t = TIME
    >>> y = sympy.Function("y")(t)
    >>> sorted(signal_atoms(y.diff(t, 2) + sympy.sin(t) * y))
    [('y', 0), ('y', 2)]
    """
    atoms: dict[tuple[str, int], sympy.Expr] = {}
    for d in expression.atoms(sympy.Derivative):
        if isinstance(d.expr.func, UndefinedFunction):
            atoms[d.expr.func.__name__, int(d.derivative_count)] = d
    for f in expression.atoms(sympy.Function):
        if isinstance(f.func, UndefinedFunction) and f.args == (TIME,):
            atoms.setdefault((f.func.__name__, 0), f)
    return atoms
