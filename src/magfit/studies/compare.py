r"""Method comparison on real recordings: the paper's Table 2 for your own data.

:func:`compare` fits every requested calibration method on one calibration recording and
evaluates each result on one or more test recordings that carry a reference orientation
(motion capture). It adds a ``"before"`` row (raw data, no calibration) and, when the test
files carry the device's own per-row offset estimate, a ``"device"`` row (e.g. Android's
``TYPE_MAGNETIC_FIELD_UNCALIBRATED`` bias columns). Failed fits stay in the result with
``success = False`` and their message; they are never dropped.

Metrics per test file (docs/theory.md §5, via :func:`magfit.analysis.evaluate.evaluate`):

* ``heading_rmse_deg`` — tilt from the accelerometer, field from the calibration,
  azimuth of the body forward axis (H1), against the reference heading (H3); the paper's
  metric. RMSE after removing the circular-mean offset (H4).
* ``azimuth_rmse_deg`` — the calibrated field rotated into the world frame with the
  reference quaternion, azimuth of its horizontal part; isolates the magnetometer
  calibration from accelerometer errors (walking, vibration).
* ``field_spread_pct`` — s.d. of ``|m_k|`` over its mean, percent, in the evaluated window.
  It needs no reference, so it is also reported for recordings without one; those also
  get the heading's circular mean and s.d. and its total turn (``heading_mean_deg``,
  ``heading_sd_deg``, ``heading_turn_deg``) to check against a described motion, and
  ``None`` for the RMSEs.

Design ([proposed], docs/contracts.md, ``compare --json``): the calibration is
fitted with ``field_strength = 1`` (heading uses only the direction, docs/theory.md
§2.3); ``fit_range`` selects the fit window of the calibration file and ``test_range``
the evaluation window of every test file, so one recording can provide both (BROAD's
attached-magnet trials). Accelerometer data of the calibration file are multiplied by
``gravity_sign`` before fitting so that methods using them receive specific force.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from magfit.analysis.evaluate import MAX_FORWARD_PITCH_DEG, evaluate
from magfit.attitude.heading import forward_vector, tilt_compensated_heading
from magfit.attitude.static import static_mask
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError, MagfitError
from magfit.core.progress import progress
from magfit.core.recording import Recording, parse_range
from magfit.io.tables import parse_columns, read_any
from magfit.methods.fitting import fit
from magfit.methods.registry import available, describe, resolve

__all__ = [
    "BEFORE",
    "DEVICE",
    "SLOW_METHODS",
    "ComparisonResult",
    "MethodResult",
    "TestResult",
    "compare",
    "default_methods",
    "format_table",
]

#: Name of the uncalibrated row.
BEFORE = "before"
#: Name of the row that applies the device's own per-row offsets.
DEVICE = "device"
#: Registered keys left out of the default method list (slow global search).
SLOW_METHODS = ("de",)


@dataclass
class TestResult:
    r"""One method evaluated on one test recording.

    Attributes
    ----------
    path : str
        The test recording.
    n_samples : int
        Samples that entered the heading statistics (0 when not evaluated).
    heading_rmse_deg, azimuth_rmse_deg, heading_offset_deg : float or None
        Degrees; ``None`` when the fit failed or the file has no reference orientation.
    field_spread_pct : float or None
        s.d. of ``|m_k|`` over its mean in the evaluated window, percent.
    heading_mean_deg, heading_sd_deg, heading_turn_deg : float or None
        Files without a reference only: the tilt-compensated heading's circular mean and
        circular standard deviation, and its total turn (unwrapped last minus first sample;
        −720 for two counter-clockwise turns seen from above), degrees.
    message : str
        Why a value is missing, if one is.
    """

    path: str
    n_samples: int = 0
    heading_rmse_deg: float | None = None
    azimuth_rmse_deg: float | None = None
    heading_offset_deg: float | None = None
    field_spread_pct: float | None = None
    heading_mean_deg: float | None = None
    heading_sd_deg: float | None = None
    heading_turn_deg: float | None = None
    message: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dictionary (``None`` for missing values)."""
        return {
            "path": self.path,
            "n_samples": self.n_samples,
            "heading_rmse_deg": _finite_or_none(self.heading_rmse_deg),
            "azimuth_rmse_deg": _finite_or_none(self.azimuth_rmse_deg),
            "heading_offset_deg": _finite_or_none(self.heading_offset_deg),
            "field_spread_pct": _finite_or_none(self.field_spread_pct),
            "heading_mean_deg": _finite_or_none(self.heading_mean_deg),
            "heading_sd_deg": _finite_or_none(self.heading_sd_deg),
            "heading_turn_deg": _finite_or_none(self.heading_turn_deg),
            "message": self.message,
        }


@dataclass
class MethodResult:
    r"""One row of the comparison: a method (or ``before``/``device``) on every test.

    Attributes
    ----------
    method : str
        The name as requested (registry key, alias such as ``"A"``, ``"before"`` or
        ``"device"``).
    key : str or None
        Registry key behind ``method`` (``None`` for ``before``/``device``).
    success : bool
        The fit ran and produced a valid calibration.
    fit_time_s : float or None
        Wall-clock time of the fit, seconds (``None`` for ``before``/``device``).
    message : str
        The solver's or the error's message.
    tests : list of TestResult
        One entry per test recording, in the order given.
    calibration : Calibration or None
        The fitted calibration.
    warnings : list of str
        Warnings raised during the fit (near-planar data, ill-conditioning …).
    aliases : list of str
        Paper aliases that name the same method with the same options.
    """

    method: str
    key: str | None
    success: bool
    fit_time_s: float | None
    message: str = ""
    tests: list[TestResult] = field(default_factory=list)
    calibration: Calibration | None = None
    warnings: list[str] = field(default_factory=list)
    aliases: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        """``method`` followed by its same-option aliases, e.g. ``"twostep (C)"``."""
        return f"{self.method} ({', '.join(self.aliases)})" if self.aliases else self.method

    def to_dict(self) -> dict:
        """JSON-ready dictionary, keys per docs/contracts.md plus extras."""
        cal = self.calibration
        return {
            "method": self.method,
            "key": self.key,
            "aliases": list(self.aliases),
            "success": bool(self.success),
            "fit_time_s": _finite_or_none(self.fit_time_s),
            "message": self.message,
            "warnings": list(self.warnings),
            "n_fit_samples": None if cal is None else int(cal.n_samples),
            "tests": [t.to_dict() for t in self.tests],
        }


@dataclass
class ComparisonResult:
    r"""All rows of a comparison plus the settings that produced them.

    Attributes
    ----------
    calib : str
        The calibration recording.
    tests : list of str
        The test recordings.
    results : list of MethodResult
        ``before`` first, then ``device`` (when requested), then the methods in order.
    options : dict
        world, forward, fit_range, test_range, static_only, gravity_sign, unit, …
    n_fit_samples : int
        Samples of the calibration window.
    """

    calib: str
    tests: list[str]
    results: list[MethodResult]
    options: dict = field(default_factory=dict)
    n_fit_samples: int = 0

    def __getitem__(self, method: str) -> MethodResult:
        for r in self.results:
            if r.method == method:
                return r
        names = ", ".join(r.method for r in self.results)
        raise KeyError(f"no result for method {method!r}; have: {names}")

    def to_dict(self) -> dict:
        """``{"calib", "tests", "options", "n_fit_samples", "results": [...]}``."""
        opts = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.options.items()}
        return {
            "calib": self.calib,
            "tests": list(self.tests),
            "options": opts,
            "n_fit_samples": int(self.n_fit_samples),
            "results": [r.to_dict() for r in self.results],
        }

    def table(self, metric: str = "both") -> str:
        """The human-readable table, see :func:`format_table`."""
        return format_table(self, metric=metric)


def _finite_or_none(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _signature(row: dict) -> tuple[str, str]:
    """What a ``describe()`` row fits: its registry key and its full option set."""
    return row["key"], json.dumps(row["options"], sort_keys=True, default=str)


def _preferred(name: str) -> tuple[bool, str]:
    """Sort key that prefers plain spellings (``Cp`` before ``C'``)."""
    return (not name.isalnum(), name)


def default_methods() -> list[str]:
    r"""Every registered key except :data:`SLOW_METHODS`, plus one name for every alias
    whose preset options differ from its key's defaults (e.g. ``A`` = the paper's raw-data
    quadric, ``Cp`` for ``Cp``/``C'``).

    Names that fit the same key with the same options are fitted once; the others are
    listed as that row's ``aliases`` in the result.
    """

    rows = describe()
    names = [k for k in available() if k not in SLOW_METHODS]
    seen = {_signature(r) for r in rows if r["name"] in names}
    aliases = sorted(
        (r for r in rows if r["alias_of"] is not None and r["key"] not in SLOW_METHODS),
        key=lambda r: _preferred(r["name"]),
    )
    for row in aliases:
        sig = _signature(row)
        if sig not in seen:
            seen.add(sig)
            names.append(row["name"])
    return names


def _same_option_aliases(name: str, requested: Sequence[str]) -> list[str]:
    """Other names (not requested themselves) that fit what ``name`` fits."""

    rows = describe()
    this = next((r for r in rows if r["name"] == name), None)
    if this is None:
        return []
    sig = _signature(this)
    same = [r["name"] for r in rows if r["name"] != name and _signature(r) == sig]
    return sorted((n for n in same if n not in requested), key=_preferred)


def _as_recording(data: Any, unit: str | None, what: str) -> tuple[Recording, str]:
    if isinstance(data, Recording):
        rec = data if unit is None or data.unit == unit else replace(data, unit=unit)
        return rec, data.source or what
    if isinstance(data, (str, os.PathLike)):
        return read_any(data, unit=unit), str(data)
    raise InputError(f"`{what}` must be a path or a Recording, got {type(data).__name__}")


def _heading_track_stats(mag: np.ndarray, rec: Recording, eval_opts: dict) -> tuple:
    """Circular mean, circular s.d. and turn (unwrapped last − first) of the heading, deg.

    Samples whose forward axis is steeper than ``MAX_FORWARD_PITCH_DEG`` (by the
    accelerometer) are left out, and with ``static_only`` the non-static ones.
    """

    if rec.acc is None or len(mag) < 2:
        return None, None, None
    psi = np.atleast_1d(
        tilt_compensated_heading(
            mag, rec.acc, forward=eval_opts["forward"], gravity_sign=eval_opts["gravity_sign"]
        )
    )
    # heading is undefined near a vertical forward axis (docs/theory.md §5.1): leave out
    # samples whose forward axis is more than MAX_FORWARD_PITCH_DEG from the horizontal
    fwd = forward_vector(eval_opts["forward"])
    with np.errstate(invalid="ignore", divide="ignore"):
        down = rec.acc / np.linalg.norm(rec.acc, axis=1, keepdims=True)
    keep = np.isfinite(psi) & (np.abs(down @ fwd) < math.sin(math.radians(MAX_FORWARD_PITCH_DEG)))
    if eval_opts["static_only"]:
        keep &= static_mask(rec)
    psi = psi[keep]
    if psi.size < 2:
        return None, None, None
    unwrapped = np.unwrap(psi)
    s, c = float(np.mean(np.sin(psi))), float(np.mean(np.cos(psi)))
    resultant = min(math.hypot(s, c), 1.0)
    sd = math.degrees(math.sqrt(-2.0 * math.log(resultant))) if resultant > 0 else math.inf
    turn = math.degrees(float(unwrapped[-1] - unwrapped[0]))
    return math.degrees(math.atan2(s, c)), sd, turn


def _evaluate_one(
    cal: Calibration | None, rec: Recording, path: str, eval_opts: dict
) -> TestResult:

    out = TestResult(path=path)
    try:
        ev = evaluate(cal, rec, **eval_opts)
    except MagfitError as exc:
        out.message = str(exc)
        return out
    out.n_samples = int(ev.n_samples)
    out.heading_rmse_deg = _finite_or_none(ev.heading_rmse_deg)
    out.azimuth_rmse_deg = _finite_or_none(ev.azimuth_rmse_deg)
    out.heading_offset_deg = _finite_or_none(ev.heading_offset_deg)
    if ev.magnitude_mean > 0:
        out.field_spread_pct = 100.0 * ev.magnitude_std / ev.magnitude_mean
    if rec.quat is None:
        out.message = "no reference orientation (qw,qx,qy,qz) in this file"
        mag = rec.mag if cal is None else cal.apply(rec.mag, unit=rec.unit)
        out.heading_mean_deg, out.heading_sd_deg, out.heading_turn_deg = _heading_track_stats(
            mag, rec, eval_opts
        )
    return out


def compare(
    calib: str | os.PathLike | Recording,
    tests: Sequence[str | os.PathLike | Recording],
    methods: Sequence[str] | str | None = None,
    *,
    world: str = "enu",
    forward: str = "x",
    fit_range: str | tuple | None = None,
    test_range: str | tuple | None = None,
    static_only: bool = False,
    gravity_sign: float = 1.0,
    baseline_offset_columns: Sequence[str] | str | None = None,
    unit: str | None = None,
    field_strength: float = 1.0,
    show_progress: bool | None = None,
) -> ComparisonResult:
    r"""Fit each method on ``calib`` and evaluate it on every recording in ``tests``.

    Parameters
    ----------
    calib : path or Recording
        Calibration recording (no reference needed).
    tests : sequence of path or Recording
        Test recordings; heading errors need ``qw,qx,qy,qz`` (and use ``ref_valid``).
    methods : sequence of str or "M1,M2,...", optional
        Registry keys or aliases; default :func:`default_methods`.
    world : {"enu", "ned"}
        World frame of the reference quaternions.
    forward : {"x", "y", "z"}
        Body axis whose azimuth is the heading (``"y"`` for phones).
    fit_range, test_range : "A:B" or (A, B), optional
        Seconds of the ``t`` column (start inclusive, end exclusive) used for the fit
        (calibration file) and for the evaluation (every test file).
    static_only : bool
        Evaluate only quasi-static test samples (:func:`magfit.attitude.static.static_mask`,
        the detector of ``auto`` and the inertial alignment).
    gravity_sign : float
        +1 when the accelerometer reports specific force, −1 when it reports gravity.
    baseline_offset_columns : three column names or "X,Y,Z", optional
        Per-row offsets of the device's own calibration in the test files; adds a
        ``"device"`` row evaluated on ``mag − offsets``.
    unit : str, optional
        Unit label of the magnetometer data (all files).
    field_strength : float
        Target ``|m|`` of the fits (heading does not depend on it).
    show_progress : bool, optional
        Progress bar over the methods; default: only on a terminal.

    Returns
    -------
    ComparisonResult

    Raises
    ------
    InputError
        Unknown method name, bad range, missing files or columns, bad ``world``,
        ``forward`` or ``gravity_sign``. Errors of one method's fit are not raised: they
        become that row's ``success = False`` and ``message``.
    """

    if world not in ("enu", "ned"):
        raise InputError(f"`world` must be 'enu' or 'ned', got {world!r}")
    if forward not in ("x", "y", "z"):
        raise InputError(f"`forward` must be 'x', 'y' or 'z', got {forward!r}")
    if gravity_sign not in (1, -1, 1.0, -1.0):
        raise InputError(f"`gravity_sign` must be +1 or -1, got {gravity_sign!r}")
    if isinstance(tests, (str, os.PathLike, Recording)):
        tests = [tests]
    if len(tests) == 0:
        raise InputError("`tests` needs at least one test recording")
    if methods is None:
        names = default_methods()
    else:
        names = (
            [m.strip() for m in methods.split(",")] if isinstance(methods, str) else list(methods)
        )
        if not names or not all(names):
            raise InputError(f"`methods` must be non-empty names, got {methods!r}")
    for name in names:
        resolve(name)  # unknown names fail here, before any work
    offsets_cols = parse_columns(baseline_offset_columns, 3, "baseline offset columns")
    fit_bounds = parse_range(fit_range)
    test_bounds = parse_range(test_range)

    calib_rec, calib_name = _as_recording(calib, unit, "calib")
    fit_rec = calib_rec.time_slice(fit_bounds)
    if fit_rec.acc is not None and gravity_sign < 0:
        fit_rec = replace(fit_rec, acc=-fit_rec.acc)

    test_recs: list[tuple[Recording, str]] = []
    for i, item in enumerate(tests):
        rec, name = _as_recording(item, unit, f"tests[{i}]")
        rec = rec.time_slice(test_bounds)
        if offsets_cols is not None:
            missing = [c for c in offsets_cols if c not in rec.extra]
            if missing:
                raise InputError(f"{name}: missing baseline offset column(s) {', '.join(missing)}")
        test_recs.append((rec, name))

    eval_opts = {
        "world": world,
        "forward": forward,
        "static_only": static_only,
        "gravity_sign": float(gravity_sign),
    }
    rows: list[MethodResult] = []
    before = MethodResult(method=BEFORE, key=None, success=True, fit_time_s=None)
    before.tests = [_evaluate_one(None, rec, n, eval_opts) for rec, n in test_recs]
    rows.append(before)
    if offsets_cols is not None:
        device = MethodResult(
            method=DEVICE,
            key=None,
            success=True,
            fit_time_s=None,
            message="per-row offsets " + ",".join(offsets_cols),
        )
        for rec, n in test_recs:
            off = np.column_stack([rec.extra[c] for c in offsets_cols])
            if not np.all(np.isfinite(off)):
                raise InputError(f"{n}: non-finite values in the baseline offset columns")
            corrected = replace(rec, mag=rec.mag - off)
            device.tests.append(_evaluate_one(None, corrected, n, eval_opts))
        rows.append(device)

    for name in progress(names, total=len(names), desc="compare", enabled=show_progress):
        spec, _ = resolve(name)
        row = MethodResult(method=name, key=spec.key, success=False, fit_time_s=None, aliases=[])
        row.aliases = _same_option_aliases(name, names)
        cal, row.fit_time_s, row.message, row.warnings = _fit_one(fit_rec, name, field_strength)
        row.calibration = cal
        row.success = cal is not None and bool(cal.success)
        if cal is not None and not row.message:
            row.message = cal.message
        for rec, n in test_recs:
            if not row.success:
                row.tests.append(TestResult(path=n, message="fit failed"))
                continue
            row.tests.append(_evaluate_one(cal, rec, n, eval_opts))
        rows.append(row)

    options = {
        "methods": names,
        "world": world,
        "forward": forward,
        "fit_range": fit_bounds,
        "test_range": test_bounds,
        "static_only": bool(static_only),
        "gravity_sign": float(gravity_sign),
        "baseline_offset_columns": offsets_cols,
        "unit": calib_rec.unit,
        "field_strength": float(field_strength),
    }
    return ComparisonResult(
        calib=calib_name,
        tests=[n for _, n in test_recs],
        results=rows,
        options=options,
        n_fit_samples=len(fit_rec),
    )


def _fit_one(
    rec: Recording, name: str, field_strength: float
) -> tuple[Calibration | None, float, str, list[str]]:

    caught: list[str] = []
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        try:
            cal = fit(rec, name, field_strength=field_strength)
            message = ""
        except MagfitError as exc:
            cal, message = None, f"{type(exc).__name__}: {exc}"
        except Exception as exc:
            # A crash inside one method must not hide the other rows; it is reported
            # as that row's failure, with the exception type, never dropped.
            cal, message = None, f"internal error: {type(exc).__name__}: {exc}"
    elapsed = time.perf_counter() - start
    for w in record:
        text = str(w.message)
        if text not in caught:
            caught.append(text)
    return cal, elapsed, message, caught


def _fmt(value: float | None, width: int, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return f"{'-':>{width}}"
    return f"{value:>{width}.{digits}f}"


def format_table(result: ComparisonResult, metric: str = "both") -> str:
    r"""Plain-text table of a :class:`ComparisonResult`.

    One row per method; for each test file ``T1``, ``T2`` … the heading RMSE and the
    azimuth RMSE in degrees (``metric="heading"`` or ``"azimuth"`` keeps one), then
    ``ok`` and the fit time. Files without a reference show the field spread (%), the
    heading's circular mean and s.d. and its total turn instead.
    Failed fits are listed under the table with their messages.

    Parameters
    ----------
    result : ComparisonResult
    metric : {"both", "heading", "azimuth"}

    Returns
    -------
    str
    """
    if metric not in ("both", "heading", "azimuth"):
        raise InputError(f"`metric` must be 'both', 'heading' or 'azimuth', got {metric!r}")
    rows = result.results
    has_ref = [
        any(r.tests[i].heading_rmse_deg is not None for r in rows) for i in range(len(result.tests))
    ]
    label_w = max(6, *(len(r.label) for r in rows))
    cols: list[tuple[str, int, int]] = []  # (header, test index, which)
    for i, ref in enumerate(has_ref):
        if not ref:
            cols.append((f"T{i + 1} |m|%", i, 2))
            cols.append((f"T{i + 1} mean", i, 5))
            cols.append((f"T{i + 1} sd", i, 3))
            cols.append((f"T{i + 1} turn", i, 4))
            continue
        if metric in ("both", "heading"):
            cols.append((f"T{i + 1} head", i, 0))
        if metric in ("both", "azimuth"):
            cols.append((f"T{i + 1} azim", i, 1))
    widths = [max(8, len(h)) for h, _, _ in cols]
    header = f"{'method':<{label_w}}  " + "  ".join(
        f"{h:>{w}}" for (h, _, _), w in zip(cols, widths, strict=True)
    )
    header += f"  {'ok':>3}  {'fit s':>7}"
    lines = [
        f"calibration: {result.calib} ({result.n_fit_samples} samples"
        + (
            f", t {_range_str(result.options.get('fit_range'))}"
            if result.options.get("fit_range")
            else ""
        )
        + ")",
    ]
    for i, path in enumerate(result.tests):
        lines.append(f"T{i + 1}: {path}")
    if result.options.get("test_range"):
        lines.append(f"test window: t {_range_str(result.options['test_range'])}")
    if any(has_ref):
        lines.append(
            "RMSE in degrees: head = tilt-compensated heading, azim = azimuth with reference tilt"
        )
    if not all(has_ref):
        lines.append(
            "no reference: |m|% = s.d. of |m| over its mean; heading (deg): mean and sd = "
            "circular mean and s.d., turn = last minus first unwrapped value"
        )
    lines += ["", header, "-" * len(header)]
    for r in rows:
        cells = []
        for (_, i, which), w in zip(cols, widths, strict=True):
            t = r.tests[i]
            value = (
                t.heading_rmse_deg,
                t.azimuth_rmse_deg,
                t.field_spread_pct,
                t.heading_sd_deg,
                t.heading_turn_deg,
                t.heading_mean_deg,
            )[which]
            cells.append(_fmt(value, w, 1 if which in (4, 5) else 2))
        ok = "yes" if r.success else "NO"
        if r.key is None:
            ok = ""
        fit_s = "" if r.fit_time_s is None else f"{r.fit_time_s:.3f}"
        lines.append(f"{r.label:<{label_w}}  " + "  ".join(cells) + f"  {ok:>3}  {fit_s:>7}")
    failed = [r for r in rows if not r.success]
    if failed:
        lines += ["", "failed fits:"]
        lines += [f"  {r.label}: {r.message or 'success = false'}" for r in failed]
    notes = [r for r in rows if r.success and r.warnings]
    if notes:
        lines += ["", "warnings:"]
        for r in notes:
            lines += [f"  {r.label}: {w}" for w in r.warnings]
    return "\n".join(lines)


def _range_str(bounds: tuple | None) -> str:
    if not bounds:
        return ""
    return f"{bounds[0]:g}:{bounds[1]:g} s"
