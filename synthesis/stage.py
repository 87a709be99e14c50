"""The observer stage of the compiler: setup (bind the sections) then design (solve, check).

:func:`observer_stage` is what :func:`bgc.pipeline.run` runs for a model with an
``observer`` section and what ``bgc observer`` runs alone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from dataclasses import dataclass

from bgc.bondgraph.errors import NoSolutionError
from bgc.bondgraph.plant import Plant

from .observer import Design, design
from .setup import ObserverSetup, observer_setup


@dataclass(frozen=True)
class ObserverResult:
    """The observer stage's value: the setup and the design, or why there is none."""

    setup: ObserverSetup | None
    design: Design | None
    #: Why the plant cannot take the observer at all (e.g. phi_y != 0).
    refused: str | None = None

    @property
    def warnings(self) -> tuple[str, ...]:
        """The setup's warnings, then the design's (a gain too fast for the sampling)."""
        return (
            *(self.setup.warnings if self.setup else ()),
            *(self.design.warnings if self.design else ()),
        )

    @property
    def no_solution(self) -> str | None:
        """Why there is no certified design (None when there is one)."""
        if self.refused is not None:
            return self.refused
        assert self.design is not None
        return (
            None
            if self.design.certified
            else f"observer {self.design.status}: {self.design.reason}"
        )


def observer_stage(plant: Plant, overrides: Mapping[str, object] | None = None) -> ObserverResult:
    """Bind the observer sections to the plant and synthesise the gain.

    Parameters
    ----------
    plant : Plant
    overrides : mapping, optional
        Observer settings that replace the section's (``form``, ``beta``, ...).

    Returns
    -------
    ObserverResult

    Raises
    ------
    ModelError
        When the sections do not fit the plant.
    """
    try:
        setup = observer_setup(plant, overrides)
    except NoSolutionError as exc:
        return ObserverResult(None, None, f"observer refused: {exc}")
    return ObserverResult(setup, design(setup.data, setup.settings, setup.dt))


def check_sections(plant: Plant) -> None:
    """Check the design sections of a model that has no ``observer`` section.

    Raises
    ------
    ModelError
        When ``faults``, ``disturbances`` or ``initial`` do not fit the plant.
    """
    # without an observer section nothing is designed, so nothing is refused
    with contextlib.suppress(NoSolutionError):
        observer_setup(plant)
