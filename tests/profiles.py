"""The two test profiles: a quick default for ``make test`` and a thorough one for CI.

The environment selects the profile: ``CI`` set to anything but empty, ``0``, ``false`` or
``no`` (CI services set ``CI=true``) selects **ci**, otherwise **default**.

- The random tests (hypothesis and seeded loops) draw ``examples(default, ci)`` cases: the same
  laws are checked in both profiles, on more random cases in CI.
- Tests marked ``slow`` run in the CI profile only; the default profile deselects them unless
  ``-m`` is given (``-m slow`` runs just those, ``-m "slow or not slow"`` everything).
- Hypothesis runs derandomized in both (every run draws the same cases, so a failure
  reproduces on every run), without an example database (a run depends on the code alone,
  not on what earlier runs stored) and without the per-example deadline (a loaded machine is
  not a failure); in CI it also prints the blob that reproduces a failure.

This module is a pytest plugin (``tests/conftest.py`` loads it) and the home of
:func:`examples`.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

#: Whether the CI profile is active.
CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
#: The active profile's name.
PROFILE = "ci" if CI else "default"

settings.register_profile(
    "bgc-default",
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("bgc-ci", settings.get_profile("bgc-default"), print_blob=True)
settings.load_profile(f"bgc-{PROFILE}")


def examples(default: int, ci: int) -> int:
    """The number of random cases a test draws in the active profile.

    Parameters
    ----------
    default : int
        Cases in the default profile (``make test``).
    ci : int
        Cases in the CI profile; at least ``default``.

    Returns
    -------
    int
        ``ci`` when the CI profile is active, else ``default``.
    """
    if ci < default:
        raise ValueError(f"the CI profile draws at least as many cases: {ci} < {default}")
    return ci if CI else default


def pytest_configure(config: pytest.Config) -> None:
    """Deselect the slow tests in the default profile, unless ``-m`` chose the tests."""
    if not CI and not config.option.markexpr:
        config.option.markexpr = "not slow"


def pytest_report_header(config: pytest.Config) -> str:
    """Name the profile at the top of the report."""
    if CI:
        return "bgc test profile: ci (CI is set): slow tests included, more random cases"
    return (
        "bgc test profile: default: slow tests deselected, fewer random cases "
        "(CI=true selects the CI profile)"
    )
