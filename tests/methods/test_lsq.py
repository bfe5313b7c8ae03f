"""Tests of the least-squares toolkit (magfit.methods.lsq) and the kernels it builds on.

Oracles: scipy.optimize.least_squares called directly (same iterates, same counts), the
loss functions' derivatives by central differences, explicit monomials written out, and
the methods' own diagnostics (the same keys for every method that solves by lsq.solve).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

import magfit
from helpers import F_MG, ellipsoid_data
from magfit.methods import lsq

ALL_KEYS = lsq.SOLVER_KEYS + lsq.ROBUST_KEYS


def _exp_fit():
    """A small exponential fit with an analytic Jacobian."""
    t = np.linspace(0.0, 2.0, 30)
    y = 2.0 * np.exp(-1.3 * t) + 0.01 * np.sin(7 * t)

    def fun(p):
        return p[0] * np.exp(p[1] * t) - y

    def jac(p):
        e = np.exp(p[1] * t)
        return np.c_[e, p[0] * t * e]

    return fun, jac, np.array([1.0, -0.5])


# ---------------------------------------------------------------------- the solver layer
@pytest.mark.parametrize("method", ["lm", "trf", "dogbox"])
def test_solve_is_least_squares_with_its_counts(method):
    fun, jac, x0 = _exp_fit()
    got = lsq.solve(fun, x0, jac, method=method, tol=1e-12)
    want = least_squares(
        fun, x0, jac=jac, method=method, x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12
    )
    np.testing.assert_array_equal(got.x, want.x)
    assert (got.status, got.nfev, got.njev) == (want.status, want.nfev, want.njev)
    assert got.ok and got.converged and got.cost == want.cost
    d = got.diagnostics()
    assert list(d) == list(ALL_KEYS)
    assert d["iterations"] == d["njev"] == want.njev >= 1
    assert d["solver"] == method and d["status"] == want.status
    assert d["robust_weights_min"] == 1.0 and d["n_downweighted"] == 0


def test_solver_errors_are_a_failed_status_not_an_exception():
    # non-finite residuals at the start
    res = lsq.solve(lambda p: np.full(20, np.nan), np.zeros(2), lambda p: np.ones((20, 2)))
    assert not res.ok and res.status == lsq.SOLVER_ERROR
    assert res.message.startswith("solver failed")
    np.testing.assert_array_equal(res.x, np.zeros(2))
    d = res.diagnostics()
    assert set(ALL_KEYS) <= set(d) and d["converged"] is False
    # an option the solver refuses (LM takes only the linear loss)
    fun, jac, x0 = _exp_fit()
    res = lsq.solve(fun, x0, jac, method="lm", loss="huber")
    assert res.status == lsq.SOLVER_ERROR

    # a linear-algebra failure inside the Jacobian
    def broken(p):
        raise np.linalg.LinAlgError("injected")

    res = lsq.solve(fun, x0, broken, method="trf")
    assert res.status == lsq.SOLVER_ERROR and "injected" in res.message


def test_evaluation_limit_is_status_zero():
    fun, jac, x0 = _exp_fit()
    res = lsq.solve(fun, x0, jac, method="trf", max_nfev=2)
    assert res.ok and not res.converged and res.status == 0


def test_finite_difference_lm_has_no_jacobian_count():
    fun, _, x0 = _exp_fit()
    d = lsq.solve(fun, x0, method="lm").diagnostics()
    assert d["njev"] is None and d["iterations"] is None and d["nfev"] > 0


def test_counts_add_up_over_passes_and_cost_over_rows():
    fun, jac, x0 = _exp_fit()
    first = lsq.solve(fun, x0, jac, method="lm", max_nfev=3)
    second = lsq.solve(fun, first.x, jac, method="lm")
    d = second.diagnostics(before=(first,), rows=slice(0, 10), cost_scale=4.0)
    assert d["nfev"] == first.nfev + second.nfev
    assert d["iterations"] == first.njev + second.njev
    r = fun(second.x)[:10]
    assert d["cost"] == pytest.approx(4.0 * 0.5 * r @ r, rel=1e-12)


# ---------------------------------------------------------------------- robust weights
@pytest.mark.parametrize("loss", ["huber", "soft_l1", "cauchy", "arctan"])
def test_robust_weights_are_the_loss_derivative(loss):
    """w = ρ′(z) of least_squares' loss at z = (r/c)²: the IRLS weight of that loss."""
    rho = {  # the losses as scipy documents them
        "huber": lambda z: np.where(z <= 1, z, 2 * np.sqrt(z) - 1),
        "soft_l1": lambda z: 2 * (np.sqrt(1 + z) - 1),
        "cauchy": np.log1p,
        "arctan": np.arctan,
    }[loss]
    r = np.array([0.1, 0.5, 0.9, 1.5, 3.0, 10.0, -4.0])
    c = 0.7
    z = (r / c) ** 2
    h = 1e-6 * z
    deriv = (rho(z + h) - rho(z - h)) / (2 * h)
    np.testing.assert_allclose(lsq.robust_weights(r, loss, c), deriv, rtol=1e-6)


def test_robust_weights_tukey_and_margin():
    np.testing.assert_allclose(
        lsq.robust_weights(np.array([0.0, 1.0, 2.0]), "tukey", 2.0), [1.0, 0.5625, 0.0]
    )
    assert lsq.margin_weight("linear") == 1.0 and lsq.margin_weight("huber") == 1.0
    assert lsq.margin_weight("cauchy") == 0.5
    with pytest.raises(magfit.InputError):
        lsq.robust_weights(np.ones(2), "l3")


def test_robust_diagnostics_lists_and_caps():
    w = np.ones(lsq.MAX_LISTED + 5)
    w[:-3] = 0.01
    d = lsq.robust_diagnostics(w)
    assert d["n_downweighted"] == lsq.MAX_LISTED + 2 and d["downweighted_truncated"]
    assert len(d["downweighted_indices"]) == lsq.MAX_LISTED
    assert d["robust_weights_min"] == 0.01


# ---------------------------------------------------------------------- every method
@pytest.mark.parametrize(
    "method, options",
    [
        ("nls-full", {}),
        ("nls-full", {"loss": "cauchy"}),
        ("B", {}),
        ("nls-tri", {"residual": "distance"}),
        ("D", {}),
        ("Dp", {}),
        ("Cp", {}),
        ("ml", {}),
        ("ml", {"loss": "huber"}),
        ("de", {}),
    ],
)
def test_every_least_squares_method_records_the_same_keys(method, options):
    y = ellipsoid_data(400, noise=2.0)
    d = magfit.fit(y, method, field_strength=F_MG, **options).diagnostics
    missing = [k for k in ALL_KEYS if k not in d]
    assert not missing, missing
    if d["njev"] is not None and method != "de":
        assert d["iterations"] == d["njev"]
    assert d["iterations"] >= 1


def test_ml_robust_counts_both_passes():
    y = ellipsoid_data(400, noise=2.0)
    d = magfit.fit(y, "ml", field_strength=F_MG, loss="soft_l1").diagnostics
    assert d["passes"] == 2 and d["solver"] == "trf"
    assert d["nfev"] >= 2 and d["iterations"] >= 2


# ---------------------------------------------------------------------- core kernels
def _monomials(u):
    x, y, z = u.T
    return np.c_[x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones(len(u))]


def test_quadric_design_is_the_monomials_in_one_order():
    from magfit.core.linear import QUADRIC_TERMS, quadric_design

    u = np.random.default_rng(0).normal(size=(50, 3))
    want = _monomials(u)
    assert len(QUADRIC_TERMS) == 10
    np.testing.assert_array_equal(quadric_design(u), want)
    np.testing.assert_array_equal(quadric_design(u.T, transposed=True), want.T)
    cols, scale = (6, 0, 3), (2.0, -1.0, 2.0)
    np.testing.assert_array_equal(
        quadric_design(u, columns=cols, scale=scale), want[:, cols] * np.array(scale)
    )


def test_every_design_is_a_scaled_selection_of_the_quadric_design():
    """TWOSTEP's L_k, NXP's, Li–Griffiths', Method A's rows, written out by hand."""
    from magfit.methods import ligriffiths, nxp, quadric, twostep

    u = np.random.default_rng(1).normal(size=(40, 3))
    x, y, z = u.T
    one = np.ones(len(u))
    expected = {
        "L": np.c_[2 * x, 2 * y, 2 * z, -x * x, -y * y, -z * z, -2 * x * y, -2 * x * z, -2 * y * z],
        "A": np.c_[_monomials(u)[:, :9], -one],
        "N7": np.c_[x * x, y * y, z * z, x, y, z, one],
        "N10": np.c_[x * x, 2 * x * y, 2 * x * z, y * y, 2 * y * z, z * z, x, y, z, one],
        "LG": np.c_[2 * x, 2 * y, 2 * z, one, x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y],
    }
    got = {
        "L": twostep.linear_rows(u),
        "A": quadric.quadric_rows(u),
        "N7": nxp.DESIGN7.rows(u),
        "N10": nxp.DESIGN10.rows(u),
        "LG": ligriffiths.DESIGN.rows(u),
    }
    for name, want in expected.items():
        np.testing.assert_array_equal(got[name], want, err_msg=name)


def test_design_gram_and_r_factor_are_chunk_independent(monkeypatch):
    from magfit.core import linear

    u = np.random.default_rng(2).normal(size=(700, 3))
    design = linear.QuadricDesign()
    phi = design.rows(u)
    gram, r = design.gram(u), design.r_factor(u)
    monkeypatch.setattr(linear, "CHUNK", 64)
    np.testing.assert_allclose(design.gram(u), gram, rtol=1e-13)
    r64 = design.r_factor(u)
    np.testing.assert_allclose(r64.T @ r64, phi.T @ phi, rtol=1e-12)
    np.testing.assert_allclose(r.T @ r, phi.T @ phi, rtol=1e-12)


def test_one_symmetric_table():
    from magfit.core.numeric import (
        SYM_FLAT,
        SYM_PAIRS,
        UPPER_PAIRS,
        symmetric_basis,
        symmetric_matrix,
        symmetric_values,
    )

    assert SYM_PAIRS == ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
    assert UPPER_PAIRS == ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    np.testing.assert_array_equal(SYM_FLAT, [0, 4, 8, 1, 2, 5])
    v = np.arange(1.0, 7.0)
    for pairs in (SYM_PAIRS, UPPER_PAIRS):
        m = symmetric_matrix(v, pairs)
        np.testing.assert_array_equal(m, m.T)
        np.testing.assert_array_equal(symmetric_values(m, pairs), v)
        np.testing.assert_array_equal(np.einsum("i,ijk->jk", v, symmetric_basis(pairs)), m)
    stacked = symmetric_matrix(np.stack([v, 2 * v]))
    assert stacked.shape == (2, 3, 3)


def test_one_preconditioning_kernel():
    from magfit.core.linear import precondition
    from magfit.methods.problem import FitProblem

    y = ellipsoid_data(300, noise=2.0)
    problem = FitProblem(mag=y)
    mu, s = precondition(y)
    assert problem.precondition() == (pytest.approx(mu, abs=0), s)
    np.testing.assert_allclose(mu, y.mean(axis=0), rtol=1e-12)
    assert s == pytest.approx(np.sqrt(np.mean(np.sum((y - mu) ** 2, axis=1))), rel=1e-12)
    norm = lsq.normalise(problem)
    np.testing.assert_array_equal(norm.u, (y - mu) / s)
