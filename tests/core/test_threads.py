"""magfit.core.threads: BLAS pools limited to one thread inside single_threaded.

Oracle: threadpoolctl's own report of the pools' thread counts.
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from magfit.core import threads

threadpoolctl = pytest.importorskip("threadpoolctl")


def _blas_threads() -> list[int]:
    return [p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]


def test_limits_the_blas_pools_and_restores_them():
    np.ones((4, 4)) @ np.ones((4, 4))  # BLAS loaded
    before = _blas_threads()
    assert before, "numpy's BLAS not found by threadpoolctl"
    with threads.single_threaded(2300):
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before


def test_large_problems_keep_their_threads():
    before = _blas_threads()
    with threads.single_threaded(threads.SMALL_PROBLEM + 1):
        assert _blas_threads() == before


def test_fit_runs_the_method_single_threaded(monkeypatch):
    from magfit.methods import fitting

    seen = []
    original = fitting.call

    def spy(*args, **kwargs):
        seen.append(_blas_threads())
        return original(*args, **kwargs)

    monkeypatch.setattr(fitting, "call", spy)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(300, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    magfit.fit(u + 3.0, "quadric")
    assert len(seen) == 1 and set(seen[0]) == {1}
