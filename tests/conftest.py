"""Shared helpers for the tests: paths and compiling zoo models."""

from __future__ import annotations

from pathlib import Path

import pytest
import sympy

from bgc.bondgraph.equations import Equations
from bgc.bondgraph.model import Model
from bgc.bondgraph.plant import Plant
from bgc.pipeline import Compiled, run, run_text

# The test profiles (default; ci when CI is set): hypothesis settings, the slow tests and the
# number of random cases. See tests/profiles.py.
pytest_plugins = ("tests.profiles",)

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"


def compile_text(text: str) -> Plant:
    """The plant of a model given as YAML text: the chain up to the ``plant`` stage."""
    return run_text(text, "test.yaml", until="plant").plant


def compile_zoo(name: str) -> Plant:
    """The same for ``models/<name>.yaml``."""
    return run(MODELS / f"{name}.yaml", until="plant").plant


def plant_of(model: Model) -> Plant:
    """The same for a model built or changed in code."""
    return run(Compiled.of_model(model), until="plant").plant


def same(a: sympy.Expr, b: sympy.Expr) -> bool:
    """Symbolic equality: ``simplify(a - b) == 0``."""
    return sympy.simplify(sympy.sympify(a) - sympy.sympify(b)) == 0


def symbols_of(equations: Equations) -> dict[str, sympy.Symbol]:
    """Every model name and state as the symbol bgc uses (real=True)."""
    names = dict(equations.model.symbols)
    names.update({s.name: s for s in equations.state_symbols})
    names.update({d.symbol.name: d.symbol for d in equations.input_derivatives})
    return names


@pytest.fixture(scope="session")
def manipulator() -> Plant:
    return compile_zoo("single_link_manipulator")


def driven_rl(
    name: str = "driven", R: float = 1.0, L: float = 0.5, b: float = 0.3, sections: str = ""
) -> str:
    """YAML of a series R-L circuit driven by the known source sin(t): resistor law
    e = R f + b tanh(f), inductance L, a current sensor y; by hand its ARR is
    L y' + R y + b tanh(y) - sin(t). ``sections`` is appended (observer, detection)."""
    return f"""
bgc: 1
name: {name}
parameters: {{R: {R}, L: {L}, b: {b}}}
elements:
  src: {{type: Se, effort: "sin(t)"}}
  j: {{type: "1"}}
  r: {{type: R, law: "e = R*f + b*tanh(f)"}}
  i: {{type: I, inertance: L}}
  y: {{type: Df, measures: flow}}
bonds: [src -> j, j -> r, j -> i, j -> y]
{sections}"""
