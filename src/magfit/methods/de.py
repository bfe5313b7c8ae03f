r"""Differential evolution: global search without an initial value (docs/theory.md §10.2).

The paper names differential evolution (its ref. 16) as a studied alternative to the
ellipsoid fits; its argument for Method A is that A needs no initial value. This method
buys the same property with a global search, at 10²–10³ times the evaluations of LM.

Model and cost
    Method B's model ``h = D (y − b)`` (§3.2.1) with Method B's cost ``Σ r_k²``:
    ``r_k = |D(y_k − b)| − |H_k|`` (``residual="distance"``, default, near-ML) or
    ``|D(y_k − b)|² − |H_k|²`` (``residual="squared"``, eq. B1).
Search box (data-derived, §10.2)
    In pre-conditioned coordinates ``u = (y − μ)/s`` (§2.2; ``μ`` mean, ``s`` RMS radius,
    targets normalised to 1): offset ``b`` inside the bounding box of the samples and
    ``D = s_u (I + X)`` with ``s_u = 1/rms|u − ū| = 1`` and ``|X_ij| ≤ 0.5``. ``X`` is
    taken symmetric (6 numbers): the rotation gauge of ``D`` (§2) is invisible to the
    cost, so searching it would only slow the search. 9 parameters in all [proposed].
Solver
    differential evolution as :func:`scipy.optimize.differential_evolution` runs it
    (``best1bin``, Latin-hypercube start, deferred updating, scipy's default mutation,
    recombination and ``tol``; ``popsize`` × 9 members, at most ``maxiter``
    generations), written for whole-population array steps (:func:`evolve`), seeded by
    ``seed`` — deterministic for a seed — on at most
    :data:`MAX_SEARCH_SAMPLES` evenly strided samples; then the best member is polished
    by :func:`scipy.optimize.least_squares` (Levenberg–Marquardt, analytic Jacobian of
    :func:`magfit.methods.lsq.full_jacobian`) on the 12-parameter full-matrix problem
    with all samples, and the result is projected onto the SPD frame (polar
    decomposition, §3.2.5). ``polish=False`` returns the best DE member as is.
Minimum data
    12 samples with 3-D coverage (planar data are refused by the registry).
Diagnostics
    ``de_evaluations`` (cost evaluations of single parameter vectors),
    ``de_generations``, ``polish_nfev``, ``nfev`` (total),
    ``iterations`` (generations plus the polish's Jacobian evaluations, see
    :mod:`magfit.methods.lsq`), ``de_cost`` and
    ``cost`` (in normalised units), ``seed``; with the polish also the solver keys of
    :meth:`magfit.methods.lsq.LsqResult.diagnostics` (``nfev`` and ``iterations`` counting
    the whole fit). No wall-clock times: two fits with the same seed serialise to
    byte-identical JSON (time a fit from outside, as benchmarks/ do).

Status: the specification is magfit's [proposed, §10.2]; the paper gives no details of
its DE reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magfit.core.calibration import Calibration, spd_part
from magfit.core.linear import quadric_design
from magfit.core.numeric import symmetric_matrix
from magfit.methods.lsq import full_jacobian, full_residual, normalise, solve
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem
from magfit.methods.registry import register

__all__ = ["MAX_SEARCH_SAMPLES", "fit_de"]

#: The global search evaluates its cost on at most this many (evenly strided) samples;
#: the polish always uses all of them. The search only has to end in the basin of the
#: global minimum: the minimiser of the cost of n samples is within O(σ/√n) of that of
#: all samples (0.05 σ at 500), while the basin is of the size of the field, so the
#: polished result is the same (to 5e-13 against ``nls-full`` in benchmarks/bench_perf.py;
#: the regression baselines at 1e-9).
MAX_SEARCH_SAMPLES = 500
#: Half-width of the box of the matrix entries ``X_ij`` (§10.2).
BOX_HALF_WIDTH = 0.5
#: Samples per block of the vectorised cost, evaluated in one reused work array: small
#: products stay on one BLAS thread (on a busy 2-core machine 4× faster than one large
#: product), and a (90, 128) block of the default population stays in cache, where
#: 512-sample blocks' fresh temporaries made a cost evaluation 2–3× slower.
_BLOCK = 128

#: Polish tolerances at machine precision: whichever member the (chaotic) search ends
#: on, the polished result is then the same to ~1e-14 (with 1e-12 two seeds differed by
#: 2e-12 relative), so the fit stays reproducible and order invariant.
_POLISH_TOL = float(np.finfo(float).eps)
_RESIDUALS = ("distance", "squared")
#: Differential weight ``F`` drawn uniformly from this range once per generation
#: (dithering), crossover probability and the relative spread of the population's costs
#: at which the search stops: scipy's defaults.
MUTATION = (0.5, 1.0)
RECOMBINATION = 0.7
CONVERGENCE_TOL = 0.01


@dataclass
class Evolution:
    """Outcome of :func:`evolve`: best member ``x`` (9,), its cost, generations run."""

    x: np.ndarray
    fun: float
    nit: int


def evolve(
    cost: _Cost,
    low: np.ndarray,
    high: np.ndarray,
    popsize: int,
    maxiter: int,
    rng: np.random.Generator,
) -> Evolution:
    r"""Differential evolution ``best1bin`` with deferred updating, whole-population steps.

    The algorithm of :func:`scipy.optimize.differential_evolution` with
    ``strategy="best1bin"``, ``init="latinhypercube"``, ``updating="deferred"`` and its
    default mutation (dithered ``F`` ∈ [0.5, 1)), recombination (0.7) and ``tol`` (0.01),
    written with one array operation per step for all members (scipy draws each
    member's partners in a Python loop, which at 90 members cost more than the cost
    function). Members live in the unit box; a trial coordinate outside it is redrawn
    uniformly. The search stops when ``std(costs) ≤ tol·|mean(costs)|`` or after
    ``maxiter`` generations.

    Parameters
    ----------
    cost : callable
        Vectorised cost: parameter columns (9, S) → costs (S,).
    low, high : ndarray, shape (9,)
        Search box.
    popsize : int
        Population = ``popsize`` × 9 members.
    maxiter : int
        Maximum number of generations.
    rng : numpy.random.Generator
        Source of all random draws (same seed, same search).

    Returns
    -------
    Evolution
    """
    dim = len(low)
    size = popsize * dim
    span = high - low
    # Latin hypercube: one member in each of `size` equal strata per coordinate
    strata = (rng.uniform(size=(size, dim)) + np.arange(size)[:, None]) / size
    pop = np.empty((size, dim))
    for j in range(dim):
        pop[:, j] = strata[rng.permutation(size), j]
    energies = cost((low + pop * span).T)
    members = np.arange(size)
    nit = 0
    for nit in range(1, maxiter + 1):  # noqa: B007 - nit is the number of generations run
        best = int(np.argmin(energies))
        weight = rng.uniform(*MUTATION)
        # two partners r0 ≠ r1, both ≠ the member: uniform over the remaining members
        r0 = rng.integers(0, size - 1, size=size)
        r0 += r0 >= members
        lo, hi = np.minimum(members, r0), np.maximum(members, r0)
        r1 = rng.integers(0, size - 2, size=size)
        r1 += r1 >= lo
        r1 += r1 >= hi
        mutant = pop[best] + weight * (pop[r0] - pop[r1])
        cross = rng.uniform(size=(size, dim)) < RECOMBINATION
        cross[members, rng.integers(0, dim, size=size)] = True
        trial = np.where(cross, mutant, pop)
        outside = (trial < 0.0) | (trial > 1.0)
        if outside.any():
            trial[outside] = rng.uniform(size=int(np.count_nonzero(outside)))
        trial_energies = cost((low + trial * span).T)
        better = trial_energies <= energies
        pop[better] = trial[better]
        energies[better] = trial_energies[better]
        if np.std(energies) <= CONVERGENCE_TOL * abs(np.mean(energies)):
            break
    best = int(np.argmin(energies))
    return Evolution(x=low + pop[best] * span, fun=float(energies[best]), nit=nit)


def _members_to_matrices(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter columns ``x`` (9, S) → matrices ``D = I + X`` (S, 3, 3), offsets (S, 3).

    ``x[3:9]`` are the entries of the symmetric ``X`` in ``SYM_PAIRS`` order.
    """
    d = symmetric_matrix(x[3:9].T)
    d += np.eye(3)
    return d, x[:3].T


class _Cost:
    """Vectorised sum of squared residuals over DE members; counts evaluations.

    ``|D(u − b)|² = (u − b)ᵀ M (u − b)`` with ``M = DᵀD`` is linear in the monomials
    ``[x², y², z², xy, xz, yz, x, y, z, 1]`` of ``u`` (the quadric design), so one
    ``(S, 10) @ (10, n)`` product gives every member's squared magnitudes (the polish uses
    the exact residual).
    """

    def __init__(self, u: np.ndarray, ref: float | np.ndarray, squared: bool) -> None:
        self.monomials = quadric_design(u.T, transposed=True)
        self.ref = ref
        self.squared = squared
        self.evaluations = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            x = x[:, None]
        d, b = _members_to_matrices(x)
        m = np.einsum("sji,sjk->sik", d, d)
        mb = np.einsum("sij,sj->si", m, b)
        coef = np.empty((len(d), 10))
        coef[:, 0:3] = m[:, [0, 1, 2], [0, 1, 2]]
        coef[:, 3:6] = 2.0 * m[:, [0, 0, 1], [1, 2, 2]]
        coef[:, 6:9] = -2.0 * mb
        coef[:, 9] = np.einsum("si,si->s", b, mb)
        n = self.monomials.shape[1]
        cost = np.zeros(len(d))
        work = np.empty((len(d), min(n, _BLOCK)))
        for start in range(0, n, _BLOCK):
            block = self.monomials[:, start : start + _BLOCK]
            r = work[:, : block.shape[1]]
            np.matmul(coef, block, out=r)  # squared magnitudes
            ref = self.ref if np.ndim(self.ref) == 0 else self.ref[start : start + _BLOCK]
            if self.squared:
                r -= ref * ref
            else:
                np.maximum(r, 0.0, out=r)
                np.sqrt(r, out=r)
                r -= ref
            cost += np.einsum("sn,sn->s", r, r)
        self.evaluations += len(d)
        return cost


OPTIONS = (
    Option("seed", 0, int, "seed of the search (same seed, same result)", low=0),
    Option("popsize", 10, int, "population = popsize × 9 members", low=2, unit="× 9 members"),
    Option("maxiter", 100, int, "maximum number of generations", low=1, unit="generations"),
    Option(
        "residual",
        "distance",
        str,
        "|D(y−b)| − F or its squared form (eq. B1)",
        choices=_RESIDUALS,
    ),
    Option("polish", True, bool, "polish the best member by Levenberg–Marquardt"),
)


@register(
    "de",
    summary="differential evolution over a data-derived box, polished by least_squares "
    "(no initial value)",
    options=OPTIONS,
    min_samples=12,
)
def fit_de(
    problem: FitProblem,
    *,
    seed: int,
    popsize: int,
    maxiter: int,
    residual: str,
    polish: bool,
) -> Calibration:
    r"""Global ellipsoid search by differential evolution, then a least-squares polish.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 12).
    seed : int
        Seed of the search (default 0); the same seed gives the same result.
    popsize : int
        Population = ``popsize`` × 9 members (default 10).
    maxiter : int
        Maximum number of generations (default 100); the search also stops when the
        population's costs agree to 1 % (scipy's ``tol``).
    residual : {"distance", "squared"}
        ``|D(y − b)| − |H|`` (default) or ``|D(y − b)|² − |H|²`` (eq. B1).
    polish : bool
        Polish the best member by Levenberg–Marquardt on all samples (default ``True``).

    Returns
    -------
    Calibration
        Frame ``"spd"``; diagnostics as in the module docstring.
    """
    squared = residual == "squared"
    norm = normalise(problem)
    u = norm.u
    stride = max(1, math.ceil(len(u) / MAX_SEARCH_SAMPLES))
    ref = norm.ref
    search_ref = ref if np.ndim(ref) == 0 else ref[::stride]
    cost = _Cost(u[::stride], search_ref, squared)
    low = np.r_[u.min(axis=0), np.full(6, -BOX_HALF_WIDTH)]
    high = np.r_[u.max(axis=0), np.full(6, BOX_HALF_WIDTH)]
    result = evolve(cost, low, high, popsize, maxiter, np.random.default_rng(seed))
    d, b = _members_to_matrices(np.asarray(result.x, dtype=float)[:, None])
    p = np.concatenate((d[0].ravel(), b[0]))
    diagnostics: dict = {
        "de_evaluations": cost.evaluations,
        "de_generations": int(result.nit),
        "de_cost": float(result.fun),
        "de_search_samples": int(cost.monomials.shape[1]),
        "seed": seed,
    }
    polish_nfev = polish_iterations = 0
    message = ""
    success = True
    if polish:
        ls = solve(
            full_residual, p, full_jacobian, method="lm", tol=_POLISH_TOL, args=(u, ref, squared)
        )
        diagnostics.update(ls.diagnostics())
        polish_nfev = ls.nfev
        polish_iterations = ls.njev or 0
        if ls.converged:
            p = ls.x
        else:
            success = False
            message = f"least-squares polish failed: {ls.message}"
    matrix_u = spd_part(p[:9].reshape(3, 3))  # same magnitudes, SPD frame (§3.2.5)
    final = full_residual(np.concatenate((matrix_u.ravel(), p[9:])), u, ref, squared)
    diagnostics.update(
        polish_nfev=polish_nfev,
        nfev=cost.evaluations + polish_nfev,
        iterations=int(result.nit) + polish_iterations,
        cost=float(0.5 * final @ final),
    )
    return norm.calibration(
        p[9:], matrix_u, success=success, message=message, diagnostics=diagnostics
    )
