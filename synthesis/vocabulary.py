"""The observer's vocabulary: the keys of a model's ``observer`` section.

The observer design owns these words (LMI forms, objectives, solvers, the design's numbers and
the operating region it is certified over); the loader consults this table so that a wrong
setting is reported with every other problem of the model, with its line. The kinds of values
and the checking are the model format's (:mod:`bgc.bondgraph.spec`); the defaults are those
documented in docs/model-format.md and applied by :mod:`bgc.synthesis.setup`.
"""

from __future__ import annotations

from bgc.bondgraph.spec import (
    COUNT,
    FLAG,
    NONNEGATIVE,
    POINT,
    POSITIVE,
    RANGES,
    REGION,
    Key,
    Table,
    choice,
)

#: The LMI forms, objectives and solvers, in the order the docs list them.
FORMS = ("printed", "dilated", "direct", "structured")
OBJECTIVES = ("min-mu", "paper")
SOLVERS = ("clarabel", "cvxopt")

OBSERVER = Table(
    (
        Key(
            "form",
            choice(*FORMS),
            "LMI form: printed (30) as printed, dilated (ERRATA 14), direct (38) with Y = P L, "
            "structured (phi = G psi(H x)).",
            "dilated",
        ),
        Key(
            "objective",
            choice(*OBJECTIVES),
            "min-mu: gamma fixed at the Lipschitz bound times 1 + margin, minimise mu; paper: "
            "minimise eps - gamma.",
            "min-mu",
        ),
        Key("beta", POSITIVE, "Decay rate of the estimation error.", "1"),
        Key("lambda", POSITIVE, "The projection-lemma scalar lambda.", "0.2"),
        Key("margin", NONNEGATIVE, "min-mu: gamma = Lipschitz bound times (1 + margin).", "0.01"),
        Key("strictness", POSITIVE, "delta of M <= -delta I, P >= delta I.", "1e-7"),
        Key("gain_bound", POSITIVE, "Bound on ||L||_2 (direct and structured forms)."),
        Key("solver", choice(*SOLVERS), "LMI solver.", "clarabel"),
        Key(
            "band",
            POSITIVE,
            "Upper end (rad/s) of the band of the H-minus fault index.",
            "slowest observer mode",
        ),
        Key(
            "ranges",
            RANGES,
            "name: [lo, hi] for states and inputs: the box of the operating region and the "
            "ranges of parameter uncertainty.",
        ),
        Key(
            "region",
            REGION,
            "Constraints '<expression> >= <expression>' (or <=) linear in the states: the rest "
            "of the operating region.",
        ),
        Key(
            "max_lmi_rows",
            COUNT,
            "The largest full LMI (in rows) posed to Clarabel when the gain cannot be eliminated.",
            "160",
        ),
        Key(
            "operating_point",
            POINT,
            "Where fault directions that depend on the state or the inputs are evaluated.",
            "initial.x (else zeros), u = 0",
        ),
        Key(
            "least_norm",
            FLAG,
            "After a certified solve, replace the gain by one of least norm when it passes "
            "every check.",
            "true",
        ),
    ),
    "unknown setting{hint}; expected one of {keys}",
)
