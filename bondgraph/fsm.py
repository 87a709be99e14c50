"""The structural fault signature matrix of the ARRs (ARR-FSM), with Db and Ib.

Rows are ARRs, columns the elements that can fail: resistors, storage, TF, GY,
known sources and detectors, unless marked ``faultable: false``. An entry is 1 when
the ARR is built from the element's relation (its parameters or its signal). A
fault is detectable (Db) when some ARR is sensitive to it, and isolable (Ib) when
its column is not zero and differs from every other column.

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
    """The ARR-FSM: ARR ``rows[i]`` depends on ``columns[j]`` for every j in ``ones[i]``."""

    rows: tuple[str, ...]
    columns: tuple[str, ...]
    ones: tuple[tuple[int, ...], ...]
    detectable: Mapping[str, bool]
    isolable: Mapping[str, bool]

    @property
    def matrix(self) -> tuple[tuple[int, ...], ...]:
        """The dense 0/1 matrix (rows x columns); for small models and tests."""
        return tuple(tuple(int(j in set(row)) for j in range(len(self.columns)))
                     for row in self.ones)


def fault_signature(arrs: ARRSet) -> FaultSignature:
    """Build the structural ARR-FSM from the ARRs' supports.

    Examples
    --------
    For the single-link manipulator, R_m (motor friction) enters only ARR1 and gravity
    only ARR2; C_s (the shaft spring) enters both.
    """
    model = arrs.model
    columns = tuple(
        e.id for e in model.elements
        if e.family in FAULTABLE and e.attrs.get("faultable", True)
        and not (e.family is Family.SOURCE and not e.attrs.get("known", True)))
    rows = tuple(a.detector for a in arrs.arrs)
    index = {c: j for j, c in enumerate(columns)}
    ones = tuple(tuple(sorted(index[e] for e in a.elements if e in index)) for a in arrs.arrs)
    column_rows: dict[int, list[int]] = {j: [] for j in range(len(columns))}
    for i, row in enumerate(ones):
        for j in row:
            column_rows[j].append(i)
    signatures = {columns[j]: tuple(r) for j, r in column_rows.items()}
    detectable = {c: bool(signature) for c, signature in signatures.items()}
    counts = Counter(signatures.values())
    isolable = {c: detectable[c] and counts[signatures[c]] == 1 for c in columns}
    return FaultSignature(rows, columns, ones, detectable, isolable)
