r"""Export a calibration into the formats firmware and tools read.

magfit's model (docs/contracts.md "Conventions", docs/theory.md §0):

.. math:: m = W\,(y - o)

with ``o`` = ``hard_iron_offset`` (raw units) and ``W`` = ``soft_iron_matrix``. Each format
below states its own equation; the export writes parameters that reproduce
:meth:`Calibration.apply` through that equation (the tests re-apply every format through an
independently written copy of the target's equation):

``json``
    magfit's own result (``format_version`` 1).
``c-header``
    C99 header: offset and matrix as initialiser macros plus a ``static inline`` apply
    function, ``float`` by default, ``double`` with ``-D<NAME>_USE_DOUBLE``.
``fusion``
    x-io Fusion ``FusionModelMagnetic(u, softIronMatrix, hardIronOffset) = S (u − h)``
    [confirmed from ``Fusion/FusionModel.h``]: ``S = W`` (row-major), ``h = o``.
``ardupilot``
    ``.parm`` file. ``AP_Compass_Backend::correct_field`` [confirmed] computes
    ``mag += COMPASS_OFS``; ``mag *= COMPASS_SCALE`` (only when
    ``1/1.5 ≤ SCALE ≤ 1.5``); ``mag = M · mag`` with ``M`` symmetric, diagonal
    ``COMPASS_DIA_X/Y/Z`` and off-diagonal ``COMPASS_ODI_X = M01``, ``_Y = M02``,
    ``_Z = M12``. Hence ``Hc = SCALE · M · (raw + ofs)``: ``ofs = −o`` and
    ``SCALE · M = W``, all in milligauss (``COMPASS_OFS_*`` are documented in mGauss).
``px4``
    QGroundControl ``.params`` file. ``Magnetometer::Correct`` [confirmed] computes
    ``R · (S · (raw − offset))`` with ``S`` symmetric: diagonal ``CAL_MAG0_XSCALE/Y/Z``,
    ``CAL_MAG0_XODIAG = S01``, ``YODIAG = S02``, ``ZODIAG = S12``; ``CAL_MAG0_XOFF/Y/Z``
    in gauss (``sensor_mag`` is in gauss). ``R`` is the board rotation ``CAL_MAG0_ROT``,
    which is not part of the calibration and is left alone.
``matlab``
    MATLAB ``magcal`` convention with row vectors [confirmed, MATLAB documentation]:
    ``C = (D − b) A``, so ``A = Wᵀ`` and ``b = oᵀ``; ``expmfs`` = ``field_strength``.
``ros``
    ROS 2 parameter YAML (``/**: ros__parameters:``) holding ``o`` and ``W`` (row-major)
    in SI units: ``sensor_msgs/MagneticField`` carries tesla, so ``y`` and ``o`` are
    converted to tesla when the unit label is physical. ROS has no standard calibration
    message; the equation ``m = W (y − o)`` is written into the file.

Two formats cannot express every calibration [proposed handling]:

* ArduPilot and PX4 hold only a **symmetric** matrix. Frames ``"sensor"`` and ``"full"``
  carry no physical rotation (magnitude data fix ``W`` only up to ``R W``,
  docs/theory.md §2), so their symmetric representative ``"spd"`` is exported, with a
  comment saying so. An ``"aligned"`` matrix (rotation fixed by inertial data) that is
  not symmetric raises :class:`~magfit.core.errors.InputError`; ``approximate=True`` exports
  its SPD part and states the rotation that is dropped.
* Both flight stacks work in physical units (ArduPilot milligauss, PX4 gauss), so a
  calibration whose unit label is missing or ``"LSB"`` raises InputError. Their output is
  physical too: a calibration with ``field_strength`` 1.0 (normalised) is rescaled to the
  raw ellipsoid's geometric-mean radius ``|det W|^{-1/3}`` (a uniform scale, heading is
  unchanged), unless ``field_strength=`` gives the local field in the calibration's unit.
"""

from __future__ import annotations

import math
import os

import numpy as np

from magfit.core.calibration import Calibration, spd_part
from magfit.core.errors import InputError
from magfit.core.files import atomic_write_text
from magfit.core.version import __version__
from magfit.outputs import escape
from magfit.outputs.formats import FORMATS

__all__ = [
    "FORMATS",
    "UNIT_IN_GAUSS",
    "export_calibration",
    "to_gauss_factor",
    "write_export",
]


#: One unit of each physical label expressed in gauss (1 G = 100 µT = 1e5 nT = 1e-4 T).
UNIT_IN_GAUSS = {"G": 1.0, "mG": 1e-3, "uT": 1e-2, "nT": 1e-5}

_ARDUPILOT_SCALE_RANGE = (1.0 / 1.5, 1.5)  # COMPASS_MIN/MAX_SCALE_FACTOR
_SYMMETRY_TOL = 1e-9
#: Formats that go to firmware or a tool: gated on the fit's success and quality verdict.
GATED = ("c-header", "fusion", "ardupilot", "px4", "matlab", "ros")


def to_gauss_factor(unit: str | None, what: str = "calibration") -> float:
    r"""Gauss per unit of ``unit`` (``"G"``, ``"mG"``, ``"uT"``, ``"nT"``).

    Raises
    ------
    InputError
        When ``unit`` is ``None``, ``"LSB"`` or unknown: no conversion exists.
    """
    if unit in UNIT_IN_GAUSS:
        return UNIT_IN_GAUSS[unit]
    label = "no unit label" if unit is None else f"unit {unit!r}"
    raise InputError(
        f"{what} has {label}; it needs a physical unit ({', '.join(UNIT_IN_GAUSS)}): "
        "refit with --unit naming the data's unit"
    )


def _num(x: float) -> str:
    """Shortest round-trip decimal for a float (17 significant digits at most)."""
    text = repr(float(x))
    return "0.0" if text == "-0.0" else text


def _is_normalised(cal: Calibration) -> bool:
    return cal.field_strength == 1.0


def _rotation_angle_deg(matrix: np.ndarray) -> float:
    """Angle of the rotation ``R`` in the polar decomposition ``W = R P``; degrees."""
    rot = matrix @ np.linalg.inv(spd_part(matrix))
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    return math.degrees(math.acos(cos))


def _symmetric_matrix(cal: Calibration, target: str, approximate: bool) -> tuple[np.ndarray, str]:
    """A symmetric ``W`` for ArduPilot/PX4 and a note on how it was obtained."""
    w = cal.soft_iron_matrix
    scale = float(np.max(np.abs(w)))
    if np.max(np.abs(w - w.T)) <= _SYMMETRY_TOL * scale:
        return 0.5 * (w + w.T), ""
    if cal.frame in ("sensor", "full"):
        note = (
            f"matrix converted from frame {cal.frame!r} to its symmetric representative "
            "'spd' (same ellipsoid; magnitude data fix W only up to a rotation)"
        )
        return spd_part(w), note
    angle = _rotation_angle_deg(w)
    if not approximate:
        raise InputError(
            f"{target} holds only a symmetric soft-iron matrix; this calibration "
            f"(frame {cal.frame!r}) includes a {angle:.3g}° rotation that {target} cannot "
            "express. Pass --approximate (approximate=True) to export the symmetric "
            "positive definite part and drop the rotation"
        )
    note = (
        f"APPROXIMATE: exported the SPD part of the {cal.frame!r} matrix; a rotation of "
        f"{angle:.6g} deg is dropped, so headings differ from magfit's by up to that angle"
    )
    return spd_part(w), note


def _physical_scale(cal: Calibration, field_strength: float | None) -> tuple[float, str]:
    """Factor ``s`` so that ``s · W`` maps raw units to the same raw units (physical)."""
    if field_strength is not None:
        f = float(field_strength)
        if not (math.isfinite(f) and f > 0):
            raise InputError(f"`field_strength` must be a positive number, got {field_strength}")
        return f / cal.field_strength, f"output rescaled to a field strength of {f:.6g}"
    if _is_normalised(cal):
        radius = abs(float(np.linalg.det(cal.soft_iron_matrix))) ** (-1.0 / 3.0)
        return radius, (
            "calibration is normalised (field_strength 1); output rescaled to the raw "
            f"ellipsoid's geometric-mean radius {radius:.6g} {cal.unit} (heading unchanged)"
        )
    return 1.0, ""


def _quality(cal: Calibration) -> dict:
    q = cal.diagnostics.get("quality")
    return q if isinstance(q, dict) else {}


def _predicted_text(quality: dict) -> str:
    """``predicted_heading_error_deg`` (a number or ``{attitude: number}``) as text."""
    pred = quality.get("predicted_heading_error_deg")
    if isinstance(pred, bool) or pred is None:
        return "not assessed"
    if isinstance(pred, (int, float)):
        return f"{float(pred):.3g} deg"
    if isinstance(pred, dict):
        parts = [
            f"{k} {float(v):.3g} deg"
            for k, v in pred.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)
        ]
        return ", ".join(parts) if parts else "not assessed"
    return "not assessed"


def _header_lines(cal: Calibration, fmt: str) -> list[str]:
    """The comment header, as plain text: each format escapes every line itself."""
    quality = _quality(cal)
    verdict = quality.get("verdict", "not assessed")
    lines = [
        f"magfit {__version__} export ({fmt})",
        f"method {cal.method or '?'}, frame {cal.frame}, {cal.n_samples} samples, "
        f"residual rms {cal.residual_rms:.4g}, success {'yes' if cal.success else 'NO'}",
        f"quality verdict {verdict}; predicted heading error {_predicted_text(quality)}",
    ]
    if not cal.success:
        lines.append(f"WARNING: the fit did not succeed: {cal.message}")
    if verdict == "insufficient":
        lines.append("WARNING: the data were judged insufficient for this calibration")
    return lines


def _gate(cal: Calibration, fmt: str, force: bool) -> None:
    """Refuse what firmware must not receive: see :func:`export_calibration` ``force``."""
    cal.require_usable(f"export to {fmt}", force=force)
    quality = _quality(cal)
    if quality.get("verdict") == "insufficient" and not force:
        reasons = quality.get("reasons") or []
        why = "; ".join(str(r) for r in reasons) if isinstance(reasons, list) else ""
        raise InputError(
            f"cannot export to {fmt}: the quality verdict is 'insufficient'"
            + (f" ({escape.one_line(why, 160)})" if why else "")
            + "; pass --force (force=True) to export anyway"
        )


# ---------------------------------------------------------------------- formats
def _c_header(cal: Calibration, name: str) -> str:
    low, up = escape.identifier(name).lower(), name.upper()
    unit = escape.unit_label(cal.unit)
    out_unit = "normalised, |m| = 1" if _is_normalised(cal) else unit
    o = cal.hard_iron_offset
    w = cal.soft_iron_matrix

    def lit(v: float) -> str:
        return f"{up}_R({_num(v)})"

    rows = ", ".join("{" + ", ".join(lit(v) for v in row) + "}" for row in w)
    head = "\n".join(" * " + escape.c_comment(line) for line in _header_lines(cal, "c-header"))
    return f"""/*
{head}
 *
 * Model: m = W (y - o)
 *   y  raw magnetometer sample [{unit}]
 *   o  {up}_HARD_IRON_OFFSET [{unit}]
 *   W  {up}_SOFT_IRON_MATRIX, row-major (maps {unit} to the output unit)
 *   m  calibrated field [{out_unit}]; |m| = {up}_FIELD_STRENGTH
 * C99, no heap, no globals. Arithmetic in float; define {up}_USE_DOUBLE for double.
 */
#ifndef {up}_H
#define {up}_H

/* {up}_R(x): a literal of type {low}_real (keeps -Wconversion quiet) */
#ifdef {up}_USE_DOUBLE
typedef double {low}_real;
#define {up}_R(x) x
#else
typedef float {low}_real;
#define {up}_R(x) x##f
#endif

/* hard-iron offset o [{unit}] */
#define {up}_HARD_IRON_OFFSET {{{", ".join(lit(v) for v in o)}}}
/* soft-iron matrix W [{out_unit} per {unit}], rows x, y, z */
#define {up}_SOFT_IRON_MATRIX {{{rows}}}
/* target field magnitude |m| [{out_unit}] */
#define {up}_FIELD_STRENGTH {lit(cal.field_strength)}

/* Calibrate one sample: out = W (raw - o). raw [{unit}], out [{out_unit}]. */
static inline void {low}_apply(const {low}_real raw[3], {low}_real out[3])
{{
    static const {low}_real o[3] = {up}_HARD_IRON_OFFSET;
    static const {low}_real w[3][3] = {up}_SOFT_IRON_MATRIX;
    const {low}_real d0 = raw[0] - o[0];
    const {low}_real d1 = raw[1] - o[1];
    const {low}_real d2 = raw[2] - o[2];
    out[0] = w[0][0] * d0 + w[0][1] * d1 + w[0][2] * d2;
    out[1] = w[1][0] * d0 + w[1][1] * d1 + w[1][2] * d2;
    out[2] = w[2][0] * d0 + w[2][1] * d1 + w[2][2] * d2;
}}

#endif /* {up}_H */
"""


def _fusion(cal: Calibration) -> str:
    unit = escape.unit_label(cal.unit)
    head = "\n".join(" * " + escape.c_comment(line) for line in _header_lines(cal, "fusion"))
    s = ", ".join(_num(v) for v in cal.soft_iron_matrix.ravel())
    h = ", ".join(_num(v) for v in cal.hard_iron_offset)
    return f"""/*
{head}
 *
 * x-io Fusion: calibrated = FusionModelMagnetic(uncalibrated, softIronMatrix, hardIronOffset)
 *            = softIronMatrix * (uncalibrated - hardIronOffset)
 * softIronMatrix is row-major (xx, xy, xz, yx, ...); hardIronOffset [{unit}].
 * Output magnitude: {_num(cal.field_strength)} ({"normalised" if _is_normalised(cal) else unit}).
 */
const FusionMatrix softIronMatrix = {{{s}}};
const FusionVector hardIronOffset = {{{h}}};
"""


def _ardupilot(
    cal: Calibration, approximate: bool, field_strength: float | None, instance: int
) -> str:
    k = to_gauss_factor(cal.unit, "ArduPilot export: the calibration") / 1e-3  # → mG
    matrix, note = _symmetric_matrix(cal, "ArduPilot", approximate)
    factor, scale_note = _physical_scale(cal, field_strength)
    s_total = matrix * factor
    scale = float(np.mean(np.diag(s_total)))
    lo, hi = _ARDUPILOT_SCALE_RANGE
    if not (lo <= scale <= hi):
        scale = 1.0  # ArduPilot ignores COMPASS_SCALE outside its range: fold it into M
    m = s_total / scale
    ofs = -cal.hard_iron_offset * k
    n = "" if instance == 0 else str(instance + 1)  # COMPASS_OFS_X, COMPASS_OFS2_X, ...
    ofs_prefix, dia_prefix, odi_prefix = f"COMPASS_OFS{n}", f"COMPASS_DIA{n}", f"COMPASS_ODI{n}"
    scale_name = f"COMPASS_SCALE{n}"
    lines = ["# " + escape.hash_comment(line) for line in _header_lines(cal, "ardupilot")]
    lines += [
        "# ArduPilot AP_Compass_Backend::correct_field:",
        "#   Hc = SCALE * M * (raw + OFS), M = [[DIA_X, ODI_X, ODI_Y],",
        "#                                      [ODI_X, DIA_Y, ODI_Z],",
        "#                                      [ODI_Y, ODI_Z, DIA_Z]]",
        f"# raw and OFS in milligauss (converted from {cal.unit}: x{k:g}); OFS = -o.",
    ]
    for extra in (note, scale_note):
        if extra:
            lines.append("# " + escape.hash_comment(extra))
    if np.any(np.abs(ofs) > 1250):
        lines.append("# NOTE: an offset exceeds COMPASS_OFFS_MAX's default 1250 mGauss")
    lines += [
        f"{ofs_prefix}_X,{_num(ofs[0])}",
        f"{ofs_prefix}_Y,{_num(ofs[1])}",
        f"{ofs_prefix}_Z,{_num(ofs[2])}",
        f"{dia_prefix}_X,{_num(m[0, 0])}",
        f"{dia_prefix}_Y,{_num(m[1, 1])}",
        f"{dia_prefix}_Z,{_num(m[2, 2])}",
        f"{odi_prefix}_X,{_num(m[0, 1])}",
        f"{odi_prefix}_Y,{_num(m[0, 2])}",
        f"{odi_prefix}_Z,{_num(m[1, 2])}",
        f"{scale_name},{_num(scale)}",
    ]
    return "\n".join(lines) + "\n"


def _px4(cal: Calibration, approximate: bool, field_strength: float | None, instance: int) -> str:
    k = to_gauss_factor(cal.unit, "PX4 export: the calibration")
    matrix, note = _symmetric_matrix(cal, "PX4", approximate)
    factor, scale_note = _physical_scale(cal, field_strength)
    s = matrix * factor
    off = cal.hard_iron_offset * k
    p = f"CAL_MAG{instance}_"
    lines = ["# " + escape.hash_comment(line) for line in _header_lines(cal, "px4")]
    lines += [
        "# PX4 Magnetometer::Correct: out = ROT * (S * (raw - OFF)),",
        "#   S = [[XSCALE, XODIAG, YODIAG], [XODIAG, YSCALE, ZODIAG], [YODIAG, ZODIAG, ZSCALE]]",
        f"# raw and OFF in gauss (converted from {cal.unit}: x{k:g}). {p}ROT is not changed.",
        f"# {p}ID must match the magnetometer's device id: set it on the vehicle.",
    ]
    for extra in (note, scale_note):
        if extra:
            lines.append("# " + escape.hash_comment(extra))
    lines.append("# MAV ID\tCOMPONENT ID\tPARAM NAME\tVALUE\t(TYPE)")
    values = [
        ("XOFF", off[0]),
        ("YOFF", off[1]),
        ("ZOFF", off[2]),
        ("XSCALE", s[0, 0]),
        ("YSCALE", s[1, 1]),
        ("ZSCALE", s[2, 2]),
        ("XODIAG", s[0, 1]),
        ("YODIAG", s[0, 2]),
        ("ZODIAG", s[1, 2]),
    ]
    lines += [f"1\t1\t{p}{name}\t{_num(v)}\t9" for name, v in values]
    return "\n".join(lines) + "\n"


def _matlab(cal: Calibration) -> str:
    a = cal.soft_iron_matrix.T
    rows = "; ".join(" ".join(_num(v) for v in row) for row in a)
    lines = ["% " + escape.matlab_comment(line) for line in _header_lines(cal, "matlab")]
    lines += [
        "% MATLAB magcal convention, row vectors: C = (D - b) * A",
        f"% D, b in {escape.unit_label(cal.unit)}; |C| = expmfs",
        f"A = [{rows}];",
        f"b = [{' '.join(_num(v) for v in cal.hard_iron_offset)}];",
        f"expmfs = {_num(cal.field_strength)};",
    ]
    return "\n".join(lines) + "\n"


def _ros(cal: Calibration) -> str:
    w = cal.soft_iron_matrix
    o = cal.hard_iron_offset
    fs = cal.field_strength
    if cal.unit in UNIT_IN_GAUSS:
        kt = UNIT_IN_GAUSS[cal.unit] * 1e-4  # tesla per unit
        o = o * kt
        if _is_normalised(cal):
            w = w / kt
            out_unit = "1"
        else:
            fs = fs * kt
            out_unit = "T"
        in_unit = "T"
        conv = f"converted from {cal.unit} to tesla (x{kt:g})"
    else:
        in_unit = "unknown" if cal.unit is None else escape.unit_label(cal.unit)
        out_unit = "1" if _is_normalised(cal) else in_unit
        conv = "no physical unit label: values in the raw unit, not tesla"
    lines = ["# " + escape.hash_comment(line) for line in _header_lines(cal, "ros")]
    lines += [
        "# m = W (y - o); y = sensor_msgs/MagneticField.magnetic_field (tesla)",
        "# " + escape.hash_comment(conv),
    ]
    params = {
        "model": "m = W (y - o)",
        "frame": cal.frame,
        "input_unit": in_unit,
        "output_unit": out_unit,
        "hard_iron_offset": [float(v) for v in o],
        "soft_iron_matrix": [float(v) for v in w.ravel()],
        "field_strength": float(fs),
    }
    doc = {"/**": {"ros__parameters": {"magnetometer_calibration": params}}}
    return "\n".join(lines) + "\n" + escape.yaml_document(doc)


def export_calibration(
    calibration: Calibration,
    fmt: str,
    *,
    approximate: bool = False,
    field_strength: float | None = None,
    name: str = "magfit_cal",
    instance: int = 0,
    force: bool = False,
) -> str:
    r"""Render a calibration in a firmware or tool format.

    Parameters
    ----------
    calibration : Calibration
        The result to export.
    fmt : {"json", "c-header", "fusion", "ardupilot", "px4", "matlab", "ros"}
        Target format; the equations are in the module docstring.
    approximate : bool
        ArduPilot/PX4 only: export the SPD part of an ``"aligned"`` matrix that is not
        symmetric instead of raising (the dropped rotation is stated in a comment).
    field_strength : float, optional
        ArduPilot/PX4 only: local field magnitude in the calibration's unit; the output
        is scaled to it. Default: the calibration's own when physical, else the raw
        ellipsoid's geometric-mean radius.
    name : str
        ``c-header`` only: C identifier prefix (``magfit_cal`` → ``magfit_cal_apply``,
        ``MAGFIT_CAL_H``).
    instance : int
        ArduPilot (0..2: ``COMPASS_OFS_X``, ``COMPASS_OFS2_X``, ...) and PX4 (0..3:
        ``CAL_MAG0_XOFF`` ...) only: which compass the parameters are for.
    force : bool
        Formats other than ``json`` refuse a failed fit (``success=False``) and a
        calibration whose ``diagnostics["quality"]["verdict"]`` is ``"insufficient"``;
        ``force=True`` exports them anyway (the header says so). Non-finite parameters and
        ``det W <= 0`` are refused always. Every header states the verdict and the
        predicted heading error ("not assessed" when absent).

    Returns
    -------
    str
        The file's text.

    Raises
    ------
    InputError
        Unknown format, a unit the target cannot use, a matrix it cannot express, or a
        calibration refused by the gate (see ``force``).

    Examples
    --------
    >>> import numpy as np, magfit
    >>> cal = magfit.Calibration(np.array([10.0, -5.0, 2.0]), np.eye(3) * 0.02, unit="uT")
    >>> export_calibration(cal, "px4").splitlines()[-9].split("\t")
    ['1', '1', 'CAL_MAG0_XOFF', '0.1', '9']
    """
    if not isinstance(calibration, Calibration):
        raise InputError(f"`calibration` must be a Calibration, got {type(calibration).__name__}")
    if fmt not in FORMATS:
        raise InputError(f"Unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}.")
    top = {"ardupilot": 2, "px4": 3}.get(fmt, 3)
    if not isinstance(instance, int) or isinstance(instance, bool) or not 0 <= instance <= top:
        raise InputError(f"`instance` must be an integer 0..{top} for {fmt}, got {instance!r}")
    if field_strength is not None and fmt not in ("ardupilot", "px4"):
        raise InputError(
            f"`field_strength` applies to the ardupilot and px4 formats only, not {fmt!r} "
            "(rescale the calibration itself with Calibration.scaled)"
        )
    if fmt == "json":
        return calibration.to_json()
    _gate(calibration, fmt, force)
    if fmt == "c-header":
        return _c_header(calibration, name)
    if fmt == "fusion":
        return _fusion(calibration)
    if fmt == "ardupilot":
        return _ardupilot(calibration, approximate, field_strength, instance)
    if fmt == "px4":
        return _px4(calibration, approximate, field_strength, instance)
    if fmt == "matlab":
        return _matlab(calibration)
    return _ros(calibration)


def write_export(
    calibration: Calibration, fmt: str, path: str | os.PathLike | None = None, **options
) -> str:
    r"""Render with :func:`export_calibration` and write atomically to ``path`` if given.

    Returns the text in every case.
    """
    text = export_calibration(calibration, fmt, **options)
    if path is not None:
        atomic_write_text(path, text)
    return text
