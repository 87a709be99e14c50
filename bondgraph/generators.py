"""Generated models: the chain of N mass-spring-damper cells used in tests and benchmarks."""

from __future__ import annotations


def chain_model_text(
    cells: int, velocity_sensors: bool = False, cell_parameters: bool = False
) -> str:
    """YAML text of a chain of ``cells`` identical cells.

    ``Se:F -> 1{I, R} -> 0{C} -> 1{I, R} -> 0{C} -> ...``: cell k is a mass
    (1-junction ``j<k>`` with ``I_<k>`` and damper ``R_<k>``) followed by a spring
    (0-junction ``c<k>`` with ``C_<k>``) to the next mass; the last spring is tied
    to a wall. All storage is in integral causality: 2·cells states.

    Parameters
    ----------
    cells : int
        Number of cells (at least 1).
    velocity_sensors : bool
        Put a flow detector ``v<k>`` on every 1-junction.
    cell_parameters : bool
        Give every cell its own parameters ``m_<k>``, ``b_<k>`` and ``k_s_<k>`` (3·cells
        parameters, with the values of the shared ``m``, ``b`` and ``k_s``) instead of the
        three shared by all cells.

    Examples
    --------
    >>> text = chain_model_text(2)
    >>> text.count("type: I"), text.count("->")
    (2, 10)
    >>> print(chain_model_text(2, cell_parameters=True).split("inputs")[0].split("parameters")[1])
    :
      m_1: 1.0
      b_1: 0.5
      k_s_1: 2.0
      m_2: 1.0
      b_2: 0.5
      k_s_2: 2.0
    <BLANKLINE>
    """
    if cells < 1:
        raise ValueError("a chain needs at least one cell")
    lines = [
        "bgc: 1",
        f"name: chain_{cells}",
        f"description: Chain of {cells} mass-spring-damper cells driven by a force F.",
    ]
    if cell_parameters:
        lines.append("parameters:")
        for k in range(1, cells + 1):
            lines += [f"  m_{k}: 1.0", f"  b_{k}: 0.5", f"  k_s_{k}: 2.0"]
    else:
        lines.append("parameters: {m: 1.0, b: 0.5, k_s: 2.0}")
    lines += [
        "inputs: [F]",
        "elements:",
        "  src: {type: Se, effort: F}",
    ]
    bonds = ["src -> j1"]
    for k in range(1, cells + 1):
        m, b, k_s = (f"m_{k}", f"b_{k}", f"k_s_{k}") if cell_parameters else ("m", "b", "k_s")
        lines += [
            f'  j{k}: {{type: "1"}}',
            f"  I_{k}: {{type: I, inertance: {m}}}",
            f"  R_{k}: {{type: R, resistance: {b}}}",
            f'  c{k}: {{type: "0"}}',
            f"  C_{k}: {{type: C, capacitance: 1/{k_s}}}",
        ]
        bonds += [f"j{k} -> I_{k}", f"j{k} -> R_{k}", f"j{k} -> c{k}", f"c{k} -> C_{k}"]
        if velocity_sensors:
            lines.append(f"  v{k}: {{type: Df, measures: flow}}")
            bonds.append(f"j{k} -> v{k}")
        if k < cells:
            bonds.append(f"c{k} -> j{k + 1}")
    lines.append("bonds:")
    lines += [f"  - {b}" for b in bonds]
    return "\n".join(lines) + "\n"
