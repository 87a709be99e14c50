"""Shared helpers for the tests: paths, compiling zoo models (once per session), running the
command line and building linear plants for the observer design."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sympy

from bgc.bondgraph.equations import Equations
from bgc.bondgraph.model import Model
from bgc.bondgraph.plant import Plant
from bgc.cli import main
from bgc.pipeline import COMPILE, Compiled, render, run, run_text, write_outputs
from bgc.synthesis.lmi import PlantData

# The test profiles (default; ci when CI is set): hypothesis settings, the slow tests and the
# number of random cases. See tests/profiles.py.
pytest_plugins = ("tests.profiles",)

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
#: The zoo: the stems of models/*.yaml.
ZOO = sorted(p.stem for p in MODELS.glob("*.yaml"))
#: The C compiler the tests build generated C with ("" when there is none), the tests that
#: need it, and the strict flags the generated C must compile with.
CC = shutil.which("cc") or shutil.which("gcc") or ""
needs_cc = pytest.mark.skipif(not CC, reason="no C compiler")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-pedantic"]
#: The paper's example (the single-link manipulator) as YAML, and its m g h.
EXAMPLE = (MODELS / "single_link_manipulator.yaml").read_text(encoding="utf-8")
MGH = 0.21 * 9.8 * 0.15


def compile_text(text: str) -> Plant:
    """The plant of a model given as YAML text: the chain up to the ``plant`` stage."""
    return run_text(text, "test.yaml", until="plant").plant


def plant_of(model: Model) -> Plant:
    """The same for a model built or changed in code."""
    return run(Compiled.of_model(model), until="plant").plant


def same(a: sympy.Expr, b: sympy.Expr) -> bool:
    """Symbolic equality: ``simplify(a - b) == 0``."""
    return sympy.simplify(sympy.sympify(a) - sympy.sympify(b)) == 0


def assert_evalf(value: float, expression: sympy.Expr, point: dict) -> None:
    """A generated number is ``evalf(30)`` of its expression at the point, to 1e-12 of the
    sum of the magnitudes of the expanded expression's terms there."""
    reference = expression.xreplace(point).evalf(30)
    terms = sympy.Add.make_args(sympy.expand(expression))
    scale = float(sum(abs(t.xreplace(point).evalf(30)) for t in terms))
    assert abs(value - float(reference)) <= 1e-12 * max(scale, 1e-300), (expression, point)


def symbols_of(equations: Equations) -> dict[str, sympy.Symbol]:
    """Every model name and state as the symbol bgc uses (real=True)."""
    names = dict(equations.model.symbols)
    names.update({s.name: s for s in equations.state_symbols})
    names.update({d.symbol.name: d.symbol for d in equations.input_derivatives})
    return names


@pytest.fixture(scope="session")
def manipulator(zoo: dict[str, Compiled]) -> Plant:
    return zoo["single_link_manipulator"].plant


@pytest.fixture(scope="session")
def paper() -> PlantData:
    """The numeric plant of the observer design of the paper's example."""
    from bgc.synthesis.setup import observer_setup

    return observer_setup(compile_text(EXAMPLE)).data


@pytest.fixture(scope="session")
def zoo() -> dict[str, Compiled]:
    """Every zoo model through the chain of ``bgc compile`` (up to the ``ir`` stage). The
    stages give frozen values and :func:`run` never changes a run, so the tests share them."""
    return {name: run(MODELS / f"{name}.yaml", (*COMPILE, "ir")) for name in ZOO}


@pytest.fixture(scope="session")
def zoo_outdirs(zoo: dict[str, Compiled], tmp_path_factory: pytest.TempPathFactory):
    """The folder of each zoo model with the files ``bgc compile`` writes for it (JSON,
    report, Python and C residuals; not timings.json). Tests only read these files."""
    result = {}
    for name, compiled in zoo.items():
        result[name] = tmp_path_factory.mktemp("zoo") / name
        write_outputs(render(compiled), result[name])
    return result


def bgc(*args: object) -> int:
    """``bgc ARGS...`` run in this process (arguments made strings): the exit status."""
    return main([str(a) for a in args])


def compile_cli(tmp_path: Path, model: str | Path, *options: str, status: int = 0) -> Path:
    """``bgc compile -q`` of a model file (or of YAML text, written to tmp_path/model.yaml)
    into tmp_path/out, checking the exit status; the output folder."""
    if isinstance(model, str):
        tmp_path.mkdir(parents=True, exist_ok=True)
        path = tmp_path / "model.yaml"

        path.write_text(model, encoding="utf-8")
        model = path
    assert bgc("compile", model, "-o", tmp_path / "out", "-q", *options) == status
    return tmp_path / "out"


def build_c(output: Path, *arguments: object) -> Path:
    """``cc ARGUMENTS... -o OUTPUT``, which must succeed (its messages otherwise); OUTPUT."""
    command = [CC, *map(str, arguments), "-o", str(output)]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    return output


def assert_same_steps(a: list[dict], b: list[dict], keys=("e", "r", "J", "iearr")) -> None:
    """Two detectors' steps agree in each of ``keys`` to 1e-9 of the largest value of the
    first's (NaN where it is NaN): e differs by round-off (C loops against numpy products),
    and the derivative estimates divide it by powers of dt, so each key has its own scale."""
    for key in keys:
        reference = np.array([s[key] for s in a])
        np.testing.assert_allclose(
            np.array([s[key] for s in b]),
            reference,
            rtol=0,
            atol=1e-9 * np.nanmax(np.abs(reference)),
        )


def assert_close(values: np.ndarray, reference: np.ndarray, rtol: float = 1e-9) -> None:
    """NaN exactly where the reference is NaN, elsewhere equal to ``rtol`` (and to 1e-12 of
    the reference's largest magnitude)."""
    np.testing.assert_array_equal(np.isnan(values), np.isnan(reference))
    atol = 1e-12 * np.nanmax(np.abs(reference))
    np.testing.assert_allclose(values, reference, rtol=rtol, atol=atol)


def document(out: Path) -> dict[str, Any]:
    """The JSON document in an output folder of ``bgc compile``."""
    (path,) = (p for p in out.glob("*.json") if p.name != "timings.json")
    return json.loads(path.read_text(encoding="utf-8"))


def linear_plant(
    A: np.ndarray,
    C: np.ndarray,
    D1: np.ndarray | None = None,
    Q1: np.ndarray | None = None,
    G: np.ndarray | None = None,
    H: np.ndarray | None = None,
    lipschitz: float = 0.0,
    psi_lipschitz: float = 0.0,
    **blocks: Any,
) -> PlantData:
    """The observer-design plant ``x' = A x + D1 d + Q1 f + G psi(H x)``, ``y = C x + D2 d +
    Q2 f`` with no columns for what is not given, and ``D2``, ``Q2`` zero unless given in
    ``blocks`` (with the scales of balanced coordinates)."""
    n, p = A.shape[0], C.shape[0]
    D1 = np.zeros((n, 0)) if D1 is None else D1
    Q1 = np.zeros((n, 0)) if Q1 is None else Q1
    G = np.zeros((n, 0)) if G is None else G
    H = np.zeros((0, n)) if H is None else H
    parts = {"D2": np.zeros((p, D1.shape[1])), "Q2": np.zeros((p, Q1.shape[1])), **blocks}
    return PlantData(
        A=A, C=C, D1=D1, Q1=Q1, G=G, H=H, lipschitz=lipschitz, psi_lipschitz=psi_lipschitz, **parts
    )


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


#: The one-state RC circuit in SI units (charge in C, pressure in V), a disturbance on the
#: voltage measurement; ``{cv}``, ``{rl}`` are the parameters.
RC = """bgc: 1
name: rc
parameters:
  Cv: {{value: {cv}}}
  Rl: {{value: {rl}}}
inputs: [Q]
elements:
  src: {{type: Sf, flow: Q}}
  j: {{type: "0"}}
  c: {{type: C, capacitance: Cv}}
  r: {{type: R, resistance: Rl}}
  P: {{type: De, measures: effort}}
bonds: [src -> j, j -> c, j -> r, j -> P]
{extra}observer: {{{observer}}}
"""


def rc_circuit(
    cv: float = 1e-6, rl: float = 1000.0, observer: str = "", disturbance: bool = False
) -> str:
    """The RC circuit's YAML; ``disturbance`` adds one on the voltage measurement."""
    extra = "disturbances: [{name: d_v, at: P}]\n" if disturbance else ""
    return RC.format(cv=cv, rl=rl, extra=extra, observer=observer)


def lmi_38(data: PlantData, found: Any, structured: bool = False) -> np.ndarray:
    """The quadratic-form matrix of the paper's (38) in the user's units, from the design's P
    and L (hand-written: the Lyapunov derivative, Lemma 2, e_y^T e_y and mu^2 d^T d).

    ``e^T (A_cl^T P + P A_cl + 2 beta P + P P + gamma^2 I + C^T C) e + 2 e^T (P D_cl + C^T D2) d
    + d^T (D2^T D2 - mu^2 I) d <= 0``; for the structured form phi's increment is ``G w`` with
    ``|w| <= gamma |H e|``, and Young's inequality with weight tau gives
    ``P G G^T P / tau + tau gamma^2 H^T H`` in place of ``P P + gamma^2 I`` (neither term
    without a nonlinearity).
    """
    P, L, beta = found.variables["P"], found.L, found.settings.beta
    gamma, mu = found.gamma, found.mu or 0.0
    a_cl = data.A - L @ data.C
    d_cl = data.D1 - L @ data.D2
    tau = found.variables.get("tau", 1.0)
    if data.G.shape[1] == 0 or gamma == 0:
        bound = np.zeros_like(P)
    elif structured:
        bound = P @ data.G @ data.G.T @ P / tau + tau * gamma**2 * data.H.T @ data.H
    else:
        bound = P @ P + gamma**2 * np.eye(data.n)
    corner = a_cl.T @ P + P @ a_cl + 2 * beta * P + bound + data.C.T @ data.C
    cross = P @ d_cl + data.C.T @ data.D2
    full = np.block(
        [[corner, cross], [cross.T, data.D2.T @ data.D2 - mu**2 * np.eye(data.disturbances)]]
    )
    return (full + full.T) / 2
