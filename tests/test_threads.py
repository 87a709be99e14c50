"""The observer stage runs with one BLAS thread and gives the caller's setting back."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from bgc.synthesis import observer
from bgc.synthesis.observer import Settings, design

from .conftest import linear_plant


def _blas_threads() -> int:
    return max(d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas")


def test_design_runs_with_one_blas_thread_and_restores_the_callers(monkeypatch):
    seen = []
    real = observer.hinf_norm

    def spy(*args):
        seen.append(_blas_threads())
        return real(*args)

    monkeypatch.setattr(observer, "hinf_norm", spy)
    a = np.array([[-1.0, 1.0], [0.0, -2.0]])
    plant = linear_plant(a, np.array([[1.0, 0.0]]), D1=np.eye(2)[:, :1])

    with threadpool_limits(limits=2, user_api="blas"):
        found = design(plant, Settings(form="direct"))
        after = _blas_threads()
    assert found.certified, found.reason
    assert seen and set(seen) == {1}
    assert after == 2
