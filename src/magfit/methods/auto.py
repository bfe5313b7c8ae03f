r"""``auto``: pick the model the data can support, and say why (§2.4, §4.6, §5.4).

Decision ladder [proposed]
    1. **Coverage.** Planarity index ``κ_p`` (§2.4 item 1) of the raw samples, and the
       share of occupied direction cells (§2.4 item 2) about a sphere-fit centre: below
       25 % only the hard iron is fitted (``sphere``), and a full fit that fails (e.g. a
       hyperboloid on partial coverage) falls back to ``li-griffiths``, then ``sphere``.
       ``κ_p ≥ 0.1`` (:data:`~magfit.methods.registry.PLANAR_WARN`): a 9-parameter ellipsoid
       (``quadric``) is determined. Below it the out-of-plane parameters are not, and
       ``auto`` never returns an unconstrained full fit:

       * with an accelerometer, a **tilt-aided fit** uses what the data cannot give by
         magnitude alone — the measured down vector ``d_k`` and a known (or jointly
         estimated) inclination ``I``: residuals ``r_v = d_kᵀ m_k − F sin I`` and
         ``r_h = |m_k − (d_kᵀ m_k) d_k| − F cos I`` (the vertical and horizontal parts of
         the Earth field, §4.6.1 extended to the full vector), unknowns ``o`` (3),
         symmetric ``S`` (6) and a rotation ``ω`` (3), ``W = exp([ω]×) S``, solved by
         ``scipy.optimize.least_squares`` (LM) from the 2-D fit below. The tilt variation
         of a few degrees that near-planar hand or vehicle motion still has, measured by
         the accelerometer, is what determines the out-of-plane terms and the rotation
         (the part about the vertical only weakly: it is a constant heading offset on
         level tests but matters at large tilts). Frame ``"aligned"``;
       * without one, a **2-D ellipse** in the plane of the data (§2.4: "fall back to a
         2-D ellipse fit in that plane"): in-plane offset and shape; along the normal the
         offset is the data mean and the scale the mean in-plane scale (not determined —
         said in ``message``).
    2. **Outliers.** Residuals of the first fit with a robust scale ``1.4826·MAD``; when
       more than 0.5 % exceed 4 scales the fit is redone on the inliers (twice), or with
       ``robust-quadric`` when that method is registered.
    3. **Alignment.** With inertial data the result is rotated into the accelerometer/gyro
       frame when :func:`~magfit.attitude.align.align_calibration` finds the rotation well
       determined.
Diagnostics
    ``diagnostics["auto"]``: ``choice`` (model, robust, aligned), ``reasons`` (one line
    per decision) and the numbers they were based on; near-planar results also carry the
    predicted random-attitude heading error of the unconstrained 9-parameter fit.
Minimum data
    9 samples; near-planar data need an accelerometer for the out-of-plane terms.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from magfit.analysis.diagnostics import _directions, coverage_fraction, predicted_error
from magfit.attitude.align import align_calibration, down_vectors
from magfit.attitude.static import static_mask
from magfit.core.calibration import Calibration
from magfit.core.errors import MagfitWarning
from magfit.core.linear import precondition
from magfit.core.numeric import UPPER_PAIRS, symmetric_matrix, symmetric_values
from magfit.methods.lsq import solve
from magfit.methods.options import Option
from magfit.methods.problem import PLANAR_WARN, FitProblem, planarity_index
from magfit.methods.registry import call, check_options, register, resolve

__all__ = ["fit_auto", "plane_ellipse_fit", "tilt_aided_fit"]

OUTLIER_SCALES = 4.0
OUTLIER_SHARE = 0.005
#: Below this share of occupied direction cells (12×24, §2.4 item 2) only the hard iron is
#: fitted: a 9-parameter ellipsoid on a small cap of the sphere is arbitrary.
COVERAGE_FOR_ELLIPSOID = 0.25


def _run(problem: FitProblem, key: str, mask: np.ndarray | None = None) -> Calibration:
    spec, preset = resolve(key)
    sub = problem
    if mask is not None:
        sub = FitProblem(
            mag=problem.mag[mask],
            field_strength=problem.field_strength,
            unit=problem.unit,
            acc=None if problem.acc is None else problem.acc[mask],
            gyr=None if problem.gyr is None else problem.gyr[mask],
            t=None if problem.t is None else problem.t[mask],
            inclination=problem.inclination,
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MagfitWarning)
        return call(spec, sub, check_options(spec, preset))


def _outliers(cal: Calibration, mag: np.ndarray) -> np.ndarray:
    res = cal.residuals(mag)
    med = float(np.median(res))
    scale = 1.4826 * float(np.median(np.abs(res - med)))
    if scale <= 0:
        return np.zeros(len(mag), bool)
    return np.abs(res - med) > OUTLIER_SCALES * scale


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
    _, vecs = np.linalg.eigh(np.cov((mag - mu).T))
    basis = vecs[:, ::-1]  # columns: e1, e2 (in plane), n (normal)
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

    Returns
    -------
    Calibration
        Frame ``"aligned"`` (rotation to the accelerometer frame fitted).
        ``diagnostics``: ``kappa``, ``inclination_deg``, ``inclination_estimated`` and the
        solver keys of :meth:`magfit.methods.lsq.LsqResult.diagnostics` (``cost`` with the
        field normalised to 1; ``njev`` and ``iterations`` are ``None``: MINPACK's
        finite-difference LM does not count its Jacobians).
    """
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

    sol = solve(resid, x0, method="lm", max_nfev=2000)
    o, w, kap = unpack(sol.x)
    matrix = w / scale * f
    ok = sol.converged and np.linalg.det(matrix) > 0
    kap_c = min(max(float(kap), -1.0), 1.0)
    return Calibration(
        hard_iron_offset=mu + scale * o,
        soft_iron_matrix=matrix,
        field_strength=f,
        frame="aligned",
        success=ok,
        message="" if ok else f"tilt-aided fit did not converge: {sol.message}",
        diagnostics={
            "kappa": float(kap),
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
        key = "quadric"
        sphere = _run(problem, "sphere")
        cover = coverage_fraction(_directions(sphere, mag)) if sphere.success else 1.0
        info["coverage_fraction"] = cover
        if cover < COVERAGE_FOR_ELLIPSOID:
            key = "sphere"
            reasons.append(
                f"direction coverage {100 * cover:.0f} % < {100 * COVERAGE_FOR_ELLIPSOID:.0f} %:"
                " only the hard iron is determined (sphere)"
            )
            cal = sphere
        else:
            reasons.append(f"planarity index {kp:.3f} >= {PLANAR_WARN}: full ellipsoid (quadric)")
            cal = _run(problem, key)
            for fallback in ("li-griffiths", "sphere"):
                if cal.success:
                    break
                reasons.append(f"{key} failed ({cal.message}): {fallback} instead")
                key, cal = fallback, _run(problem, fallback)
        choice["model"] = key
        mask = None
        if robust and cal.success:
            for _ in range(2):
                out = _outliers(cal, mag)
                share = float(out.mean())
                if share <= OUTLIER_SHARE:
                    break
                choice["robust"] = True
                info["outlier_share"] = share
                reasons.append(
                    f"{100 * share:.1f} % of residuals beyond {OUTLIER_SCALES:g} robust scales:"
                    " refit without them"
                )
                mask = ~out
                refit = _run(problem, key, mask)
                if not refit.success:
                    break
                cal = refit
        if mask is not None:
            info["n_inliers"] = int(mask.sum())
        if align and cal.success:
            acc = problem.acc
            sel = slice(None) if mask is None else mask
            aligned = align_calibration(
                cal,
                mag[sel],
                acc=None if acc is None else acc[sel],
                gyr=None if problem.gyr is None else problem.gyr[sel],
                t=None if problem.t is None else problem.t[sel],
                inclination=problem.inclination,
                source=source,
            )
            al = aligned.diagnostics.get("alignment", {})
            if aligned.frame == "aligned":
                choice["aligned"] = True
                reasons.append(
                    f"rotation to the {al.get('source')} frame well determined "
                    f"(std {max(al.get('rotation_std_deg', [0])):.3f} deg): aligned"
                )
                cal = aligned
            else:
                reasons.append(f"alignment not applied: {al.get('reason', '')}")
                cal.diagnostics["alignment"] = al
    else:
        reasons.append(
            f"planarity index {kp:.3f} < {PLANAR_WARN}: a full ellipsoid is not determined"
        )
        try:
            quad = _run(problem, "quadric")
            if quad.success:
                info["unconstrained_predicted_heading_error_deg"] = predicted_error(
                    quad, mag, inclination=problem.inclination, attitudes="random"
                )
        except (ImportError, ValueError, np.linalg.LinAlgError):
            pass
        plane = plane_ellipse_fit(mag, problem.field_strength)
        if problem.acc is not None and plane.success:
            keep = static_mask(problem.acc, problem.gyr, problem.t)
            if keep.sum() < 30:
                keep = np.ones(len(mag), bool)
            cal = tilt_aided_fit(
                mag[keep],
                problem.acc[keep],
                problem.field_strength,
                problem.inclination,
                initial=plane,
            )
            choice["model"] = "tilt-aided"
            choice["aligned"] = True
            reasons.append(
                "accelerometer present: out-of-plane terms from the tilt variation and "
                + (
                    "the given inclination"
                    if problem.inclination is not None
                    else "a jointly estimated inclination"
                )
            )
            if not cal.success:
                reasons.append(f"tilt-aided fit failed ({cal.message}): 2-D ellipse kept")
                cal, choice["model"], choice["aligned"] = plane, "plane-ellipse", False
            elif not align:
                cal = cal.as_frame("spd")
                choice["aligned"] = False
                reasons.append("align=false: the tilt-aided result is given in the spd frame")
        else:
            cal = plane
            choice["model"] = "plane-ellipse"
            reasons.append(
                "no accelerometer: 2-D ellipse in the plane; out-of-plane terms not determined"
            )
    info["choice"] = choice
    info["reasons"] = reasons
    cal.diagnostics["auto"] = info
    note = "; ".join(reasons)
    cal.message = f"{cal.message}; auto: {note}" if cal.message else f"auto: {note}"
    return cal
