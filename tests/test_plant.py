"""The plant split x' = A x + B u + phi, y = C x + D u + phi_y, and its Lipschitz bound.

References: the paper's section-4 matrices corrected by ERRATA 1-5 (A(2,3) = -1/Jl,
A(3,4) = 0, B = 4.6e-3, m·g·h = 0.3087), and hand-derived nonlinear examples.
"""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import sympy

from bgc.bondgraph.generators import chain_model_text
from bgc.codegen.json_report import compiled_document

from .conftest import compile_text, same
from .test_errors import GOOD

PAPER_A = np.array(
    [  # with ERRATA 1 (A[1, 2]) and 2 (A[2, 3]) applied
        [-1.2432, -0.1800, 0, 0],
        [270.2703, 0, -107.5269, 0],
        [0, 0.1800, 0, 0],
        [0, 0, 107.5269, 0],
    ]
)


def dense(matrix, values) -> np.ndarray:
    out = np.zeros(matrix.shape)
    for (i, j), e in matrix.entries.items():
        out[i, j] = float(e.subs(values))
    return out


def test_manipulator_matrices_match_the_corrected_paper(manipulator):
    values = manipulator.equations.model.parameter_values
    np.testing.assert_allclose(dense(manipulator.A, values), PAPER_A, atol=5e-5, rtol=1e-4)
    np.testing.assert_allclose(dense(manipulator.B, values), [[0.08], [0.0], [0.0], [0.0]])
    np.testing.assert_allclose(dense(manipulator.C, values), [[0, 1, 0, 1], [0, 0, 0, 1]])
    assert manipulator.D.entries == {}
    assert all(f == 0 for f in manipulator.phi_y)
    theta = sympy.Symbol("theta_l", real=True)
    m, g, h = (manipulator.equations.model.symbols[k] for k in "mgh")
    assert [
        same(f, e)
        for f, e in zip(manipulator.phi, [0, 0, -m * g * h * sympy.sin(theta), 0], strict=True)
    ] == [True] * 4


def test_manipulator_a_is_marginally_stable(manipulator):
    # ERRATA 5: the A derived from (68)-(71) is marginally stable (printed A is not).
    values = manipulator.equations.model.parameter_values
    eigenvalues = np.linalg.eigvals(dense(manipulator.A, values))
    assert max(eigenvalues.real) < 1e-9
    assert max(np.linalg.eigvals(PAPER_A).real) < 1e-9


def test_manipulator_nonlinearity_and_lipschitz_bound(manipulator):
    nonlinearity = manipulator.nonlinearity
    theta = sympy.Symbol("theta_l", real=True)
    assert nonlinearity.psi == (sympy.sin(theta),)
    (((row, col), coefficient),) = nonlinearity.G.entries.items()
    assert (row, col) == (2, 0)
    values = manipulator.equations.model.parameter_values
    assert math.isclose(float(coefficient.subs(values)), -0.21 * 9.8 * 0.15)
    assert nonlinearity.reads == (3,)
    assert manipulator.lipschitz.globally_lipschitz
    assert math.isclose(manipulator.lipschitz.bound, 0.3087, rel_tol=1e-12)  # ERRATA 4


DUFFING = """\
bgc: 1
name: duffing
parameters: {m: 1.0, b: 0.1, k1: 1.0, k3: 0.5}
inputs: [F]
elements:
  src: {type: Se, effort: F}
  j: {type: "1"}
  mass: {type: I, inertance: m}
  damper: {type: R, resistance: b}
  spring: {type: C, law: "e = k1*q + k3*q**3"}
  x: {type: Df, measures: displacement, signal: pos}
bonds: [src -> j, j -> mass, j -> damper, j -> spring, j -> x]
"""


def test_cubic_spring_is_split_and_not_globally_lipschitz():
    # m x'' = F - b x' - k1 x - k3 x^3 with p = m x', q = x.
    plant = compile_text(DUFFING)
    eqs = plant.equations
    names = {s.name: s for s in eqs.state_symbols} | dict(eqs.model.symbols)
    p, q, F, b, m, k1, k3 = (names[k] for k in ("p_mass", "q_spring", "F", "b", "m", "k1", "k3"))
    assert same(eqs.rates[p], F - b * p / m - k1 * q - k3 * q**3)
    assert same(eqs.rates[q], p / m)
    assert eqs.outputs["x"] == q  # displacement of the spring = the mass position
    assert same(plant.A.entries[(0, 1)], -k1) and same(plant.B.entries[(0, 0)], 1)
    assert same(plant.phi[0], -k3 * q**3) and plant.phi[1] == 0
    assert not plant.lipschitz.globally_lipschitz
    assert plant.lipschitz.unbounded == ((0, "q_spring"),)
    document = compiled_document(plant)
    assert document["plant"]["lipschitz"]["bound"] is None
    json.dumps(document, allow_nan=False)


def test_input_times_nonlinearity_is_not_lipschitz_uniformly_in_u():
    text = GOOD.replace("effort: V}", "effort: V*sin(vc)}").replace(
        "  c:   {type: C, capacitance: C}",
        '  c:   {type: C, capacitance: C}\n  n: {type: "0"}\n  c2: {type: C, capacitance: C}\n'
        "  vm: {type: De, measures: effort, signal: vc}",
    )
    text = text.replace("  - j -> c\n", "  - j -> c\n  - j -> n\n  - n -> c2\n  - n -> vm\n")
    plant = compile_text(text)
    assert not plant.lipschitz.globally_lipschitz
    assert plant.nonlinearity.reads_inputs == (0,)


def test_bounded_nonlinearity_with_several_terms():
    # phi = [-a*tanh(x1) + c*cos(x2), ...]: Jacobian entries bounded by a and c.
    text = """\
    bgc: 1
    name: bounded
    parameters: {a: 2.0, c: 0.5}
    inputs: []
    elements:
      s: {type: Se, effort: "-a*tanh(x1) + c*cos(x2)"}
      j: {type: "1"}
      i1: {type: I, inertance: 1}
      d1: {type: Df, measures: displacement, signal: x1}
      s2: {type: Sf, flow: "0.1*x1"}
      n: {type: "0"}
      c2: {type: C, capacitance: 1}
      d2: {type: De, measures: effort, signal: e2}
      j2: {type: "1"}
      i2: {type: I, inertance: 1}
      d3: {type: Df, measures: displacement, signal: x2}
    bonds: [s -> j, j -> i1, j -> d1, s2 -> n, n -> c2, n -> d2, n -> j2, j2 -> i2, j2 -> d3]
    """
    plant = compile_text(textwrap.dedent(text))
    lipschitz = plant.lipschitz
    assert lipschitz.globally_lipschitz
    # phi row p_i1 = -a*tanh(x1) + c*cos(x2): |d/dx1| <= a, |d/dx2| <= c (0.1*x1 is linear).
    magnitudes = sorted(v for _, _, v in lipschitz.entries)
    assert magnitudes == [0.5, 2.0]
    assert math.isclose(lipschitz.bound, math.hypot(2.0, 0.5))


def test_large_chain_matrices_are_sparse():
    plant = compile_text(chain_model_text(300))
    assert plant.A.shape == (600, 600)
    # p rows: 2 entries for the first mass, 3 for the others; q rows: 2, 1 for the last.
    assert len(plant.A.entries) == 2 + 3 * 299 + 2 * 299 + 1
    document = compiled_document(plant)
    assert len(document["plant"]["A"]["entries"]) == len(plant.A.entries)
    assert all(entry["value"] is not None for entry in document["plant"]["A"]["entries"])
