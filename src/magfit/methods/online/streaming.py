r"""Streaming (online) calibration: feed samples as they arrive, ask for the estimate any time.

Two estimators, both O(1) memory after a short warm-up buffer:

:class:`EKFCalibrator`
    The real-time attitude-independent extended Kalman filter of docs/theory.md §10.3
    (after Crassidis, Lai & Harman 2005); maths in :mod:`magfit.methods.online.ekf`. Optional
    process noise tracks a slowly changing hard iron. Batch method ``ekf``.
:class:`RLSCalibrator`
    Recursive least squares for Method A (§10.4, §4.7 rule 5) with forgetting factor and
    direction-binned gating; maths in :mod:`magfit.methods.online.rls`. Batch method ``rls``
    (equal to ``quadric`` with the defaults).

Both share the life cycle ``EKFCalibrator(...)`` → :meth:`update` (one sample, shape (3,),
or a block, shape (n, 3)) → :meth:`solution` (a :class:`~magfit.Calibration`, any time
after the warm-up) and expose their state covariance as :attr:`covariance`.

Warm-up and pre-conditioning
    Both run in normalised coordinates ``u = (y − y_ref)/s``. ``y_ref`` and ``s`` are
    fixed once: given as ``centre`` and ``scale`` (raw units; e.g. a previous offset and
    the nominal field magnitude), or else taken from the first ``warmup`` samples —
    a sphere fit (EKF) or their mean and RMS radius (RLS, the same rule as ``quadric``).
    Samples are buffered until those first samples are adequate (EKF: planarity index
    ≥ :data:`WARMUP_PLANARITY` and a Method A start with condition number below
    :data:`~magfit.methods.online.ekf.START_CONDITION` = 30 — hand-held sweeps need a few
    hundred samples; RLS: the nine coefficients determined, condition number below
    1e8), at most ``20·warmup`` samples; beyond that the buffer is used as it is, with a
    :class:`~magfit.core.errors.MagfitWarning`. :meth:`~EKFCalibrator.solution` (or
    :meth:`~EKFCalibrator.finish_warmup`) ends the warm-up early when asked (at least 9
    samples).
Progress
    :func:`track` feeds a recording block by block and yields a :class:`Progress` after
    each block (current offset, residual of that block). The batch methods ``ekf`` and
    ``rls`` report through the callback installed by :func:`reporting` (this is what
    ``magfit fit --progress`` uses); the library itself never prints.

Examples
--------
>>> import numpy as np
>>> from magfit.methods.online.streaming import EKFCalibrator
>>> rng = np.random.default_rng(1)
>>> h = rng.normal(size=(2000, 3)); h /= np.linalg.norm(h, axis=1, keepdims=True)
>>> raw = 48.0 * h @ np.diag([1.1, 0.9, 1.0]) + [20.0, -5.0, 40.0]
>>> ekf = EKFCalibrator(field_strength=48.0)
>>> for block in np.array_split(raw, 20):
...     _ = ekf.update(block)
>>> np.round(ekf.solution().hard_iron_offset, 3)
array([20., -5., 40.])
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import DegenerateDataError, InputError, MagfitWarning
from magfit.core.linear import (
    design_r_factor,
    precondition,
    quadric_parts,
    quadric_to_ellipsoid,
    triangular_condition,
)
from magfit.methods.online.ekf import (
    FORCED_START_CONDITION,
    P0_SCALE,
    START_CONDITION,
    check_count,
    check_nonnegative,
    ekf_update,
    extract,
    linear_rows,
    reference_sphere,
    start_covariance,
    start_state,
    symmetric_from_state,
)
from magfit.methods.online.rls import (
    GATE_GRID,
    RESYMMETRISE,
    check_forgetting,
    rls_update,
)
from magfit.methods.problem import planarity_index
from magfit.methods.quadric import quadric_rows

__all__ = [
    "WARMUP_PLANARITY",
    "EKFCalibrator",
    "Progress",
    "RLSCalibrator",
    "reporting",
    "run_batch",
    "track",
]

#: Planarity index (§2.4) the EKF's first samples need before they fix the normalisation.
WARMUP_PLANARITY = 0.05
#: The warm-up buffer grows to at most this many times ``warmup`` samples.
MAX_WARMUP_FACTOR = 20
#: At least this many samples may be buffered before a start is forced.
MIN_WARMUP_CAP = 5000
#: The EKF starts only once the normalised samples' rms spread about their mean reaches
#: this (a full sphere gives 1, a 60° cap about 0.45): a short arc plus noise looks well
#: conditioned once centred and scaled, but determines no ellipsoid.
START_SPREAD = 0.5
#: Condition number below which RLS's first samples count as determining all coefficients.
RLS_START_CONDITION = 1e8
#: While buffering, adequacy is re-checked every this many samples.
_CHECK_EVERY = 10


@dataclass(frozen=True)
class Progress:
    r"""Snapshot of a streaming fit, yielded by :func:`track`.

    Attributes
    ----------
    method : str
        ``"ekf"`` or ``"rls"``.
    n_seen : int
        Samples processed so far (counting every pass).
    n_total : int
        Samples the run will process in all.
    pass_index : int
        0-based pass number.
    hard_iron_offset : ndarray, shape (3,)
        Current offset estimate, raw units.
    residual_rms : float
        RMS of ``|W(y − o)| − F`` over the last block with the current estimate, units
        of ``field_strength`` (NaN when the estimate is not a valid ellipsoid).
    unit : str or None
        Unit label of the raw data.
    """

    method: str
    n_seen: int
    n_total: int
    pass_index: int
    hard_iron_offset: np.ndarray
    residual_rms: float
    unit: str | None = None


def _as_samples(samples: object) -> np.ndarray:
    try:
        arr = np.asarray(samples, dtype=float)
    except (TypeError, ValueError):
        raise InputError("Expected `samples` to be numeric with shape (3,) or (n, 3).") from None
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"Expected `samples` to have shape (3,) or (n, 3), got {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise InputError("`samples` contains NaN or infinite values.")
    return arr


def _check_reference(centre: object, scale: object) -> tuple[np.ndarray | None, float | None]:
    if (centre is None) != (scale is None):
        raise InputError("give both `centre` and `scale` or neither")
    if centre is None:
        return None, None
    c = np.asarray(centre, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise InputError(f"Expected `centre` to be 3 finite numbers, got {centre!r}")
    ok = isinstance(scale, (int, float, np.number)) and not isinstance(scale, bool)
    if not (ok and math.isfinite(float(scale)) and float(scale) > 0):
        raise InputError(f"`scale` must be a positive number, got {scale!r}")
    return c, float(scale)


class _Streaming:
    """Shared buffering, normalisation and bookkeeping of the streaming calibrators."""

    method = ""

    def __init__(
        self,
        field_strength: float,
        warmup: int,
        centre: object,
        scale: object,
        unit: str | None,
    ) -> None:
        ok = isinstance(field_strength, (int, float, np.number)) and not isinstance(
            field_strength, bool
        )
        if not (ok and math.isfinite(float(field_strength)) and float(field_strength) > 0):
            raise InputError(f"`field_strength` must be a positive number, got {field_strength!r}")
        self.field_strength = float(field_strength)
        self.warmup = check_count("warmup", warmup, 9)
        self._given_centre, self._given_scale = _check_reference(centre, scale)
        self.centre: np.ndarray | None = None
        self.scale: float | None = None
        self.unit = unit
        self.n_seen = 0
        self.n_used = 0
        self._buffer: list[np.ndarray] = []
        self._buffered = 0
        self._next_check = self.warmup

    @property
    def ready(self) -> bool:
        """Whether the warm-up is over (normalisation fixed, estimate available)."""
        return self.centre is not None

    def update(self, samples: object) -> _Streaming:
        r"""Process one sample (shape (3,)) or a block (shape (n, 3)) of raw samples.

        Returns the calibrator itself.

        Raises
        ------
        InputError
            Wrong shape or non-finite values.
        """
        arr = _as_samples(samples)
        if not self.ready:
            arr = self._fill(arr)
            if arr is None:
                return self
        self._steps((arr - self.centre) / self.scale)
        return self

    def _steps(self, u: np.ndarray) -> None:
        for row in u:
            self._step(row)
            self.n_seen += 1

    def _fill(self, arr: np.ndarray) -> np.ndarray | None:
        """Buffer samples until the warm-up can start; return the samples left over."""
        cap = max(MAX_WARMUP_FACTOR * self.warmup, MIN_WARMUP_CAP)
        while len(arr):
            take = min(len(arr), max(self._next_check - self._buffered, 1))
            self._buffer.append(arr[:take])
            self._buffered += take
            arr = arr[take:]
            if self._buffered < self._next_check:
                continue
            buffer = np.concatenate(self._buffer)
            forced = self._buffered >= cap
            if self._try_start(buffer, forced=forced):
                self._buffer = []
                self.n_seen += len(buffer)
                return arr
            if forced:  # pragma: no cover - _try_start always starts when forced
                raise RuntimeError("warm-up did not start")
            self._next_check = min(self._buffered + _CHECK_EVERY, cap)
        return None

    def finish_warmup(self) -> None:
        """End the warm-up now with the samples buffered so far (at least 9).

        Raises
        ------
        DegenerateDataError
            Fewer than 9 samples buffered.
        """
        if self.ready:
            return
        buffer = np.concatenate(self._buffer) if self._buffer else np.empty((0, 3))
        if len(buffer) < 9:
            raise DegenerateDataError(
                f"{self.method}: {len(buffer)} samples so far; at least 9 are needed"
            )
        self._try_start(buffer, forced=True)
        self._buffer = []
        self.n_seen += len(buffer)

    def _warn_forced(self, what: str) -> None:
        warnings.warn(
            f"{self.method}: the first {self._buffered} samples {what}; the estimate starts "
            "from them anyway and may converge slowly (give `centre` and `scale`, or start "
            "by rotating the sensor about two axes)",
            MagfitWarning,
            stacklevel=5,
        )

    def _calibration(
        self, offset_u: np.ndarray, matrix_u: np.ndarray, success: bool, message: str, diag: dict
    ) -> Calibration:
        diag = {
            "samples_seen": self.n_seen,
            "samples_used": self.n_used,
            "reference_centre": self.centre.tolist(),
            "reference_scale": self.scale,
            **diag,
        }
        return Calibration(
            hard_iron_offset=self.centre + self.scale * offset_u,
            soft_iron_matrix=matrix_u * (self.field_strength / self.scale),
            field_strength=self.field_strength,
            unit=self.unit,
            frame="spd",
            method=self.method,
            n_samples=self.n_used,
            success=success,
            message=message,
            diagnostics=diag,
        )

    # subclasses implement these
    def _try_start(self, buffer: np.ndarray, forced: bool) -> bool:  # pragma: no cover
        raise NotImplementedError

    def _step(self, u: np.ndarray) -> None:  # pragma: no cover
        raise NotImplementedError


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
        warmup: int = 50,
        centre: object = None,
        scale: float | None = None,
        unit: str | None = None,
    ) -> None:
        super().__init__(field_strength, warmup, centre, scale, unit)
        self.noise = check_nonnegative("noise", noise)
        if self.noise == 0:
            raise InputError("option `noise` must be positive, got 0")
        self.process_noise = check_nonnegative("process_noise", process_noise)
        self.state = np.zeros(9)
        self.covariance = P0_SCALE * np.eye(9)
        self.passes = 1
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

    def update(self, samples: object) -> EKFCalibrator:
        r"""Process one sample (shape (3,)) or a block (shape (n, 3)) of raw samples.

        Returns the calibrator itself.

        Raises
        ------
        InputError
            Wrong shape or non-finite values.
        """
        super().update(samples)
        return self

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
        for k, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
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
            ``samples_used``, ``samples_skipped``, ``passes``, ``iterations``,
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
            "iterations": self.passes,
            "start": self.start,
            "start_condition": self.start_condition,
            "steps_shrunk": int(self.shrunk),
        }
        if not ok:
            offset_u = np.where(np.isfinite(offset_u), offset_u, 0.0)
        return self._calibration(offset_u, matrix_u, ok, message, diag)


class RLSCalibrator(_Streaming):
    r"""Recursive least-squares form of Method A (docs/theory.md §10.4).

    Parameters
    ----------
    field_strength : float
        Target ``|m|`` of the result (1.0 = normalised, or a physical value).
    forgetting : float
        λ in (0, 1], applied per accepted sample (default 1: batch-equivalent).
        ``1 − 1/N_eff`` keeps roughly the last ``N_eff`` samples.
    gating : bool
        Direction-binned gating against dwell bias (default ``False``).
    warmup : int
        Samples that fix the pre-conditioning and the exact start (default 50, ≥ 9).
    centre, scale : array_like (3,) and float, optional
        Fix the pre-conditioning ``u = (y − centre)/scale`` (raw units) instead of the
        mean and RMS radius of the first samples.
    unit : str, optional
        Unit label stored in the solution.

    Attributes
    ----------
    coefficients : ndarray, shape (9,)
        Quadric coefficients ``θ`` in pre-conditioned units.
    covariance : ndarray, shape (9, 9)
        ``P = (ΦᵀΛΦ)⁻¹`` (unscaled: multiply by the residual variance for a covariance).

    Raises
    ------
    InputError
        Non-positive ``field_strength``, ``forgetting`` outside (0, 1], ``warmup`` < 9,
        a half-given or invalid reference.
    """

    method = "rls"

    def __init__(
        self,
        field_strength: float = 1.0,
        *,
        forgetting: float = 1.0,
        gating: bool = False,
        warmup: int = 50,
        centre: object = None,
        scale: float | None = None,
        unit: str | None = None,
    ) -> None:
        super().__init__(field_strength, warmup, centre, scale, unit)
        self.forgetting = check_forgetting(forgetting)
        if not isinstance(gating, (bool, np.bool_)):
            raise InputError(f"option `gating` expects true or false, got {gating!r}")
        self.gating = bool(gating)
        self.coefficients = np.zeros(9)
        self.covariance = np.full((9, 9), np.nan)
        self.start_condition = math.nan
        self._bins = np.full(GATE_GRID.n_cells, -1, dtype=np.int64)
        self._reopen = math.inf if self.forgetting == 1.0 else 1.0 / (1.0 - self.forgetting)
        self._since_sym = 0
        self._now = 0

    # ------------------------------------------------------------ helpers
    def _accept(self, b: int) -> bool:
        """Gate: is direction cell ``b`` (of :data:`GATE_GRID`, −1: none) open? (Marks it.)"""
        if b < 0:
            return False
        last = self._bins[b]
        if last >= 0 and self._now - last < self._reopen:
            return False
        self._bins[b] = self._now
        return True

    @staticmethod
    def _batch(rows: np.ndarray, forgetting: float) -> tuple[np.ndarray, np.ndarray, float]:
        n = len(rows)
        w = np.sqrt(forgetting ** np.arange(n - 1, -1, -1, dtype=float))
        r = design_r_factor(rows * w[:, None], np.asarray)
        r11, rhs = r[:9, :9], r[:9, 9]
        cond = triangular_condition(r11)
        if not math.isfinite(cond) or cond > 1e15:
            return np.zeros(9), np.full((9, 9), np.nan), cond
        theta = np.linalg.solve(r11, rhs)
        r_inv = np.linalg.inv(r11)
        return theta, r_inv @ r_inv.T, cond

    # ------------------------------------------------------------ life cycle
    def _try_start(self, buffer: np.ndarray, forced: bool) -> bool:
        if self._given_centre is not None:
            centre, scale = self._given_centre, self._given_scale
        else:
            centre, scale = precondition(buffer)  # as quadric's (docs/theory.md §2.2)
            if not scale > 0:
                if not forced:
                    return False
                scale = 1.0
        u = (buffer - centre) / scale
        rows = quadric_rows(u)
        theta, cov, cond = self._batch(rows, self.forgetting)
        if not cond < RLS_START_CONDITION:
            if not forced:
                return False
            self._warn_forced(
                f"do not determine the nine quadric coefficients (condition number {cond:.3g})"
            )
        self.centre, self.scale = np.asarray(centre, dtype=float), float(scale)
        self.start_condition = cond
        used = np.arange(len(u))
        if self.gating:
            keep = []
            # directions from the fixed reference centre (u = 0)
            for k, cell in enumerate(GATE_GRID.cell_index(u)):
                self._now = k
                if self._accept(int(cell)):
                    keep.append(k)
            keep = np.asarray(keep, dtype=np.int64)
            if len(keep) >= 9:
                g_theta, g_cov, g_cond = self._batch(rows[keep], self.forgetting)
                if g_cond < RLS_START_CONDITION:
                    theta, cov, used = g_theta, g_cov, keep
                    self.start_condition = g_cond
        if not np.all(np.isfinite(cov)):
            cov = 1e6 * np.eye(9)  # §4.7 rule 5 prior when the start is singular
        self.coefficients, self.covariance = theta, cov
        self.n_used = len(used)
        return True

    def _steps(self, u: np.ndarray) -> None:
        cells = GATE_GRID.cell_index(u) if self.gating else np.full(len(u), -1)
        for phi, cell in zip(quadric_rows(u)[:, :9], cells.tolist(), strict=True):
            self._step(phi, cell)
            self.n_seen += 1

    def _step(self, phi: np.ndarray, cell: int = -1) -> None:
        """One update with the design row ``φ`` (9,) of a normalised sample."""
        self._now = self.n_seen
        if self.gating and not self._accept(cell):
            return
        self.coefficients, self.covariance = rls_update(
            self.coefficients, self.covariance, phi, self.forgetting
        )
        self.n_used += 1
        self._since_sym += 1
        if self._since_sym >= RESYMMETRISE:
            self.covariance = 0.5 * (self.covariance + self.covariance.T)
            self._since_sym = 0

    def solution(self) -> Calibration:
        r"""The current calibration.

        Returns
        -------
        Calibration
            Frame ``"spd"``, method ``"rls"``; ``success`` is false when the quadric is
            not an ellipsoid (message says what it is). ``residual_rms`` is NaN (the
            samples are not kept). ``diagnostics``: ``lambda_over_q``,
            ``samples_seen``, ``samples_used``, ``bins_filled`` (gating),
            ``condition_number`` (of the start), ``iterations`` = 0.

        Raises
        ------
        DegenerateDataError
            Fewer than 9 samples so far.
        """
        self.finish_warmup()
        a_q, s = quadric_parts(self.coefficients)
        offset_u, matrix_u, ratios, message = quadric_to_ellipsoid(a_q, s, 1.0)
        diag: dict = {
            "lambda_over_q": ratios.tolist(),
            "condition_number": self.start_condition,
            "iterations": 0,
        }
        if self.gating:
            diag["bins_filled"] = int(np.count_nonzero(self._bins >= 0))
        if not np.all(np.isfinite(offset_u)):
            offset_u = np.zeros(3)
        return self._calibration(offset_u, matrix_u, not message, message, diag)


# ---------------------------------------------------------------------- progress
_REPORTER: ContextVar[tuple[Callable[[Progress], None], int | None] | None] = ContextVar(
    "magfit_online_reporter", default=None
)


@contextmanager
def reporting(callback: Callable[[Progress], None], every: int | None = None) -> Iterator[None]:
    r"""Within this block the batch methods ``ekf`` and ``rls`` call ``callback(progress)``.

    Parameters
    ----------
    callback : callable
        Receives a :class:`Progress` every ``every`` samples.
    every : int, optional
        Block length in samples (default: a twentieth of the data, at least 1).

    Examples
    --------
    >>> import numpy as np, magfit
    >>> from magfit.methods.online.streaming import reporting
    >>> rng = np.random.default_rng(0)
    >>> raw = rng.normal(size=(400, 3)); raw /= np.linalg.norm(raw, axis=1, keepdims=True)
    >>> seen = []
    >>> with reporting(lambda p: seen.append(p.n_seen), every=100):
    ...     cal = magfit.fit(raw + 5.0, "ekf")
    >>> seen
    [100, 200, 300, 400]
    """
    if every is not None:
        check_count("every", every)
    token = _REPORTER.set((callback, every))
    try:
        yield
    finally:
        _REPORTER.reset(token)


def track(
    calibrator: EKFCalibrator | RLSCalibrator,
    mag: object,
    every: int = 100,
    *,
    passes: int = 1,
) -> Iterator[Progress]:
    r"""Feed ``mag`` to ``calibrator`` in blocks of ``every`` samples; yield after each.

    Parameters
    ----------
    calibrator : EKFCalibrator or RLSCalibrator
    mag : array_like, shape (N, 3)
        Raw samples in time order.
    every : int
        Block length (default 100).
    passes : int
        Passes over ``mag`` (EKF only; each further pass restarts the covariance).

    Yields
    ------
    Progress
        After every block once the warm-up is over.

    Raises
    ------
    InputError
        Bad ``mag``, ``every`` < 1, ``passes`` < 1, or ``passes`` > 1 for RLS.
    """
    arr = _as_samples(mag)
    every = check_count("every", every)
    passes = check_count("passes", passes)
    if passes > 1 and not hasattr(calibrator, "restart_covariance"):
        raise InputError(f"`passes` > 1 needs an EKF calibrator, got {type(calibrator).__name__}")
    total = passes * len(arr)
    done = 0
    for index in range(passes):
        skip = calibrator.restart_covariance() if index else 0
        done += skip
        for start in range(skip, len(arr), every):
            block = arr[start : start + every]
            calibrator.update(block)
            done += len(block)
            if start + every >= len(arr) and not calibrator.ready:
                calibrator.finish_warmup()
            if not calibrator.ready:
                continue
            cal = calibrator.solution()
            rms = math.nan
            if cal.success:
                res = cal.residuals(block)
                rms = float(np.sqrt(np.mean(res * res)))
            yield Progress(
                method=calibrator.method,
                n_seen=done,
                n_total=total,
                pass_index=index,
                hard_iron_offset=cal.hard_iron_offset,
                residual_rms=rms,
                unit=calibrator.unit,
            )


def run_batch(
    calibrator: EKFCalibrator | RLSCalibrator, mag: np.ndarray, *, passes: int = 1, label: str = ""
) -> None:
    r"""Feed all of ``mag`` (``passes`` times); report to the :func:`reporting` callback.

    Used by the batch methods ``ekf`` and ``rls``. Without a callback installed the data
    go through in one block per pass.
    """
    reporter = _REPORTER.get()
    if reporter is None:
        for index in range(passes):
            skip = calibrator.restart_covariance() if index else 0
            calibrator.update(mag[skip:])
            calibrator.finish_warmup()
        return
    callback, every = reporter
    every = every if every is not None else max(1, len(mag) // 20)
    for progress in track(calibrator, mag, every, passes=passes):
        callback(progress)
