"""Observer synthesis for bgc: the stage after the plant form (see ``docs/design.md``).

The synthesis poses its design conditions as linear matrix inequalities in picos. The solver
back end lives in :mod:`bgc.synthesis.clarabel_picos`: ``ClarabelSolver`` lets picos solve
LPs, SOCPs and SDPs with Clarabel (selected through picos' ``ad_hoc_solver`` option), and
``solve_safely`` runs a solve with Clarabel or a picos built-in solver such as CVXOPT and
reports any solver exception as a failure status. Importing this package itself loads neither
picos nor Clarabel.
"""
