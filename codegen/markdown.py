"""The ``<name>.md`` report: causality, states, equations in LaTeX, plant, warnings."""

from __future__ import annotations

from bgc.bondgraph.diagnosis import Diagnosis
from bgc.bondgraph.plant import Plant, slot_units
from bgc.codegen.diagnosis_report import diagnosis_markdown
from bgc.codegen.observer_report import observer_markdown
from bgc.codegen.text import expression_text, inert, latex, latex_name, with_units
from bgc.synthesis.stage import ObserverResult

#: Above this many states the report lists matrix entries instead of printing matrices.
DENSE_LIMIT = 12
#: Above this many states the equations are listed as text instead of LaTeX.
LATEX_LIMIT = 60


def compiled_markdown(
    plant: Plant,
    diagnosis: Diagnosis | None = None,
    diagnosis_error: str | None = None,
    observer: ObserverResult | None = None,
) -> str:
    """The readable report of a compiled model (deterministic text)."""
    equations = plant.equations
    model = equations.model
    causality = equations.causality
    lines = [f"# {model.name}", ""]
    if model.description:
        lines += [model.description, ""]
    units = slot_units(plant)
    lines += [
        f"- states: {len(plant.states)} ({', '.join(s.name for s in plant.states) or 'none'})",
        f"- inputs: {with_units([u.name for u in plant.inputs], units['inputs'], 'markdown')}",
        f"- outputs: {with_units(plant.outputs, units['outputs'], 'markdown')}",
        f"- algebraic loops solved: {len(equations.loops)}",
        "",
    ]
    warnings = (*model.warnings, *equations.warnings)
    lines += ["## Warnings", ""]
    lines += [f"- {w}" for w in warnings] if warnings else ["None."]
    lines += [
        "",
        "## Causality",
        "",
        "| bond | from | to | effort received by | causal stroke at | set by |",
        "|---|---|---|---|---|---|",
    ]
    for bond in model.bonds:
        if not bond.power:
            lines.append(f"| {bond.index} | {bond.tail} | {bond.head} | (signal bond) | - | - |")
            continue
        to = causality.effort_to[bond.index]
        lines.append(
            f"| {bond.index} | {bond.tail} | {bond.head} | {to} | "
            f"{'head' if to == bond.head else 'tail'} | {causality.origin[bond.index]} |"
        )
    storage = {**causality.storage, **causality.resistors}
    if storage:
        lines += ["", "| element | causality |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in storage.items()]
    lines += ["", "## States", "", "| state | what it is | unit |", "|---|---|---|"]
    lines += [
        f"| `{s.name}` | {s.physical} | "
        f"{inert(units['states'][s.name], 'markdown') if s.name in units['states'] else ''} |"
        for s in equations.states
    ]
    lines += ["", "## State equations", ""]
    as_latex = len(plant.states) <= LATEX_LIMIT
    if not as_latex:
        lines += ["```"]
        lines += [f"d/dt {s} = {expression_text(equations.rates[s])}" for s in plant.states]
        lines += ["```", ""]
    for state in plant.states if as_latex else ():
        lines += [
            "$$",
            f"\\dot{{{latex_name(state.name)}}} = {latex(equations.rates[state])}",
            "$$",
            "",
        ]
    lines += ["## Outputs", ""]
    for name, expression in equations.outputs.items():
        if as_latex:
            lines += ["$$", f"{latex_name(name)} = {latex(expression)}", "$$", ""]
        else:
            lines.append(f"- `{name} = {expression_text(expression)}`")
    lines += [] if as_latex else [""]
    offsets = [
        f"- `{o.signal}` = `{o.combination}` + `{o.parameter}` (integration constant, value "
        f"{o.value}; declare a parameter `{o.parameter}` to set it)"
        for o in equations.offsets
    ]
    for title, items in (
        ("Signals", [f"- `{name}` = `{e}`" for name, e in equations.signals.items()]),
        ("Offsets", offsets),
        (
            "Dependent storage (eliminated)",
            [f"- `{k}`: state = `{v}`" for k, v in equations.dependent.items()],
        ),
    ):
        if items:
            lines += [f"## {title}", "", *items, ""]
    lines += ["## Plant", "", "x' = A x + B u + phi(x, u), y = C x + D u + phi_y(x, u)", ""]
    matrices = (("A", plant.A), ("B", plant.B), ("C", plant.C), ("D", plant.D))
    if len(plant.states) <= DENSE_LIMIT:
        for label, matrix in matrices:
            lines += ["$$", f"{label} = {latex(matrix.to_sympy())}", "$$", ""]
    else:
        for label, matrix in matrices:
            lines.append(
                f"- {label}: {matrix.shape[0]} x {matrix.shape[1]}, "
                f"{len(matrix.entries)} nonzero entries (listed in the JSON)"
            )
        lines.append("")
    nonzero = [(plant.states[i].name, f) for i, f in enumerate(plant.phi) if f != 0]
    if nonzero:
        lines += ["Nonlinear terms phi:", ""]
        lines += [f"- `{name}`: `{f}`" for name, f in nonzero]
        psi = plant.nonlinearity.psi
        lines += [
            "",
            f"phi = G psi(H x, u) with psi = ({', '.join(f'`{p}`' for p in psi)}), "
            f"reading states "
            f"{', '.join(plant.states[j].name for j in plant.nonlinearity.reads)}.",
            "",
        ]
    else:
        lines += ["phi = 0: the state equations are linear.", ""]
    nonzero_y = [(plant.outputs[i], f) for i, f in enumerate(plant.phi_y) if f != 0]
    if nonzero_y:
        lines += ["Nonlinear output terms phi_y:", ""]
        lines += [f"- `{name}`: `{f}`" for name, f in nonzero_y]
        lines.append("")
    lipschitz = plant.lipschitz
    scope = ""
    if plant.region is not None:
        scope = " over the operating region " + ", ".join(f"`{c}`" for c in plant.region.describe())
    if lipschitz.globally_lipschitz:
        lines.append(
            f"Lipschitz bound of phi in x (2-norm, from interval bounds on its "
            f"Jacobian){scope}: {lipschitz.bound:.6g}"
            + (" (local: it holds in the region only)" if lipschitz.local else "")
        )
    else:
        entries = ", ".join(f"d phi[{plant.states[i].name}]/d {s}" for i, s in lipschitz.unbounded)
        where = f" Lipschitz in x{scope}" if lipschitz.local else " globally Lipschitz in x"
        lines.append(f"phi is not{where}: unbounded Jacobian entries {entries}")
    lines.append("")
    lines += diagnosis_markdown(diagnosis, diagnosis_error)
    if observer is not None:
        lines += ["", *observer_markdown(observer)]
    return "\n".join(lines)
