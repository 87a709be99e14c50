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
        return tuple(tuple(1 if j in set(row) else None if j in set(maybe) else 0
                           for j in range(len(self.columns)))
                     for row, maybe in zip(self.ones, undecided, strict=True))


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
        e.id for e in model.elements
        if e.family in FAULTABLE and e.attrs.get("faultable", True)
        and not (e.family is Family.SOURCE and not e.attrs.get("known", True)))
    rows = tuple(a.detector for a in arrs.arrs)
    index = {c: j for j, c in enumerate(columns)}
    ones = tuple(tuple(sorted(index[e] for e in a.elements
                              if e in index and e not in a.undecided)) for a in arrs.arrs)
    undecided = tuple(tuple(sorted(index[e] for e in a.undecided if e in index))
                      for a in arrs.arrs)
    signature: dict[str, tuple[int | None, ...]] = {
        c: tuple(1 if j in row else None if j in maybe else 0
                 for row, maybe in zip(ones, undecided, strict=True))
        for c, j in index.items()}
    detectable = {c: _detectable(s) for c, s in signature.items()}
    isolable = {c: _isolable(c, signature, detectable[c]) for c in columns}
    return FaultSignature(rows, columns, ones, detectable, isolable, undecided)


def _detectable(column: tuple[int | None, ...]) -> bool | None:
    if 1 in column:
        return True
    return None if None in column else False


def _isolable(name: str, signature: Mapping[str, tuple[int | None, ...]],
              detectable: bool | None) -> bool | None:
    """True when the column has a 1 and differs from every other column in a decided
    entry; False when it is undetectable or equal to another column in every entry."""
    if detectable is False:
        return False
    own = signature[name]
    answer: bool | None = detectable
    for other, column in signature.items():
        if other == name:
            continue
        if any(a is not None and b is not None and a != b
               for a, b in zip(own, column, strict=True)):
            continue  # told apart by a decided entry
        if None in own or None in column:
            answer = None
        else:
            return False
    return answer
