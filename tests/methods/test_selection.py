"""Blocked cross-validation model choice (``magfit.methods.selection``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import magfit
from helpers import F_MG, ellipsoid_data, hyperboloid_data, unit_vectors
from magfit.core.calibration import Calibration
from magfit.methods.selection import Candidate, blocked_folds, conic_check, select_model


def _fit_cands(mag):
    def run(method):
        return lambda rows: magfit.fit(mag[rows], method, field_strength=F_MG)

    return [
        Candidate("sphere", run("sphere"), 4),
        Candidate("ellipsoid", run("quadric"), 9),
    ]


def test_blocked_folds_are_contiguous_and_cover_every_row():
    folds = blocked_folds(103, 5)
    assert len(folds) == 5
    assert np.array_equal(np.concatenate(folds), np.arange(103))
    assert all(np.all(np.diff(f) == 1) for f in folds)
    assert max(map(len, folds)) - min(map(len, folds)) <= 1


def test_ellipsoid_data_choose_the_ellipsoid_with_scores_for_every_candidate():
    y = ellipsoid_data(1200, noise=2.0, seed=3)
    sel = select_model(y, _fit_cands(y))
    assert sel.chosen.name == "ellipsoid"
    d = {s.name: s.to_dict() for s in sel.scores}
    assert d["sphere"]["cv_score"] > 10 * d["ellipsoid"]["cv_score"]
    for s in d.values():
        assert set(s) == {"name", "n_params", "cv_score", "cv_se", "bic", "skipped"}
        assert s["cv_se"] > 0 and math.isfinite(s["bic"])


def test_sphere_data_tie_and_bic_prefers_the_simpler_model():
    rng = np.random.default_rng(4)
    y = unit_vectors(1500, rng) * F_MG + [30.0, -20.0, 10.0] + rng.normal(scale=2.0, size=(1500, 3))
    sel = select_model(y, _fit_cands(y))
    assert set(sel.tied) == {"sphere", "ellipsoid"}
    assert sel.chosen.name == "sphere"
    assert "lowest BIC" in sel.reason


def test_a_candidate_that_cannot_be_fitted_is_skipped_with_a_reason():
    y = ellipsoid_data(600, noise=2.0, seed=5)

    def broken(rows):
        return Calibration(np.zeros(3), np.eye(3), success=False, message="no")

    sel = select_model(y, [*_fit_cands(y), Candidate("broken", broken, 3)])
    broken_score = next(s for s in sel.scores if s.name == "broken")
    assert broken_score.skipped and not math.isfinite(broken_score.cv_score)
    assert sel.chosen.name == "ellipsoid"


def test_hyperboloid_is_recognised_and_nothing_is_chosen():
    rng = np.random.default_rng(0)
    y = hyperboloid_data(900) + rng.normal(scale=0.05, size=(900, 3))
    cands = [
        Candidate("sphere", lambda r: magfit.fit(y[r], "sphere"), 4),
        Candidate("li-griffiths", lambda r: magfit.fit(y[r], "li-griffiths"), 9),
    ]
    sel = select_model(y, cands)
    assert sel.chosen is None
    assert "not an ellipsoid" in sel.reason
    assert sel.conic["generalises"] and not sel.conic["ellipsoid"]


def test_conic_check_on_an_ellipsoid_reports_an_ellipsoid():
    y = ellipsoid_data(800, noise=2.0, seed=6)
    out = conic_check(y, [1.0] * 5, 1e-2, 5)
    assert out["ellipsoid"] is True


@pytest.mark.parametrize("k", [2, 5, 10])
def test_fold_count_is_respected(k):
    y = ellipsoid_data(400, noise=2.0, seed=7)
    sel = select_model(y, _fit_cands(y), k=k)
    assert all(len(s.fold_scores) == k for s in sel.scores)
