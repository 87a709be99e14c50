"""The fault signature matrix of the ARRs (ARR-FSM), with Db and Ib.

Rows are ARRs, columns the elements that can fail: resistors, storage, TF, GY,
known sources and detectors, unless marked ``faultable: false``. An entry is 1 when
the ARR is sensitive to the element's fault: each element has its own additive fault
signal, and the entry is 1 iff the ARR's derivative with respect to it is not
identically zero (:mod:`bgc.bondgraph.sensitivity`). A relation that the elimination
used but that cancels from the ARR gives 0; two elements that share a parameter are
two columns. An entry that could be neither proven nor disproven is *undecided*, never
guessed. A fault is detectable (Db) when some ARR is sensitive to it, and isolable (Ib)
when its column has a 1 and differs from every other column; either is None
(undecided) when an undecided entry could change the answer.

Through an observer every fault reaches the output error e_y, so the EARRs do not
inherit this structure: it is the signature of the ARRs only.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

from .arr import ARRSet
from .elements import Family

FAULTABLE = (Family.RESISTOR, Family.STORAGE, Family.TWO_PORT, Family.SOURCE, Family.DETECTOR)


@dataclass(frozen=True)
class FaultSignature:
    """The ARR-FSM: ARR ``rows[i]`` is sensitive to ``columns[j]`` for every j in ``ones[i]``
    and undecided for every j in ``undecided[i]``; the other entries are 0."""

    rows: tuple[str, ...]
    columns: tuple[str, ...]
    ones: tuple[tuple[int, ...], ...]
    detectable: Mapping[str, bool | None]
    isolable: Mapping[str, bool | None]
    undecided: tuple[tuple[int, ...], ...] = ()

    @property
    def matrix(self) -> tuple[tuple[int | None, ...], ...]:
        """The dense matrix (rows x columns) of 1, 0 and None (undecided); for small models
        and tests."""
        undecided = self.undecided or tuple(() for _ in self.rows)
        return tuple(
            tuple(
                1 if j in set(row) else None if j in set(maybe) else 0
                for j in range(len(self.columns))
            )
            for row, maybe in zip(self.ones, undecided, strict=True)
        )


def fault_signature(arrs: ARRSet) -> FaultSignature:
    """Build the ARR-FSM from the ARRs' sensitivities to each element's fault.

    Examples
    --------
    For the single-link manipulator, R_m (motor friction) enters only ARR1 and gravity
    only ARR2; C_s (the shaft spring) enters both.

    >>> from pathlib import Path
    >>> import bgc
    >>> from bgc.bondgraph.loader import load_model
    >>> from bgc.bondgraph.arr import derive_arrs
    >>> zoo = Path(bgc.__file__).resolve().parents[1] / "models"
    >>> fsm = fault_signature(derive_arrs(load_model(zoo / "single_link_manipulator.yaml")))
    >>> {c: tuple(r[j] for r in fsm.matrix) for j, c in enumerate(fsm.columns)
    ...  if c in ("R_m", "gravity", "C_s")}
    {'R_m': (1, 0), 'C_s': (1, 1), 'gravity': (0, 1)}
    """
    model = arrs.model
    columns = tuple(
        e.id
        for e in model.elements
        if e.family in FAULTABLE
        and e.attrs.get("faultable", True)
        and not (e.family is Family.SOURCE and not e.attrs.get("known", True))
    )
    rows = tuple(a.detector for a in arrs.arrs)
    index = {c: j for j, c in enumerate(columns)}
    ones = tuple(
        tuple(sorted(index[e] for e in a.elements if e in index and e not in a.undecided))
        for a in arrs.arrs
    )
    undecided = tuple(tuple(sorted(index[e] for e in a.undecided if e in index)) for a in arrs.arrs)
    ones_of: dict[str, set[int]] = {c: set() for c in columns}
    maybe_of: dict[str, set[int]] = {c: set() for c in columns}
    for i, (row, maybe) in enumerate(zip(ones, undecided, strict=True)):
        for j in row:
            ones_of[columns[j]].add(i)
        for j in maybe:
            maybe_of[columns[j]].add(i)
    detectable = {c: True if ones_of[c] else None if maybe_of[c] else False for c in columns}
    return FaultSignature(
        rows,
        columns,
        ones,
        detectable,
        _isolability(columns, ones_of, maybe_of, detectable),
        undecided,
    )


def _isolability(
    columns: tuple[str, ...],
    ones_of: Mapping[str, set[int]],
    maybe_of: Mapping[str, set[int]],
    detectable: Mapping[str, bool | None],
) -> dict[str, bool | None]:
    """Ib: True when a column has a 1 and differs from every other column in an entry decided
    in both; False when it is undetectable or equal to a fully decided column everywhere
    (read sparsely: columns without undecided entries are compared by hashing, only the
    few with undecided entries pairwise)."""
    decided = Counter(frozenset(ones_of[c]) for c in columns if not maybe_of[c])
    uncertain = [c for c in columns if maybe_of[c]]

    def alike(a: str, b: str) -> bool:
        """Equal wherever both are decided."""
        mask = maybe_of[a] | maybe_of[b]
        return ones_of[a] - mask == ones_of[b] - mask

    isolable: dict[str, bool | None] = {}
    for c in columns:
        if detectable[c] is False:
            isolable[c] = False
            continue
        if not maybe_of[c] and decided[frozenset(ones_of[c])] > 1:
            isolable[c] = False
            continue
        others = uncertain if not maybe_of[c] else [d for d in columns if d != c]
        isolable[c] = None if any(alike(c, d) for d in others if d != c) else detectable[c]
    return isolable
