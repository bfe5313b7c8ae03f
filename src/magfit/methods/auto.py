r"""``auto``: choose the model by its out-of-sample evidence, and say why (§11, §2.4, §4.6).

Model choice [proposed] (docs/model-choice.md)
    1. **Candidates.** ``identity`` ("no change": the raw data as they are, for data that
       are already calibrated), ``sphere`` (4), ``nxp7`` (diagonal, 7), ``ellipsoid``
       (``quadric``, or ``li-griffiths`` when the quadric is not an ellipsoid; 9) and
       ``robust-quadric`` (9; on a training fold whose robust quadric is not an ellipsoid,
       its ``constraint="ellipsoid"`` form, when the robust quadric of all the samples is
       one). On near-planar data (planarity index ``κ_p`` below
       :data:`~magfit.methods.problem.PLANAR_WARN`) also the **2-D ellipse** in the plane of
       the data (:func:`plane_ellipse_fit`) and, with an accelerometer, the **tilt-aided
       fit** (:func:`tilt_aided_fit`, below); exactly planar data get only these two.
    2. **Score.** :func:`magfit.methods.selection.select_model`: blocked (contiguous in
       time) 5-fold cross-validation of the magnitude residual, plus the dip residual when
       accelerometer data exist. The tie set holds the candidates whose paired fold
       difference to the best is within one standard error (not significantly worse).
       Among its nested magnitude models (identity to robust-quadric) the lowest BIC is
       chosen; the 2-D and tilt-aided fits, whose in-sample fit is not comparable, only
       when no nested model ties with them. Every candidate's score, paired difference
       and standard error is in
       ``diagnostics["auto"]["candidates"]``, the tie set in ``["tied"]`` and the rule in
       ``["tie_rule"]``. No coverage threshold decides the model.
    3. **No model.** ``success=False`` with the reason when no candidate can be fitted,
       when the samples lie on a quadric that is not an ellipsoid (a hyperboloid predicts
       the held-out blocks better, down to its own noise), on a line, or when the sensor
       was not rotated (direction spread within :data:`NOT_ROTATED_SCALES` noise scales).
    4. **Robust step, after the choice.** The threshold is :data:`OUTLIER_SCALES` robust
       scales (``1.4826·MAD``) of the *chosen* model's out-of-sample residual; when more
       than :data:`OUTLIER_SHARE` of its in-sample residuals exceed it, the chosen model is
       refitted without them (kept only if the bulk fits at least as well). A too-simple
       model's misfit is in that scale, so it is not thrown away as outliers.
    5. **Alignment.** With inertial data the result is rotated into the accelerometer/gyro
       frame when the guard of :func:`~magfit.attitude.align.align_calibration` accepts the
       rotation; the held-out dip error with and without it (§11.3 test 1, rotation fitted
       on the training blocks) is reported in ``diagnostics["auto"]["dip_cv"]``.
Tilt-aided fit
    Residuals ``r_v = d_kᵀ m_k − F sin I`` and ``r_h = |m_k − (d_kᵀ m_k) d_k| − F cos I``
    (the vertical and horizontal parts of the Earth field, §4.6.1 extended to the full
    vector), unknowns ``o`` (3), symmetric ``S`` (6) and a rotation ``ω`` (3),
    ``W = exp([ω]×) S``, solved by ``scipy.optimize.least_squares`` (LM) from the 2-D fit.
    As an ``auto`` candidate it is robust: ``soft_l1`` loss with the soft margin at
    ``HUBER_SCALES`` noise scales, then one refit without the rows beyond
    :data:`OUTLIER_SCALES` robust scales of either residual (a disturbance burst pulled the
    least-squares fit by tens of degrees on near-planar data, docs/model-choice.md). A
    solution with ``det W < 0`` (a mirror image) is solved again from its reflection.
    The tilt variation of near-planar motion, measured by the accelerometer, determines the
    out-of-plane terms. Without a given inclination ``auto`` takes it from the full
    ellipsoid's median dip (:data:`TILT_INCLINATION_FROM_FULL`). Frame ``"aligned"``.
2-D ellipse
    In-plane offset and shape; along the normal the offset is the data mean and the scale
    the mean in-plane scale (not determined — said in ``message``).
Diagnostics
    ``diagnostics["auto"]``: ``candidates``, ``tied``, ``tie_rule``, ``choice`` (model, robust,
    aligned), ``reasons`` (one line per decision) and the numbers they were based on;
    near-planar results also carry the predicted random-attitude heading error of the
    unconstrained 9-parameter fit.
Minimum data
    9 samples.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from magfit.analysis.diagnostics import predicted_error
from magfit.analysis.uncertainty import tilt_aided_residuals
from magfit.attitude.align import down_vectors
from magfit.attitude.static import static_mask
from magfit.core.calibration import Calibration
from magfit.core.errors import MagfitWarning
from magfit.core.linear import precondition
from magfit.core.numeric import UPPER_PAIRS, robust_sigma, symmetric_matrix, symmetric_values
from magfit.methods.lsq import solve
from magfit.methods.options import Option
from magfit.methods.problem import PLANAR_EXACT, PLANAR_WARN, FitProblem, planarity_index
from magfit.methods.registry import call, check_options, register, resolve
from magfit.methods.selection import (
    DEFAULT_FOLDS,
    HUBER_SCALES,
    Candidate,
    blocked_folds,
    select_model,
)

__all__ = ["fit_auto", "identity_calibration", "plane_ellipse_fit", "tilt_aided_fit"]

OUTLIER_SCALES = 4.0
OUTLIER_SHARE = 0.005
#: A recording whose calibrated directions spread less than this many relative noise scales
#: (the smaller of the sample-to-sample noise over the radius and the chosen model's
#: residual scale) was not rotated: noise alone spreads them by about one scale.
NOT_ROTATED_SCALES = 10.0
#: Without a given inclination the tilt-aided candidate takes it from the full ellipsoid's
#: median dip (the jointly estimated one is unreliable on near-planar data).
TILT_INCLINATION_FROM_FULL = True


def _sub(problem: FitProblem, rows: np.ndarray | None) -> FitProblem:
    if rows is None:
        return problem
    return FitProblem(
        mag=problem.mag[rows],
        field_strength=problem.field_strength,
        unit=problem.unit,
        acc=None if problem.acc is None else problem.acc[rows],
        gyr=None if problem.gyr is None else problem.gyr[rows],
        t=None if problem.t is None else problem.t[rows],
        inclination=problem.inclination,
    )


def _run(
    problem: FitProblem, key: str, rows: np.ndarray | None = None, **options: Any
) -> Calibration:
    spec, preset = resolve(key)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MagfitWarning)
        return call(spec, _sub(problem, rows), check_options(spec, {**preset, **options}))


def identity_calibration(mag: np.ndarray, field_strength: float = 1.0) -> Calibration:
    r""" "No change": the raw samples as they are, scaled to ``field_strength``.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw samples (already calibrated, e.g. by the sensor's factory calibration).
    field_strength : float
        Target magnitude; the single parameter is the scale ``F / median |y|``.

    Returns
    -------
    Calibration
        Zero offset, ``W = (F / median|y|) I``, frame ``"spd"``.
    """
    med = float(np.median(np.linalg.norm(mag, axis=1)))
    ok = med > 0 and math.isfinite(med)
    return Calibration(
        hard_iron_offset=np.zeros(3),
        soft_iron_matrix=np.eye(3) * (field_strength / med if ok else 1.0),
        field_strength=field_strength,
        frame="spd",
        success=ok,
        message="no change: the raw data scaled to the field strength" if ok else "zero data",
    )


def _ellipsoid(problem: FitProblem, rows: np.ndarray | None) -> Calibration:
    cal = _run(problem, "quadric", rows)
    if not cal.success:
        cal = _run(problem, "li-griffiths", rows)
    return cal


def _robust_ellipsoid(problem: FitProblem) -> Callable[[np.ndarray], Calibration]:
    """The ``robust-quadric`` candidate's fit of some rows.

    On a training fold whose robust quadric is no ellipsoid (a cap that the left-out block
    tips over to a hyperboloid) its reweighted Li–Griffiths form stands in, as
    ``li-griffiths`` does for the ``ellipsoid`` candidate — but only when the robust
    quadric of all the samples is an ellipsoid: the data must determine the model, not
    the constraint.
    """
    whole: dict = {}

    def fit_rows(rows: np.ndarray) -> Calibration:
        cal = _run(problem, "robust-quadric", rows)
        if len(rows) == len(problem.mag):
            whole["ok"] = cal.success
            return cal
        if cal.success:
            return cal
        if "ok" not in whole:
            whole["ok"] = _run(problem, "robust-quadric").success
        if whole["ok"]:
            cal = _run(problem, "robust-quadric", rows, constraint="ellipsoid")
        return cal

    return fit_rows


def _candidates(problem: FitProblem) -> list[Candidate]:
    """The full-model candidates, fewest parameters first (module docstring)."""
    f = problem.field_strength
    mag = problem.mag
    return [
        Candidate("identity", lambda r: identity_calibration(mag[r], f), 1),
        Candidate("sphere", lambda r: _run(problem, "sphere", r), 4),
        Candidate("nxp7", lambda r: _run(problem, "nxp7", r), 7),
        Candidate("ellipsoid", lambda r: _ellipsoid(problem, r), 9),
        Candidate("robust-quadric", _robust_ellipsoid(problem), 9),
    ]


def _planar_candidates(problem: FitProblem) -> list[Candidate]:
    """2-D ellipse, and the tilt-aided fit when there is an accelerometer."""
    mag, f = problem.mag, problem.field_strength
    # not nested in the magnitude family: terms set (2-D) or other rows and data (tilt)
    out = [Candidate("plane-ellipse", lambda r: plane_ellipse_fit(mag[r], f), 7, nested=False)]
    if problem.acc is not None:

        def tilt(rows: np.ndarray) -> Calibration:
            sub = _sub(problem, rows)
            plane = plane_ellipse_fit(sub.mag, f)
            if not plane.success:
                return plane
            keep = static_mask(sub.acc, sub.gyr, sub.t)
            if keep.sum() < 30:
                keep = np.ones(len(sub.mag), bool)
            inc = problem.inclination
            if inc is None and TILT_INCLINATION_FROM_FULL:
                # the jointly estimated inclination is unreliable on near-planar data
                # (docs/model-choice.md): take it from the full ellipsoid's dip instead
                full = _ellipsoid(problem, rows)
                if full.success:
                    m = full.apply(sub.mag[keep])
                    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
                    dip = np.einsum("ij,ij->i", down_vectors(sub.acc[keep]), m)
                    inc = math.asin(min(max(float(np.median(dip)), -1.0), 1.0))
            # a disturbance burst pulls a least-squares fit: a robust loss with the soft
            # margin at HUBER_SCALES noise scales (sample-to-sample noise of the field and
            # of the down vector), then a refit without the rows beyond OUTLIER_SCALES
            # robust scales of its vertical or horizontal residual
            margin = HUBER_SCALES * _tilt_noise(sub.mag[keep], sub.acc[keep])
            cal = tilt_aided_fit(
                sub.mag[keep], sub.acc[keep], f, inc, initial=plane, f_scale=margin
            )
            if not cal.success:
                return cal
            outliers = _tilt_outliers(cal, sub.mag[keep], sub.acc[keep], inc)
            if OUTLIER_SHARE < outliers.mean() < 0.5:
                rows_in = np.flatnonzero(keep)[~outliers]
                refit = tilt_aided_fit(
                    sub.mag[rows_in], sub.acc[rows_in], f, inc, initial=cal, f_scale=margin
                )
                if refit.success:
                    refit.diagnostics["n_outliers"] = int(outliers.sum())
                    return refit
            return cal

        out.append(Candidate("tilt-aided", tilt, 12 + (problem.inclination is None), nested=False))
    return out


def _tilt_outliers(
    cal: Calibration, mag: np.ndarray, acc: np.ndarray, inclination: float | None
) -> np.ndarray:
    """Rows beyond :data:`OUTLIER_SCALES` robust scales (1.4826·MAD) of the tilt-aided
    fit's vertical or horizontal residual
    (:func:`~magfit.analysis.uncertainty.tilt_aided_residuals`), shape (N,) bool."""
    kappa = None if inclination is None else math.sin(inclination)
    out = np.zeros(len(mag), bool)
    for r in tilt_aided_residuals(cal, mag, down_vectors(acc), kappa)[:2]:
        scale = robust_sigma(r)
        if scale > 0:
            out |= np.abs(r - np.median(r)) > OUTLIER_SCALES * scale
    return out


def _tilt_noise(mag: np.ndarray, acc: np.ndarray) -> float:
    """Noise scale of the tilt-aided residuals (relative to F): the larger of the field's
    and the down vector's sample-to-sample noise (:func:`_difference_noise`), at least 1e-4."""
    radius = float(np.median(np.linalg.norm(mag - np.median(mag, axis=0), axis=1)))
    field = _difference_noise(mag) / max(radius, 1e-300)
    return max(field, _difference_noise(down_vectors(acc)), 1e-4)


def _difference_noise(mag: np.ndarray) -> float:
    """Per-axis noise σ from successive differences (robust: 1.4826·MAD/√2), raw units."""
    if len(mag) < 3:
        return 0.0
    d = np.diff(mag, axis=0)
    return float(np.mean(1.4826 * np.median(np.abs(d - np.median(d, axis=0)), axis=0))) / math.sqrt(
        2
    )


def _direction_spread(cal: Calibration, mag: np.ndarray) -> float:
    """RMS angle (rad, small-angle) of the calibrated directions about their mean."""
    m = cal.apply(mag)
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
    return float(np.sqrt(np.mean(np.sum((m - m.mean(axis=0)) ** 2, axis=1))))


def _dip_error(cal: Calibration, mag: np.ndarray, down: np.ndarray, sin_i: float) -> float:
    m = cal.apply(mag)
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
    return float(np.mean((np.einsum("ij,ij->i", down, m) - sin_i) ** 2))


def _aligned_helps(
    problem: FitProblem, fit_rows, rows: np.ndarray, source: str, k: int
) -> tuple[bool, float, float]:
    r"""§11.3 test 1: is the held-out dip error lower with the rotation than without it?

    Returns ``(helps, error_without, error_with)`` (mean squared dip error over the
    held-out blocks; the rotation is fitted on the training blocks only).
    """
    down = down_vectors(problem.acc[rows])
    mag = problem.mag[rows]
    without, with_ = [], []
    every = np.arange(len(rows))
    for test in blocked_folds(len(rows), k):
        train = np.setdiff1d(every, test, assume_unique=True)
        cal = fit_rows(rows[train])
        if not cal.success:
            return False, math.nan, math.nan
        sub = _sub(problem, rows[train])
        al = sub.align_calibration(cal, source=source)
        for c, out in ((cal, without), (al, with_)):
            m = c.apply(sub.mag)
            m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
            sin_i = (
                math.sin(problem.inclination)
                if problem.inclination is not None
                else float(np.median(np.einsum("ij,ij->i", down[train], m)))
            )
            out.append(_dip_error(c, mag[test], down[test], sin_i))
    e0, e1 = float(np.mean(without)), float(np.mean(with_))
    return e1 < e0, e0, e1


def _choose_full(
    problem: FitProblem,
    robust: bool,
    align: bool,
    source: str,
    reasons: list,
    info: dict,
    choice: dict,
    extra: Sequence[Candidate] = (),
    only_extra: bool = False,
) -> Calibration:
    """Cross-validated model choice, robust step, alignment (module docstring)."""
    mag = problem.mag
    cands = _candidates(problem)
    if not robust:
        cands[-1].skip_reason = "robust=false"
    if only_extra:
        for c in cands:
            c.skip_reason = "exactly planar samples: not determined"
    cands = [*cands, *extra]
    sel = select_model(
        mag,
        cands,
        acc=problem.acc,
        inclination=problem.inclination,
        check_conic=not extra,
    )
    info["candidates"] = [s.to_dict() for s in sel.scores]
    info["tied"] = sel.tied
    info["tie_rule"] = sel.rule
    info["noise_scale_relative"] = sel.noise_scale
    info["conic"] = sel.conic
    reasons.append(sel.reason)
    if sel.chosen is not None:
        c0 = sel.chosen.calibration
        spread = _direction_spread(c0, mag)
        # noise: the smaller of the sample-to-sample scatter (large on i.i.d. attitudes)
        # and the chosen model's residual scale (large when the model misfits)
        res = c0.residuals(mag) / c0.field_strength
        noise = min(
            _difference_noise(mag)
            / max(float(np.median(np.linalg.norm(mag - c0.hard_iron_offset, axis=1))), 1e-300),
            robust_sigma(res),
        )
        info["direction_spread"] = spread
        if spread < NOT_ROTATED_SCALES * noise:
            sel.chosen = None
            reasons.append(
                f"the sensor was not rotated: the direction spread {spread:.3g} rad is within "
                f"{NOT_ROTATED_SCALES:g}x the relative noise {noise:.3g}"
            )
    if sel.chosen is None:
        cal = Calibration(
            hard_iron_offset=np.zeros(3),
            soft_iron_matrix=np.eye(3),
            field_strength=problem.field_strength,
            frame="spd",
            success=False,
            message="no model is determined by the data",
        )
        choice["model"] = "none"
        return cal
    chosen = sel.chosen
    cand = next(c for c in cands if c.name == chosen.name)
    cal = chosen.calibration
    key = chosen.name
    if key == "ellipsoid":
        key = cal.method or "quadric"
        if key != "quadric":
            reasons.append("the quadric is not an ellipsoid: li-griffiths instead")
    choice["model"] = key
    if key == "robust-quadric":
        choice["robust"] = True
    rows = np.arange(len(mag))
    # robust step: scale from the chosen model's own out-of-sample residual
    if robust and key not in ("robust-quadric", "identity") and chosen.oos_residual is not None:
        # scale from the out-of-sample residual (it contains the model's own error, so a
        # misfit or an extrapolation error is not mistaken for outliers); the samples
        # judged are the in-sample residuals of the chosen fit
        r = chosen.oos_residual
        scale = robust_sigma(r)
        r_in = cal.residuals(mag) / cal.field_strength
        med = float(np.median(r_in))
        out = (
            np.abs(r_in - med) > OUTLIER_SCALES * scale if scale > 0 else np.zeros(len(r_in), bool)
        )
        share = float(out.mean())
        info["outlier_share"] = share
        if OUTLIER_SHARE < share < 0.5:
            try:
                refit = cand.fit(np.flatnonzero(~out))
            except (ValueError, np.linalg.LinAlgError):
                refit = None
            before = float(np.median(np.abs(cal.residuals(mag))))
            if (
                refit is not None
                and refit.success
                and float(np.median(np.abs(refit.residuals(mag)))) <= before
            ):
                choice["robust"] = True
                reasons.append(
                    f"{100 * share:.1f} % of the residuals of {key} beyond {OUTLIER_SCALES:g} "
                    "robust scales of its out-of-sample residual: refit without them"
                )
                cal = refit
                rows = np.flatnonzero(~out)
                info["n_inliers"] = len(rows)
            else:
                reasons.append(
                    f"{100 * share:.1f} % of the residuals beyond {OUTLIER_SCALES:g} scales, "
                    "but the refit does not fit the bulk better: kept"
                )
    if key == "tilt-aided":
        choice["aligned"] = True
        if not align:
            cal = cal.as_frame("spd")
            choice["aligned"] = False
            reasons.append("align=false: the tilt-aided result is given in the spd frame")
        return cal
    if key == "plane-ellipse":
        reasons.append("2-D ellipse in the plane: out-of-plane terms not determined by these data")
        return cal
    # samples the robust step left out are excluded, not cut: the gyro form integrates the
    # rates over every sample, and a subset of the rows would integrate across its gaps
    left_out = None
    if len(rows) < len(mag):
        left_out = np.ones(len(mag), bool)
        left_out[rows] = False
    if align and problem.acc is not None and key != "identity":
        aligned = problem.align_calibration(cal, source=source, exclude=left_out)
        al = aligned.diagnostics.get("alignment", {})
        if aligned.frame == "aligned":
            _, e0, e1 = _aligned_helps(problem, cand.fit, rows, source, DEFAULT_FOLDS)
            info["dip_cv"] = {"without": e0, "with": e1}
            # the guard of align_calibration decides (F test against R = I, inclination
            # consistency, jackknife); the held-out dip error is reported, not used: with
            # hand accelerations the measured down vector is too noisy for it to decide
            # (docs/model-choice.md)
            choice["aligned"] = True
            reasons.append(
                f"rotation to the {al.get('source')} frame accepted by the alignment guard "
                f"(std {max(al.get('rotation_std_deg', [0])):.3f} deg; held-out dip error "
                f"{e0:.3g} -> {e1:.3g}): aligned"
            )
            cal = aligned
        else:
            reasons.append(f"alignment not applied: {al.get('reason', '')}")
            cal.diagnostics["alignment"] = al
    elif align and problem.acc is None and problem.gyr is not None and key != "identity":
        aligned = problem.align_calibration(cal, source, exclude=left_out)
        if aligned.frame == "aligned":
            choice["aligned"] = True
            cal = aligned
    return cal


def plane_ellipse_fit(mag: np.ndarray, field_strength: float = 1.0) -> Calibration:
    r"""2-D ellipse in the best-fit plane of near-planar samples (§2.4 fallback).

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
    field_strength : float
        Target magnitude of the in-plane calibrated field.

    Returns
    -------
    Calibration
        Frame ``"spd"``. The in-plane centre is that of the ellipse, i.e. the offset plus
        the image of the (constant) field component along the rotation axis — right for
        headings at the calibration's tilt, wrong for other tilts. Along the plane normal
        the offset is the data mean and the scale the mean in-plane scale: neither is
        determined by such data.
    """
    mu = mag.mean(axis=0)
    vals, vecs = np.linalg.eigh(np.cov((mag - mu).T))
    basis = vecs[:, ::-1]  # columns: e1, e2 (in plane), n (normal)
    if not vals[1] > PLANAR_WARN**2 * vals[2]:
        return Calibration(
            hard_iron_offset=mu,
            soft_iron_matrix=np.eye(3),
            field_strength=field_strength,
            frame="spd",
            success=False,
            message=(
                f"the samples lie on a line (in-plane spread ratio "
                f"{math.sqrt(max(vals[1], 0.0) / vals[2]) if vals[2] > 0 else 0.0:.3g} "
                f"< {PLANAR_WARN}): no model is determined"
            ),
            diagnostics={"line": True},
        )
    p = (mag - mu) @ basis[:, :2]
    s = float(np.sqrt(np.mean(np.sum(p * p, axis=1))))
    q = p / s
    x, y = q.T
    a = np.column_stack([x * x, x * y, y * y, x, y])
    coef = np.linalg.lstsq(a, np.ones(len(q)), rcond=None)[0]
    aa, bb, cc, dd, ee = coef
    m2 = np.array([[aa, bb / 2], [bb / 2, cc]])
    centre = np.linalg.solve(2 * m2, -np.array([dd, ee]))
    k = 1.0 + centre @ m2 @ centre
    shape = m2 / k
    w, v = np.linalg.eigh(shape)
    ok = bool(np.all(w > 0))
    w = np.abs(w)
    s2 = (v * np.sqrt(w)) @ v.T / s  # maps in-plane raw to unit circle
    w3 = np.zeros((3, 3))
    w3[:2, :2] = s2
    w3[2, 2] = float(np.mean(np.sqrt(w))) / s
    offset_local = np.r_[centre * s, 0.0]
    matrix = basis @ w3 @ basis.T * field_strength
    return Calibration(
        hard_iron_offset=mu + basis @ offset_local,
        soft_iron_matrix=0.5 * (matrix + matrix.T),
        field_strength=field_strength,
        frame="spd",
        success=ok,
        message=(
            "2-D ellipse fit: the offset along the plane normal and the scale along it are "
            "not determined by planar data (set from the data mean and the in-plane scale); "
            "headings at other tilts than the calibration's are not determined"
            if ok
            else "2-D ellipse fit gave a hyperbola"
        ),
        diagnostics={"plane_normal": basis[:, 2].tolist()},
    )


def tilt_aided_fit(
    mag: np.ndarray,
    acc: np.ndarray,
    field_strength: float = 1.0,
    inclination: float | None = None,
    initial: Calibration | None = None,
    gravity_sign: float = 1.0,
    f_scale: float | None = None,
) -> Calibration:
    r"""Calibration from the vertical and horizontal Earth-field parts (module docstring).

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw samples (quasi-static rows are best; dynamic accelerations bias the fit).
    acc : ndarray, shape (N, 3)
        Specific force on the same rows.
    field_strength : float
        ``F`` (the calibration's target magnitude).
    inclination : float, optional
        ``I`` in radians; estimated jointly (``κ = sin I`` as a free parameter) if ``None``.
    initial : Calibration, optional
        Starting point (default :func:`plane_ellipse_fit`).
    gravity_sign : float
        ``-1`` for gravity-reporting accelerometers.
    f_scale : float, optional
        Soft margin (relative to F) of a robust ``soft_l1`` loss (trust-region solver):
        residuals beyond it count about linearly, so that a disturbance burst does not
        pull the fit. Default: plain least squares (Levenberg–Marquardt).

    Returns
    -------
    Calibration
        Frame ``"aligned"`` (rotation to the accelerometer frame fitted).
        ``diagnostics``: ``kappa``, ``inclination_deg``, ``inclination_estimated``,
        ``restarted_from_reflection`` (the first solution had ``det W < 0``, a mirror image
        across a vertical plane that near-planar data hardly see, and the fit was solved
        again from its reflection, ``|λ|`` for the eigenvalues of ``S``) and the solver keys
        of :meth:`magfit.methods.lsq.LsqResult.diagnostics` (``cost`` with the field
        normalised to 1; ``njev`` and ``iterations`` are ``None``: MINPACK's
        finite-difference LM does not count its Jacobians).
    """
    from scipy.spatial.transform import Rotation

    d = down_vectors(acc, gravity_sign)
    f = float(field_strength)
    init = initial if initial is not None else plane_ellipse_fit(mag, f)
    w0 = init.soft_iron_matrix / f
    s0 = 0.5 * (w0 + w0.T)
    # rotation parameters along two horizontal axes and the mean vertical (body frame)
    dbar = d.mean(axis=0)
    dbar /= np.linalg.norm(dbar)
    h1 = np.cross(dbar, [1.0, 0.0, 0.0] if abs(dbar[0]) < 0.9 else [0.0, 1.0, 0.0])
    h1 /= np.linalg.norm(h1)
    h2 = np.cross(dbar, h1)
    mu, scale = precondition(mag)
    u = (mag - mu) / scale
    o0 = (init.hard_iron_offset - mu) / scale
    s0u = s0 * scale
    # choose the initial offset along the dominant field direction so that mean(d·m) = sin I
    kappa0 = math.sin(inclination) if inclination is not None else None
    m0 = (u - o0) @ s0u.T
    vert = float(np.mean(np.einsum("ij,ij->i", d, m0)))
    if kappa0 is not None:
        g = d.mean(axis=0) @ s0u
        if g @ g > 0:
            o0 = o0 - (kappa0 - vert) * g / (g @ g)
    else:
        kappa0 = vert
    free_kappa = inclination is None
    x0 = np.r_[
        o0, symmetric_values(s0u, UPPER_PAIRS), 0.0, 0.0, 0.0, (kappa0 if free_kappa else [])
    ]

    def unpack(x):
        rot = Rotation.from_rotvec(x[9] * h1 + x[10] * h2 + x[11] * dbar).as_matrix()
        kap = x[12] if free_kappa else kappa0
        return x[:3], rot @ symmetric_matrix(x[3:9], UPPER_PAIRS), kap

    def resid(x):
        o, w, kap = unpack(x)
        m = (u - o) @ w.T
        v = np.einsum("ij,ij->i", d, m)
        hvec = m - v[:, None] * d
        return np.r_[v - kap, np.linalg.norm(hvec, axis=1) - math.sqrt(max(1 - kap * kap, 0.0))]

    def run(start: np.ndarray):
        if f_scale is None:
            return solve(resid, start, method="lm", max_nfev=2000)
        return solve(resid, start, method="trf", loss="soft_l1", f_scale=f_scale, max_nfev=2000)

    sol = run(x0)
    vals, vecs = np.linalg.eigh(symmetric_matrix(sol.x[3:9], UPPER_PAIRS))
    reflected = bool(sol.converged and np.prod(vals) <= 0)
    if reflected:
        # Near-planar data hardly see a mirror image of the field across a vertical plane
        # (the vertical part and the horizontal norm barely change), and no soft iron has
        # det W < 0: start again from the mirror image of the solution, |λ| for λ of S
        x1 = sol.x.copy()
        x1[3:9] = symmetric_values((vecs * np.abs(vals)) @ vecs.T, UPPER_PAIRS)
        again = run(x1)
        if again.converged:
            sol = again
    o, w, kap = unpack(sol.x)
    matrix = w / scale * f
    ok = sol.converged and np.linalg.det(matrix) > 0
    message = ""
    if not sol.converged:
        message = f"tilt-aided fit did not converge: {sol.message}"
    elif not ok:
        message = "tilt-aided fit converged to a mirror image (det W < 0), also from its reflection"
    kap_c = min(max(float(kap), -1.0), 1.0)
    return Calibration(
        hard_iron_offset=mu + scale * o,
        soft_iron_matrix=matrix,
        field_strength=f,
        frame="aligned",
        success=ok,
        message=message,
        diagnostics={
            "kappa": float(kap),
            "restarted_from_reflection": reflected,
            "inclination_deg": math.degrees(math.asin(kap_c)),
            "inclination_estimated": free_kappa,
            **sol.diagnostics(),  # njev, iterations: None (finite-difference LM)
        },
    )


OPTIONS = (Option("robust", True, bool, "refit on the inliers when disturbed samples are found"),)


@register(
    "auto",
    summary="picks the model the data support (ellipsoid/2-D/tilt-aided, robust, aligned)",
    options=OPTIONS,
    handles_align=True,
    min_samples=9,
    full_matrix=False,
    allow_planar=True,
)
def fit_auto(problem: FitProblem, *, robust: bool) -> Calibration:
    r"""Choose and run the model the data can determine.

    Parameters
    ----------
    problem : FitProblem
        Samples; ``acc``, ``gyr``, ``t`` and ``inclination`` are used when present.
        ``problem.align`` (the ``align`` argument of :func:`magfit.fit`): ``None`` or
        true rotates into the accelerometer/gyro frame when well determined, false
        never does; ``"acc"``/``"gyro"`` choose the source.
    robust : bool
        Refit without outliers when the residuals have heavy tails (default ``True``).

    Returns
    -------
    Calibration
        ``diagnostics["auto"]`` records the choice and the reasons.
    """
    align = problem.align is not False
    source = problem.align if isinstance(problem.align, str) else "auto"
    mag = problem.mag
    kp = planarity_index(mag)
    reasons: list = []
    info: dict = {"planarity_index": kp}
    choice = {"model": "", "robust": False, "aligned": False}
    if kp >= PLANAR_WARN:
        cal = _choose_full(problem, robust, align, source, reasons, info, choice)
    else:
        reasons.append(
            f"planarity index {kp:.3f} < {PLANAR_WARN}: near-planar data, the out-of-plane "
            "terms are not determined by the magnitude alone; the 2-D ellipse "
            + ("and the tilt-aided fit are" if problem.acc is not None else "is")
            + " added to the candidates"
        )
        plane = plane_ellipse_fit(mag, problem.field_strength)
        if not plane.success and plane.diagnostics.get("line"):
            reasons.append(plane.message)
            choice["model"] = "none"
            cal = plane
        else:
            try:
                quad = _run(problem, "quadric")
                if quad.success:
                    info["unconstrained_predicted_heading_error_deg"] = predicted_error(
                        quad, mag, inclination=problem.inclination, attitudes="random"
                    )
            except (ImportError, ValueError, np.linalg.LinAlgError):
                pass
            exact = kp < PLANAR_EXACT
            if exact:
                reasons.append(
                    f"planarity index {kp:.2g} < {PLANAR_EXACT:g}: the samples are exactly "
                    "planar, the 3-D models are not determined at all (not scored)"
                )
            cal = _choose_full(
                problem,
                robust,
                align,
                source,
                reasons,
                info,
                choice,
                _planar_candidates(problem),
                only_extra=exact,
            )
    info["choice"] = choice
    info["reasons"] = reasons
    cal.diagnostics["auto"] = info
    # a reason that is the result's own message (a line of samples) is not said twice
    note = "; ".join(r for r in reasons if r != cal.message)
    cal.message = f"{cal.message}; auto: {note}" if cal.message else f"auto: {note}"
    return cal
