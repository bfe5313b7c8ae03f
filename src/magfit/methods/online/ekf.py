r"""Real-time attitude-independent extended Kalman filter (docs/theory.md §10.3).

After Crassidis, Lai & Harman, "Real-time attitude-independent three-axis magnetometer
calibration", JGCD 28(1), 2005 (the paper's probable ref. 17; citation from memory).

State
    TWOSTEP's intermediate parameters (§3.3.1, eq. C1), 9 numbers
    ``θ' = [c₁, c₂, c₃, E₁₁, E₂₂, E₃₃, E₁₂, E₁₃, E₂₃]`` with ``E = Q² − I`` and
    ``c = Q² b`` for the model ``h = Q (y − b)``, ``|h| = F``; constant or slowly varying
    (random walk with process noise ``q·I`` per sample).
Measurement (eq. C2, uncentred)
    ``z_k = |u_k|² − 1`` with model ``h_k(θ') = L_k θ' − β(θ')``,
    ``L_k = [2u₁, 2u₂, 2u₃, −u₁², −u₂², −u₃², −2u₁u₂, −2u₁u₃, −2u₂u₃]``,
    ``β = cᵀ(I + E)⁻¹c``; Jacobian ``H_k = L_k − ∂β/∂θ'`` (§3.3.3:
    ``∂β/∂c = 2b̃``, ``∂β/∂E_ii = −b̃ᵢ²``, ``∂β/∂E_ij = −2b̃ᵢb̃ⱼ``, ``b̃ = (I+E)⁻¹c``);
    variance ``σ_k² = 4σ²|u_k − b̃|² + 6σ⁴``.
Update (scalar innovation, Joseph form)
    ``K = P Hᵀ/(H P Hᵀ + σ_k²)``, ``θ' ← θ' + K (z_k − h_k)``,
    ``P ← (I − K H) P (I − K H)ᵀ + σ_k² K Kᵀ``, then ``P ← P + q I``.
Extraction (eq. C5), at any time
    ``I + E = U S Uᵀ`` (must be positive definite), ``Q = U S^{1/2} Uᵀ`` (SPD),
    ``b = (I + E)⁻¹ c``.
Units
    Everything runs in normalised coordinates ``u = (y − y_ref)/s`` with target magnitude
    1, so ``σ`` (option ``noise``) is a fraction of the field and ``q`` (option
    ``process_noise``) is per sample in normalised state units; results are mapped back
    (``o = y_ref + s·b``, ``W = F·Q/s``). The batch method fixes ``y_ref, s`` from a
    sphere fit of all samples (exactly translation and scale equivariant); the streaming
    :class:`~magfit.EKFCalibrator` fixes them from its first samples.
Start [proposed]
    Method A (``quadric``) on the first samples gives the starting state
    (``E₀ = W_A² − I``, ``c₀ = W_A² o_A`` — the robust TWOSTEP recipe of §3.3.5) once
    its design condition number is below :data:`START_CONDITION` (at least ``warmup``
    samples are taken, more while they sweep too little of the sphere). The start
    covariance is the information of those samples at that state,
    ``P = (I/p₀ + Σ H_kᵀH_k/σ_k²)⁻¹`` (``p₀ = 1``); the filter then continues with the
    next sample. §10.3's start — the sphere ``c = 0, E = 0`` with a large ``P₀`` — is
    used only when the first samples cannot determine a quadric at all. Trials behind
    these choices: from the sphere start the filter diverged in 2 of 10 runs on strongly
    distorted simulated data (``T_GEN`` of the tests, ±30 % scale; offset errors of 3 F)
    and kept 4·10⁻⁴ F offset error after 2300 noise-free samples in the others (the
    linearisation errors of the first updates stay in the estimate and decay like
    ``1/N``); on the real Nexus 5 recording (tyrex ``d1``) even a quadric start with
    ``P₀ = I`` diverged (offset 760 µT off); on simulated hand-held sweeps a start with
    condition number up to 100 ended 2·10⁻³–2·10⁻² F from ``quadric``, up to 30 within
    10⁻⁴ F. From the information start one pass is exact on noise-free data and within
    0.2 µT of ``quadric`` on the Nexus 5 recording. A step that would leave ``I + E``
    without positive eigenvalues is halved (the Joseph form keeps ``P`` consistent for
    the shrunk gain). A further pass (``passes > 1``) starts from the current state with
    the start block's information re-linearised there and continues after that block,
    so no sample is counted twice in ``P`` (restarting at ``P₀ = I`` instead made a
    second pass worse than one).
Diagnostics
    ``iterations`` follows the package convention (updates of the estimate): the number
    of accepted filter updates, summed over all passes (skipped samples and the start
    block's information do not count); ``passes`` is reported separately.
Minimum data
    9 samples with 3-D coverage; a single pass over a tumbling set converges.
    The constant-|H| scale degeneracy of §3.3.5 does not arise (uncentred measurement).
Cost
    O(9²) per sample. The streaming calibrator: numpy per sample (60–90 µs per sample
    measured). The batch method runs the same recursion with scalar arithmetic
    (:func:`ekf_pass`); not order invariant (a one-pass filter).

Status: model and measurement [reconstructed, after Crassidis et al. and §3.3]; Joseph
form [§10.3]; normalisation, start, step halving and pass handling [proposed].
The TWOSTEP helpers (``linear_rows``, ``beta_and_gradient``, ``extract``,
``state_from_ellipsoid``, ``symmetric_from_state``) come from :mod:`magfit.methods.twostep`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.linear import (
    precondition,
)
from magfit.core.numeric import SYM_PAIRS, magnitude_rms
from magfit.methods.online.streaming import (
    _Streaming,
    batch_solution,
    check_nonnegative,
)
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem, planarity_index
from magfit.methods.registry import register, run
from magfit.methods.twostep import (
    beta_and_gradient,
    extract,
    linear_rows,
    state_from_ellipsoid,
    symmetric_from_state,
)

#: Relative rms residual above which a batch EKF result is reported as diverged.
DIVERGED_RELATIVE_RESIDUAL = 0.1
#: ... and as not converged when its residual exceeds this multiple of the batch fit's.
NOT_CONVERGED_RATIO = 1.25
#: Relative residuals below this are rounding (an exact fit's |m|/F − 1 is a few ulp per
#: sample), where the filter and the batch fit cannot be told apart: the comparison with
#: the batch fit uses at least this.
ROUNDING_RESIDUAL = 1000 * float(np.finfo(float).eps)

__all__ = [
    "P0_SCALE",
    "START_SPREAD",
    "WARMUP_PLANARITY",
    "EKFCalibrator",
    "beta_and_gradient",
    "ekf_pass",
    "ekf_update",
    "extract",
    "fit_ekf",
    "linear_rows",
    "start_covariance",
    "start_state",
    "state_from_ellipsoid",
    "symmetric_from_state",
]

#: Initial covariance ``P₀ = P0_SCALE·I`` (normalised units: an uncertainty of the size
#: of the field itself in every state).
P0_SCALE = 1.0
#: Smallest eigenvalue of ``I + E`` an update may leave; a step that would go below is
#: halved (up to :data:`MAX_HALVINGS` times) and the covariance updated with the shrunk
#: gain (the Joseph form is valid for any gain).
MIN_EIGENVALUE = 1e-3
MAX_HALVINGS = 30
#: Condition number below which the warm-up samples determine the Method A start (a
#: full sphere gives 3–10). Looser starts let hand-held data diverge: with 100, the
#: offset ended 2·10⁻³–2·10⁻² F from quadric's on slowly swept simulated recordings,
#: with 30 within 10⁻⁴ F.
START_CONDITION = 30.0
#: Loosest start accepted when the warm-up buffer is full (or the data end).
FORCED_START_CONDITION = 1e6


def start_state(u: np.ndarray) -> tuple[np.ndarray | None, float]:
    r"""Method A on normalised samples ``u`` (n, 3) as a starting state (§3.3.5 recipe).

    Returns ``(θ', condition number of the quadric design)``; ``θ'`` is ``None`` when the
    quadric is no ellipsoid. The caller compares the condition number with
    :data:`START_CONDITION`.
    """
    cal = run("quadric", FitProblem(mag=u), precondition=True)
    cond = float(cal.diagnostics.get("condition_number", math.inf))
    if not cal.success:
        return None, cond
    return state_from_ellipsoid(cal.hard_iron_offset, cal.soft_iron_matrix), cond


def start_covariance(
    theta: np.ndarray, rows: np.ndarray, u: np.ndarray, sigma: float
) -> np.ndarray:
    r"""Covariance after the warm-up samples, linearised at the start ``θ'`` (9, 9).

    ``P = (I/p₀ + Σ_k H_kᵀH_k/σ_k²)⁻¹`` with ``H_k = L_k − ∂β/∂θ'`` and
    ``σ_k² = 4σ²|u_k − b̃|² + 6σ⁴`` — what the filter would hold after processing the
    warm-up samples ``u`` (n, 3) (rows ``L_k``, (n, 9)) from the prior ``P₀ = p₀ I``
    without linearisation error. The warm-up samples are not processed again.
    """
    _, grad = beta_and_gradient(theta)
    h = rows - grad
    d = u - 0.5 * grad[:3]
    var = 4.0 * sigma * sigma * np.einsum("ij,ij->i", d, d) + 6.0 * sigma**4
    info = (h / var[:, None]).T @ h + np.eye(9) / P0_SCALE
    cov = np.linalg.inv(info)
    return 0.5 * (cov + cov.T)


def ekf_update(
    theta: np.ndarray,
    cov: np.ndarray,
    row: np.ndarray,
    u: np.ndarray,
    sigma: float,
    process_noise: float,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    r"""One EKF step for a normalised sample ``u`` (3,), Joseph form (§10.3).

    Parameters
    ----------
    theta : ndarray, shape (9,)
        State ``θ'``.
    cov : ndarray, shape (9, 9)
        Covariance ``P``.
    row : ndarray, shape (9,)
        ``L_k`` of ``u`` (:func:`linear_rows`).
    u : ndarray, shape (3,)
        Normalised sample.
    sigma : float
        Measurement noise std as a fraction of the field.
    process_noise : float
        ``q`` added to the diagonal of ``P`` after the update.

    Returns
    -------
    theta, cov : the updated state and covariance
    innovation : float
        ``z_k − h_k(θ')`` before the update (``|Q(u − b)|² − 1`` at the prior state).
    step : float
        Fraction of the Kalman step taken (1, or less when the full step would have
        left ``I + E`` without positive eigenvalues ≥ :data:`MIN_EIGENVALUE`).

    Raises
    ------
    numpy.linalg.LinAlgError
        ``I + E`` singular at the prior state.
    """
    beta, grad = beta_and_gradient(theta)
    bt = 0.5 * grad[:3]
    h = row - grad
    innovation = float(u @ u - 1.0 - (row @ theta - beta))
    d = u - bt
    var = 4.0 * sigma * sigma * float(d @ d) + 6.0 * sigma**4
    ph = cov @ h
    gain = ph / (float(h @ ph) + var)
    step = 1.0
    for _ in range(MAX_HALVINGS):
        new = theta + (step * innovation) * gain
        if _positive_definite(new, MIN_EIGENVALUE):
            break
        step *= 0.5
    else:
        new, step = theta, 0.0
    gain = step * gain
    a = _EYE9 - gain[:, None] * h[None, :]
    cov = a @ cov @ a.T + var * (gain[:, None] * gain[None, :])
    if process_noise:
        cov[_DIAG9] += process_noise
    return new, cov, innovation, step


_EYE9 = np.eye(9)
_DIAG9 = np.diag_indices(9)


def _positive_definite(theta: np.ndarray, margin: float) -> bool:
    """Whether ``I + E − margin·I`` is positive definite (Sylvester's criterion)."""
    e11, e22, e33, e12, e13, e23 = (float(v) for v in theta[3:9])
    a11, a22, a33 = 1.0 + e11 - margin, 1.0 + e22 - margin, 1.0 + e33 - margin
    if not a11 > 0:
        return False
    m2 = a11 * a22 - e12 * e12
    if not m2 > 0:
        return False
    det = (
        a11 * (a22 * a33 - e23 * e23)
        - e12 * (e12 * a33 - e23 * e13)
        + e13 * (e12 * e23 - a22 * e13)
    )
    return det > 0


def reference_sphere(mag: np.ndarray) -> tuple[np.ndarray, float]:
    r"""Centre (3,) and radius of a sphere fit (§4.1), falling back to mean / RMS radius.

    Used to fix the normalisation ``u = (y − centre)/radius`` from all samples (batch
    method) or from the first samples (streaming); exactly translation and scale
    equivariant.
    """
    cal = run("sphere", FitProblem(mag=mag), precondition=True)
    radius = cal.diagnostics.get("radius")
    if cal.success and radius is not None and math.isfinite(radius) and radius > 0:
        return cal.hard_iron_offset, float(radius)
    return precondition(mag)


OPTIONS = (
    Option(
        "noise_fraction",
        0.01,
        float,
        "measurement noise std",
        low=0,
        low_open=True,
        unit="fraction of F",
    ),
    Option(
        "process_noise",
        0.0,
        float,
        "random-walk variance q per sample (0 = constant)",
        low=0.0,
        unit="normalised state² per sample",
    ),
    Option("passes", 1, int, "passes over the data", low=1, unit="passes"),
    Option("warmup", 50, int, "samples that fix the starting state", low=9, unit="samples"),
)


#: Planarity index (§2.4) the EKF's first samples need before they fix the normalisation.
WARMUP_PLANARITY = 0.05
#: The EKF starts only once the normalised samples' rms spread about their mean reaches
#: this (a full sphere gives 1, a 60° cap about 0.45): a short arc plus noise looks well
#: conditioned once centred and scaled, but determines no ellipsoid.
START_SPREAD = 0.5


class EKFCalibrator(_Streaming):
    r"""Real-time attitude-independent EKF calibrator (docs/theory.md §10.3).

    Parameters
    ----------
    field_strength : float
        Target ``|m|`` of the result (1.0 = normalised, or a physical value).
    noise : float
        Measurement noise std as a fraction of the field magnitude (default 0.01).
    process_noise : float
        ``q``: variance added to every state per sample (normalised units, default 0 =
        constant calibration). In a trial (σ = 0.4 % of the field, a 0.2 F step)
        1e-7 followed the step to 0.1 % of F within about 300 samples and 1e-6 within
        100, at the price of a noisier estimate (0.2–0.5 % of F).
    warmup : int
        Minimum number of first samples that fix the normalisation and the starting
        state (default 50, at least 9); more are buffered while they do not determine
        an ellipsoid well.
    centre, scale : array_like (3,) and float, optional
        Fix the normalisation ``u = (y − centre)/scale`` (raw units) instead of taking
        it from a sphere fit of the first samples.
    unit : str, optional
        Unit label stored in the solution.

    Attributes
    ----------
    state : ndarray, shape (9,)
        ``θ' = [c₁, c₂, c₃, E₁₁, E₂₂, E₃₃, E₁₂, E₁₃, E₂₃]`` (normalised units).
    covariance : ndarray, shape (9, 9)
        ``P`` of :attr:`state`.
    n_seen : int
        Samples processed (buffered warm-up samples included once they are processed).

    Raises
    ------
    InputError
        Non-positive ``field_strength`` or ``noise``, negative ``process_noise``,
        ``warmup`` < 9, a half-given or invalid reference.
    """

    method = "ekf"

    def __init__(
        self,
        field_strength: float = 1.0,
        *,
        noise: float = 0.01,
        process_noise: float = 0.0,
        **setup: Any,
    ) -> None:
        super().__init__(field_strength, **setup)  # warmup, centre, scale, unit
        self.noise = check_nonnegative("noise", noise)
        if self.noise == 0:
            raise InputError("option `noise` must be positive, got 0")
        self.process_noise = check_nonnegative("process_noise", process_noise)
        self.state = np.zeros(9)
        self.covariance = P0_SCALE * np.eye(9)
        self.passes = 1
        self.updates = 0
        self.skipped = 0
        self.shrunk = 0
        self.start = ""
        self.start_condition = math.nan
        self._start_block: tuple[np.ndarray, np.ndarray] | None = None

    def restart_covariance(self) -> int:
        r"""Start a further pass over the same data from the current state.

        The covariance is rebuilt from the start block's information, re-linearised at
        the current state (:func:`~magfit.methods.online.ekf.start_covariance`), so no sample
        is counted twice; after a sphere start it is reset to ``P₀``.

        Returns
        -------
        int
            How many leading samples of the data that information already holds (feed
            the pass from there); 0 after a sphere start or before the warm-up.
        """
        self.passes += 1
        if self._start_block is None:
            self.covariance = P0_SCALE * np.eye(9)
            return 0
        rows, u = self._start_block
        self.covariance = start_covariance(self.state, rows, u, self.noise)
        self.n_used += len(u)
        return len(u)

    def _steps(self, u: np.ndarray) -> None:
        rows = linear_rows(u)
        for row, uk in zip(rows, u, strict=True):
            self._step_row(row, uk)
            self.n_seen += 1

    def _step_row(self, row: np.ndarray, u: np.ndarray) -> None:
        try:
            theta, cov, _, step = ekf_update(
                self.state, self.covariance, row, u, self.noise, self.process_noise
            )
        except np.linalg.LinAlgError:
            self.skipped += 1
            return
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(cov))):
            self.skipped += 1
            return
        self.state, self.covariance = theta, cov
        self.shrunk += step < 1.0
        self.n_used += 1
        self.updates += 1

    def _try_start(self, buffer: np.ndarray, forced: bool) -> bool:
        if self._given_centre is not None:
            centre, scale = self._given_centre, self._given_scale
        else:
            kappa = planarity_index(buffer)
            if kappa < WARMUP_PLANARITY and not forced:
                return False
            centre, scale = reference_sphere(buffer)
        centre, scale = np.asarray(centre, dtype=float), float(scale)
        u = (buffer - centre) / scale
        # the start needs samples spread over a good part of the sphere, not a short arc
        if not forced and not np.sqrt(np.trace(np.cov(u.T))) >= START_SPREAD:
            return False
        theta, cond = start_state(u)
        good = theta is not None and cond < START_CONDITION
        if not (good or forced):
            return False
        if theta is not None and not cond < FORCED_START_CONDITION:
            theta = None
        self.centre, self.scale = centre, scale
        self.start_condition = cond
        rows = linear_rows(u)
        if theta is None:
            self._warn_forced(
                f"do not determine an ellipsoid (condition number {cond:.3g}); starting "
                "from a sphere"
            )
            self.start = "sphere"
            self.state = np.zeros(9)
            self.covariance = P0_SCALE * np.eye(9)
            for row, uk in zip(rows, u, strict=True):
                self._step_row(row, uk)
            return True
        if not good:
            self._warn_forced(f"determine the start poorly (condition number {cond:.3g})")
        self.start = "quadric"
        self.state = theta
        self._start_block = (rows, u)
        self.covariance = start_covariance(theta, rows, u, self.noise)
        self.n_used += len(u)
        return True

    @property
    def offset_covariance(self) -> np.ndarray:
        r"""Covariance of the offset ``o`` (3, 3), raw units², from ``P``.

        First-order propagation through ``b = (I + E)⁻¹c``:
        ``∂b/∂c = (I+E)⁻¹``, ``∂b/∂E_ij = −(I+E)⁻¹(e_i b_j + e_j b_i)`` (halved for
        ``i = j``); NaN before the warm-up or when ``I + E`` is singular.
        """
        if not self.ready:
            return np.full((3, 3), np.nan)
        a = np.eye(3) + symmetric_from_state(self.state)
        try:
            a_inv = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            return np.full((3, 3), np.nan)
        b = a_inv @ self.state[:3]
        jac = np.zeros((3, 9))
        jac[:, :3] = a_inv
        for k, (i, j) in enumerate(SYM_PAIRS):
            col = np.zeros(3)
            col[i] += b[j]
            if i != j:
                col[j] += b[i]
            jac[:, 3 + k] = -a_inv @ col
        cov = jac @ self.covariance @ jac.T
        return 0.5 * (cov + cov.T) * self.scale**2

    def solution(self) -> Calibration:
        r"""The current calibration.

        Returns
        -------
        Calibration
            Frame ``"spd"``, method ``"ekf"``; ``success`` is false when ``I + E`` is not
            positive definite. ``residual_rms`` is NaN (the samples are not kept).
            ``diagnostics``: ``offset_std`` (raw units), ``samples_seen``,
            ``samples_used``, ``samples_skipped``, ``passes``, ``iterations`` (accepted
            filter updates),
            ``reference_centre``, ``reference_scale``, ``start``, ``start_condition``,
            ``steps_shrunk``.

        Raises
        ------
        DegenerateDataError
            Fewer than 9 samples so far.
        """
        self.finish_warmup()
        offset_u, matrix_u, ok = extract(self.state)
        std = np.sqrt(np.clip(np.diag(self.offset_covariance), 0.0, None))
        message = "" if ok else "EKF state is not an ellipsoid (I + E not positive definite)"
        diag = {
            "offset_std": std.tolist(),
            "samples_skipped": self.skipped,
            "passes": self.passes,
            "iterations": self.updates,
            "start": self.start,
            "start_condition": self.start_condition,
            "steps_shrunk": int(self.shrunk),
        }
        if not ok:
            offset_u = np.where(np.isfinite(offset_u), offset_u, 0.0)
        return self._calibration(offset_u, matrix_u, ok, message, diag)


def ekf_pass(
    theta: np.ndarray,
    cov: np.ndarray,
    rows: np.ndarray,
    u: np.ndarray,
    sigma: float,
    process_noise: float,
) -> tuple[np.ndarray, np.ndarray, int, int, int]:
    r""":func:`ekf_update` over the samples ``u`` (m, 3) in order, with scalar arithmetic.

    The same filter: the state, ``β``, ``b̃`` and the step halving in Python floats
    (``(I + E)⁻¹c`` by cofactors, Sylvester's test inline), only ``P h`` and the rank-one
    covariance update in BLAS (``dgemv`` and ``dger`` in place: one call each, no
    temporaries). For a scalar innovation the Joseph form with the gain
    ``K = s·P h/S`` (``S = hᵀP h + σ_k²``, step fraction ``s``) equals
    ``P − (2s − s²) P h hᵀP / S`` exactly, which is what is computed; the two agree to
    rounding (the tests compare with :class:`EKFCalibrator`'s per-sample
    :func:`ekf_update` to 1e-9). A sample whose prior ``I + E`` is singular, or whose
    update is not finite, is skipped as in :class:`EKFCalibrator`.

    Parameters
    ----------
    theta : ndarray, shape (9,)
    cov : ndarray, shape (9, 9)
    rows : ndarray, shape (m, 9)
        ``L_k`` of the samples (:func:`linear_rows`).
    u : ndarray, shape (m, 3)
        Normalised samples.
    sigma, process_noise : float
        As for :func:`ekf_update`.

    Returns
    -------
    theta, cov : ndarray
        State and covariance after the samples.
    updates, skipped, shrunk : int
        Accepted updates, skipped samples, updates with a shrunk step.
    """
    from scipy.linalg.blas import dgemv, dger

    c1, c2, c3, e11, e22, e33, e12, e13, e23 = (float(v) for v in theta)
    # Fortran order: BLAS updates it in place (a C-ordered array would be copied)
    cov = np.array(cov, dtype=float, order="F")
    diag = _DIAG9
    s2, s4 = 4.0 * sigma * sigma, 6.0 * sigma**4
    one = 1.0 - MIN_EIGENVALUE
    updates = skipped = shrunk = 0
    isfinite = math.isfinite
    for (r0, r1, r2, r3, r4, r5, r6, r7, r8), (x, y, z) in zip(
        rows.tolist(), u.tolist(), strict=True
    ):
        a11, a22, a33 = 1.0 + e11, 1.0 + e22, 1.0 + e33
        k11 = a22 * a33 - e23 * e23
        k12 = e13 * e23 - e12 * a33
        k13 = e12 * e23 - a22 * e13
        det = a11 * k11 + e12 * k12 + e13 * k13
        if det == 0.0 or not isfinite(det):
            skipped += 1
            continue
        k22 = a11 * a33 - e13 * e13
        k23 = e12 * e13 - a11 * e23
        k33 = a11 * a22 - e12 * e12
        b1 = (k11 * c1 + k12 * c2 + k13 * c3) / det
        b2 = (k12 * c1 + k22 * c2 + k23 * c3) / det
        b3 = (k13 * c1 + k23 * c2 + k33 * c3) / det
        beta = c1 * b1 + c2 * b2 + c3 * b3
        h0, h1, h2 = r0 - 2.0 * b1, r1 - 2.0 * b2, r2 - 2.0 * b3
        h3, h4, h5 = r3 + b1 * b1, r4 + b2 * b2, r5 + b3 * b3
        h6, h7, h8 = r6 + 2.0 * b1 * b2, r7 + 2.0 * b1 * b3, r8 + 2.0 * b2 * b3
        predicted = (
            r0 * c1 + r1 * c2 + r2 * c3 + r3 * e11 + r4 * e22 + r5 * e33
            + r6 * e12 + r7 * e13 + r8 * e23
        )  # fmt: skip
        innovation = x * x + y * y + z * z - 1.0 - (predicted - beta)
        dx, dy, dz = x - b1, y - b2, z - b3
        var = s2 * (dx * dx + dy * dy + dz * dz) + s4
        ph = dgemv(1.0, cov, (h0, h1, h2, h3, h4, h5, h6, h7, h8))
        p0, p1, p2, p3, p4, p5, p6, p7, p8 = ph.tolist()
        total = var + (
            h0 * p0 + h1 * p1 + h2 * p2 + h3 * p3 + h4 * p4 + h5 * p5
            + h6 * p6 + h7 * p7 + h8 * p8
        )  # fmt: skip
        step = 1.0
        for _ in range(MAX_HALVINGS):
            f = step * innovation / total
            n11, n22, n33 = e11 + f * p3, e22 + f * p4, e33 + f * p5
            n12, n13, n23 = e12 + f * p6, e13 + f * p7, e23 + f * p8
            m11, m22, m33 = one + n11, one + n22, one + n33
            if (
                m11 > 0
                and m11 * m22 - n12 * n12 > 0
                and m11 * (m22 * m33 - n23 * n23)
                - n12 * (n12 * m33 - n23 * n13)
                + n13 * (n12 * n23 - m22 * n13)
                > 0
            ):
                n1, n2, n3 = c1 + f * p0, c2 + f * p1, c3 + f * p2
                break
            step *= 0.5
        else:
            n1, n2, n3, n11, n22, n33, n12, n13, n23 = c1, c2, c3, e11, e22, e33, e12, e13, e23
            step = 0.0
        coef = (2.0 * step - step * step) / total
        if not (
            isfinite(coef)
            and isfinite(n1 + n2 + n3 + n11 + n22 + n33 + n12 + n13 + n23)
            and isfinite(p0 + p1 + p2 + p3 + p4 + p5 + p6 + p7 + p8)
        ):
            skipped += 1
            continue
        if coef:
            dger(-coef, ph, ph, a=cov, overwrite_a=True)
        if process_noise:
            cov[diag] += process_noise
        c1, c2, c3, e11, e22, e33, e12, e13, e23 = n1, n2, n3, n11, n22, n33, n12, n13, n23
        updates += 1
        shrunk += step < 1.0
    state = np.array([c1, c2, c3, e11, e22, e33, e12, e13, e23])
    return state, np.ascontiguousarray(cov), updates, skipped, shrunk


class _BlockEKF(EKFCalibrator):
    """:class:`EKFCalibrator` whose blocks of samples go through :func:`ekf_pass`."""

    def _steps(self, u: np.ndarray) -> None:
        theta, cov, updates, skipped, shrunk = ekf_pass(
            self.state, self.covariance, linear_rows(u), u, self.noise, self.process_noise
        )
        self.state, self.covariance = theta, cov
        self.n_seen += len(u)
        self.n_used += updates
        self.updates += updates
        self.skipped += skipped
        self.shrunk += shrunk


@register(
    "ekf",
    summary="real-time attitude-independent EKF (Crassidis et al.), one pass, streaming",
    options=OPTIONS,
    min_samples=9,
    order_invariant=False,
)
def fit_ekf(
    problem: FitProblem,
    *,
    noise_fraction: float,
    process_noise: float,
    passes: int,
    warmup: int,
) -> Calibration:
    r"""Batch form of :class:`~magfit.EKFCalibrator`: feed all samples in order.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9), in time order.
    noise : float
        Measurement noise std as a fraction of the field (default 0.01); with
        ``process_noise = 0`` it only sets the weight of the initial covariance.
    process_noise : float
        ``q`` per sample (normalised state units, default 0 = constant calibration);
        1e-7 … 1e-6 lets the filter follow a hard-iron change within 100–300 samples.
    passes : int
        Passes over the data (default 1); each further pass starts from the previous
        estimate with the start block's information re-linearised there.
    warmup : int
        Samples that fix the starting state (default 50, at least 9; more are taken
        when the first ones do not determine a quadric).

    Returns
    -------
    Calibration
        Frame ``"spd"``. ``diagnostics``: ``offset_std`` (raw units, from ``P``),
        ``passes``, ``iterations`` (accepted filter updates over all passes),
        ``reference_centre``, ``reference_scale``, ``start`` (``"quadric"`` or ``"sphere"``),
        ``start_condition``, ``steps_shrunk``, ``samples_seen``, ``samples_used``.

    Raises
    ------
    InputError
        Negative ``noise``/``process_noise``, ``passes`` < 1, ``warmup`` < 9.
    """
    noise = noise_fraction
    centre, radius = reference_sphere(problem.mag)
    cal = batch_solution(
        _BlockEKF,
        problem,
        centre,
        radius,
        passes=passes,
        noise=noise,
        process_noise=process_noise,
        warmup=warmup,
    )
    if cal.success and np.isfinite(cal.soft_iron_matrix).all():
        # A filter can diverge (e.g. on long, highly correlated, slowly turning records):
        # never report that as a calibration. 10 % of the field is far above any noise.
        rel = _relative_residual(problem.mag, cal)
        cal.diagnostics["relative_residual"] = rel
        if not rel < DIVERGED_RELATIVE_RESIDUAL:
            cal.success = False
            cal.message = (
                f"the filter diverged: |m| deviates by {100 * rel:.0f} % (rms) from the field "
                "strength on the data; use quadric, or ekf with more passes or process noise"
            )
        else:
            # compare with the batch algebraic fit of the same data (cheap): a filter that
            # settled on another ellipsoid leaves clearly larger magnitude residuals
            ref = run("quadric", problem)
            if ref.success:
                ref_rel = _relative_residual(problem.mag, ref)
                cal.diagnostics["batch_relative_residual"] = ref_rel
                if rel > NOT_CONVERGED_RATIO * max(ref_rel, ROUNDING_RESIDUAL):
                    cal.success = False
                    cal.message = (
                        f"the filter has not converged: |m| residual {100 * rel:.2f} % vs "
                        f"{100 * ref_rel:.2f} % for the batch quadric fit of the same data"
                    )
    return cal


def _relative_residual(mag: np.ndarray, cal: Calibration) -> float:
    """RMS of ``|W (y − o)|/F − 1`` over ``mag`` (dimensionless)."""
    rms = magnitude_rms(mag, cal.hard_iron_offset, cal.soft_iron_matrix, cal.field_strength)
    return rms / cal.field_strength
