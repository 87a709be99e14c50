"""Adapter for the PyPI package ``BondGraphTools``: ``model.constitutive_relations``.

The relations are implicit ODEs ``dx_i + ... = 0`` in the states ``x_i`` and the control
``u_0`` (the effort of the ``Se``). Parameters must be numbers or single symbols (an
expression such as ``1/k_s`` is rejected or turned into a control), so the chain gets
symbolic ``m``, ``b`` and a compliance symbol ``c`` standing for ``1/k_s``. Run by
``child.py`` in the peer's own environment.
"""

from __future__ import annotations

from typing import Any

import BondGraphTools as bgt
import sympy as sp


def derive(n: int) -> Any:
    """Build the chain of ``n`` cells and derive its constitutive relations."""
    m, b, c = sp.Symbol("m"), sp.Symbol("b"), sp.Symbol("c")
    model = bgt.new(name="chain")
    src = bgt.new("Se", name="src")
    j = bgt.new("1", name="j1")
    bgt.add(model, src, j)
    bgt.connect(src, j)
    for k in range(1, n + 1):
        inertia = bgt.new("I", name=f"I_{k}", value=m)
        resistor = bgt.new("R", name=f"R_{k}", value=b)
        zero = bgt.new("0", name=f"c{k}")
        spring = bgt.new("C", name=f"C_{k}", value=c)
        bgt.add(model, inertia, resistor, zero, spring)
        bgt.connect(j, inertia)
        bgt.connect(j, resistor)
        bgt.connect(j, zero)
        bgt.connect(zero, spring)
        if k < n:
            j = bgt.new("1", name=f"j{k + 1}")
            bgt.add(model, j)
            bgt.connect(zero, j)
    return model, model.constitutive_relations


def state_equations(result: Any, n: int) -> dict[str, Any]:
    """Solve each relation for its ``dx_i`` and name the states ``p_k``, ``q_k``."""
    model, relations = result
    renaming: dict[Any, Any] = {}
    rate_of: dict[str, str] = {}
    for x, (component, var) in model.state_vars.items():
        name = f"{var[0]}_{component.name.split('_')[1]}"
        renaming[sp.Symbol(x)] = sp.Symbol(name)
        rate_of[f"d{x}"] = name
    for u in model.control_vars:
        renaming[sp.Symbol(u)] = sp.Symbol("F")
    out = {}
    for relation in relations:
        (dx,) = [s for s in relation.free_symbols if s.name in rate_of]
        relation = sp.expand(
            relation.subs({s: renaming.get(sp.Symbol(s.name), s) for s in relation.free_symbols})
        )
        coeff = relation.coeff(dx)
        out[rate_of[dx.name]] = -(relation - coeff * dx) / coeff
    return out
