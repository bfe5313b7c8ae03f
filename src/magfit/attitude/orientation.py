r"""Mounting orientation: the rotation from the magnetometer's axes to the vehicle's.

A magnitude fit leaves ``W`` free up to a left rotation (docs/theory.md §2); its SPD
representative ``P`` is the calibration in the magnetometer's own axes. The mounting
rotation ``R`` (sensor → body, ``m_body = R P (y − o)``) is what ArduPilot
(``COMPASS_ORIENT``) and PX4 (``CAL_MAGn_ROT``) need. This module estimates any ``R``,
not only the small misalignment :func:`magfit.attitude.align.align_calibration` corrects:

Static samples (dot-product invariance, §4.6.1)
    On the samples :func:`~magfit.attitude.static.static_mask` finds still,
    :func:`~magfit.attitude.align.dot_product_alignment` solves ``d_kᵀ R m̂_k = sin I``.
    Its linear start (SVD of the stacked ``d_k m̂_kᵀ``) does not assume a small ``R``, so
    every mounting, right-angle or not, is reached. Uncertainty: the larger of the formal
    (Gauss–Newton covariance) and the block-jackknife standard deviation per axis.
Gyro (§4.6.2)
    Without enough still samples, :func:`~magfit.attitude.align.gyro_alignment` on a
    rotating dance gives ``R`` from the gyro rates; its uncertainty is the rotation
    between the solutions at two lags.

The result names the nearest enum value of each autopilot
(:func:`~magfit.core.autopilot_enums.nearest_enum`) and the angle to it.

When ``R`` is trusted [proposed]
    The dot-product gates of :mod:`magfit.attitude.align` (:data:`~magfit.attitude.align.
    MIN_STATIC` still samples, attitude diversity :data:`~magfit.attitude.align.
    MIN_DIVERSITY`, residual :data:`~magfit.attitude.align.MAX_RESIDUAL_DEG`; for the gyro
    form an ellipsoid mismatch under 1 %), and a per-axis standard deviation of at most
    :data:`MAX_STD_DEG` = :data:`SNAP_DEG` / 3, so that the 3σ interval of ``R`` fits
    inside the tolerance within which an export snaps ``R`` to an enum value. The F test
    and inclination guard of ``align_calibration`` are not used: they test a small
    rotation against ``R = I``, and here ``R = I`` is one answer among 40.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from magfit.attitude.align import (
    MAX_RESIDUAL_DEG,
    MAX_SHAPE_MISMATCH,
    MIN_DIVERSITY,
    MIN_STATIC,
    Alignment,
    dot_product_alignment,
    down_vectors,
    gyro_alignment,
    gyro_shape_refusal,
)
from magfit.attitude.static import static_mask
from magfit.core.autopilot_enums import (
    AUTOPILOTS,
    EnumMatch,
    enum_matrix,
    euler_deg,
    nearest_enum,
)
from magfit.core.calibration import Calibration, spd_part
from magfit.core.errors import InputError
from magfit.core.interference import remove_interference
from magfit.core.recording import Recording

__all__ = [
    "MAX_STD_DEG",
    "SNAP_DEG",
    "Orientation",
    "detect_orientation",
    "oriented_calibration",
]

#: Largest angle (degrees) between a rotation and an enum value for an export to write
#: the enum value (and drop the difference) instead of custom angles.
SNAP_DEG = 2.0
#: Largest per-axis standard deviation (degrees) of a trusted orientation.
MAX_STD_DEG = SNAP_DEG / 3.0


@dataclass
class Orientation:
    r"""A mounting rotation and how well the data determine it.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3)
        ``R``: magnetometer axes (the calibration's SPD frame) → body (accelerometer or
        gyro) axes.
    rotation_std_deg : ndarray, shape (3,)
        Standard deviation of each rotation-vector component, degrees.
    source : {"acc", "gyro"}
        Static samples (dot product) or gyro rates.
    n_used : int
        Static samples or sample pairs used.
    residual_deg : float
        RMS dot-product residual as an angle (NaN for the gyro form), degrees.
    diversity : float
        Attitude diversity of the static samples (NaN for the gyro form).
    reason : str
        Why ``R`` is not trusted (``""`` when it is).
    nearest : dict of str to EnumMatch
        The nearest enum value per autopilot (``"ardupilot"``, ``"px4"``).
    extra : dict
        The alignment's own numbers (jackknife, lags, shape mismatch …).
    """

    rotation: np.ndarray
    rotation_std_deg: np.ndarray
    source: str
    n_used: int
    residual_deg: float = math.nan
    diversity: float = math.nan
    reason: str = ""
    nearest: dict[str, EnumMatch] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @property
    def euler_deg(self) -> tuple[float, float, float]:
        r"""Roll, pitch, yaw in degrees, ``R = R_z(yaw) R_y(pitch) R_x(roll)``."""
        return euler_deg(self.rotation)

    @property
    def determined(self) -> bool:
        """Whether the data determine ``R`` (:attr:`reason` is empty)."""
        return not self.reason

    def summary(self) -> str:
        r"""A few lines for people: the angles, their uncertainty, the nearest enums."""
        roll, pitch, yaw = self.euler_deg
        std = ", ".join(f"{v:.2f}" for v in self.rotation_std_deg)
        what = "static holds" if self.source == "acc" else "gyro rates"
        lines = [
            f"mounting        roll {roll:.2f}, pitch {pitch:.2f}, yaw {yaw:.2f} deg "
            f"(sensor -> body; std {std} deg per axis; {what}, {self.n_used} used)",
        ]
        params = {"ardupilot": "COMPASS_ORIENT", "px4": "CAL_MAGn_ROT"}
        for name, match in self.nearest.items():
            how = "written as the enum" if match.angle_deg <= SNAP_DEG else "custom angles"
            lines.append(
                f"{name:<15} nearest {params[name]} {match.value} (ROTATION_{match.name}), "
                f"{match.angle_deg:.2f} deg away: {how}"
            )
        lines.append(f"determined      {'yes' if self.determined else 'NO: ' + self.reason}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """Plain numbers for JSON and ``Calibration.diagnostics["orientation"]``."""
        roll, pitch, yaw = self.euler_deg
        return {
            "source": self.source,
            "determined": self.determined,
            "reason": self.reason,
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "rotation_vector_deg": np.degrees(
                Rotation.from_matrix(self.rotation).as_rotvec()
            ).tolist(),
            "rotation_std_deg": [float(v) for v in self.rotation_std_deg],
            "euler_deg": {"roll": roll, "pitch": pitch, "yaw": yaw},
            "n_used": int(self.n_used),
            "residual_deg": float(self.residual_deg),
            "diversity": float(self.diversity),
            "nearest": {k: m.to_dict() for k, m in self.nearest.items()},
            "snap_deg": SNAP_DEG,
            **self.extra,
        }


def _starts() -> tuple[np.ndarray, ...]:
    r"""Gauss–Newton starts: the distinct enum rotations of both autopilots.

    Holds give one equation each, so with fewer than 10 holds the linear start of the
    dot-product fit is not determined and Gauss–Newton from ``I`` can stop in a local
    minimum (a simulated 9-hold dance did, at a 4.7° residual). Starting also from the
    24 right-angle rotations and the 45° ones of the tables spreads the starts over the
    rotation group; the lowest robust cost wins (``benchmarks/bench_orientation.py``
    measures the result on random mountings).
    """
    mats: list[np.ndarray] = []
    for name in AUTOPILOTS:
        for value, *_ in AUTOPILOTS[name]:
            m = enum_matrix(name, value)
            if not any(np.allclose(m, k, atol=1e-9) for k in mats):
                mats.append(m)
    return tuple(mats)


def _static_alignment(
    base: Calibration, mag: np.ndarray, rec: Recording, gravity_sign: float
) -> Alignment | None:
    mask = static_mask(rec.acc, rec.gyr, rec.t)
    idx = np.nonzero(mask & np.all(np.isfinite(mag), axis=1))[0]
    if len(idx) < max(MIN_STATIC, 10):
        return None
    m_hat = base.apply(mag[idx])
    down = down_vectors(rec.acc[idx], gravity_sign)
    order = np.argsort(rec.t[idx], kind="stable") if rec.t is not None else np.arange(len(idx))
    al = dot_product_alignment(m_hat[order], down[order], starts=_starts())
    al.extra["static_fraction"] = len(idx) / len(mag)
    return al


def _refusal(al: Alignment) -> str:
    if al.source == "acc":
        if al.n_used < MIN_STATIC:
            return f"only {al.n_used} static samples (need {MIN_STATIC})"
        if not al.diversity >= MIN_DIVERSITY:
            return (
                f"attitude diversity {al.diversity:.3f} < {MIN_DIVERSITY}: hold the vehicle "
                "still in attitudes tilted about two axes (nose down, on its side, ...)"
            )
        if not al.residual_deg <= MAX_RESIDUAL_DEG:
            return (
                f"dot-product residual {al.residual_deg:.2f} deg > {MAX_RESIDUAL_DEG} deg: "
                "the holds were not still or the field is disturbed"
            )
    else:
        why = gyro_shape_refusal(al, MAX_SHAPE_MISMATCH, MAX_STD_DEG)
        if why:
            return why
    worst = float(np.max(al.rotation_std_deg))
    if not worst <= MAX_STD_DEG:
        return f"rotation not well determined (std {worst:.3f} deg > {MAX_STD_DEG:.3f} deg)"
    return ""


def detect_orientation(
    calibration: Calibration,
    recording: Recording,
    *,
    source: str = "auto",
    gravity_sign: float = 1.0,
) -> Orientation:
    r"""Estimate the mounting rotation of a calibrated magnetometer from a calibration dance.

    Parameters
    ----------
    calibration : Calibration
        A successful fit of the same magnetometer (any frame: its SPD part is used).
    recording : Recording
        Raw samples with accelerometer (and gyro, time) on the same rows: holds in
        several attitudes for the static form, or a rotating dance with a gyro.
    source : {"auto", "acc", "gyro"}
        ``"auto"``: static samples when at least :data:`~magfit.attitude.align.MIN_STATIC`
        are found and they determine ``R``, else the gyro form (when both are refused,
        the static result is returned with both reasons).
    gravity_sign : float
        ``-1`` for accelerometers that report gravity instead of specific force.

    Returns
    -------
    Orientation
        ``reason`` says when the data do not determine ``R``.

    Raises
    ------
    InputError
        A failed calibration, a recording without the data the source needs.

    Examples
    --------
    A compass mounted upside down (simulated: a hand-held fit, then nine still holds):

    >>> import numpy as np, magfit
    >>> from magfit.studies.simulate import (
    ...     SensorModel, hand_trajectory, random_holds_trajectory, record)
    >>> rng = np.random.default_rng(0)
    >>> sensor = SensorModel(misalignment_deg=[180.0, 0.0, 0.0])
    >>> cal = magfit.fit(record(hand_trajectory(rng), sensor, rng), "quadric")
    >>> found = detect_orientation(cal, record(random_holds_trajectory(rng), sensor, rng))
    >>> found.nearest["ardupilot"].name, found.nearest["px4"].value, found.determined
    ('ROLL_180', 8, True)
    """
    if not isinstance(calibration, Calibration):
        raise InputError(f"`calibration` must be a Calibration, got {type(calibration).__name__}")
    if not isinstance(recording, Recording):
        raise InputError(f"`recording` must be a Recording, got {type(recording).__name__}")
    if source not in ("auto", "acc", "gyro"):
        raise InputError(f"`source` must be 'auto', 'acc' or 'gyro', got {source!r}")
    calibration.require_usable("orientation detection")
    where = recording.source or "recording"
    if source == "acc" and recording.acc is None:
        raise InputError(f"{where}: the static form needs accelerometer columns (ax, ay, az)")
    if source == "gyro" and (recording.gyr is None or recording.t is None):
        raise InputError(f"{where}: the gyro form needs gyro columns (gx, gy, gz) and time")
    if recording.acc is None and (recording.gyr is None or recording.t is None):
        raise InputError(
            f"{where}: orientation needs accelerometer columns (ax, ay, az) or gyro columns "
            "and time"
        )
    mag = recording.mag
    if calibration.interference:
        mag = remove_interference(calibration.interference, recording).mag
    base = calibration.as_frame("spd").replace(interference=())
    al = None
    if source in ("auto", "acc") and recording.acc is not None:
        al = _static_alignment(base, mag, recording, gravity_sign)
        if al is None and source == "acc":
            raise InputError(
                f"{where}: fewer than {MIN_STATIC} static samples; hold the vehicle still in "
                "several attitudes"
            )
    reason = "" if al is None else _refusal(al)
    has_gyro = recording.gyr is not None and recording.t is not None
    if al is None or (reason and source == "auto" and has_gyro):
        if not has_gyro:
            raise InputError(
                f"{where}: fewer than {MIN_STATIC} static samples and no gyro/time columns "
                "for the gyro form"
            )
        static, static_reason = al, reason
        al = gyro_alignment(base, mag, recording.gyr, recording.t)
        reason = _refusal(al)
        if static is not None and reason:  # both refused: report the static result
            al, reason = static, f"{static_reason}; gyro form: {reason}"
    return Orientation(
        rotation=al.rotation,
        rotation_std_deg=np.asarray(al.rotation_std_deg, dtype=float),
        source=al.source,
        n_used=int(al.n_used),
        residual_deg=float(al.residual_deg),
        diversity=float(al.diversity),
        reason=reason,
        nearest={name: nearest_enum(name, al.rotation) for name in AUTOPILOTS},
        extra={k: v for k, v in al.extra.items() if k not in ("ss_identity", "ss_rotated")},
    )


def oriented_calibration(calibration: Calibration, orientation: Orientation) -> Calibration:
    r"""The calibration in the body frame: ``W = R P`` (``P`` its SPD part), frame "aligned".

    ``diagnostics["orientation"]`` records the orientation (its nearest enums included),
    and the exports use it (docs/drones.md "Exporting").

    Raises
    ------
    InputError
        The orientation is not determined (its reason is given).
    """
    if not orientation.determined:
        raise InputError(f"mounting orientation not determined: {orientation.reason}")
    p = spd_part(calibration.soft_iron_matrix)
    out = calibration.replace(soft_iron_matrix=orientation.rotation @ p, frame="aligned")
    out.diagnostics["orientation"] = orientation.to_dict()
    out.diagnostics["frame_before_alignment"] = calibration.frame
    return out
