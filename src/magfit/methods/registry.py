r"""Method registry: every calibration method is registered here under a short key.

A method is a function ``func(problem: FitProblem, **options) -> Calibration`` plus a
:class:`MethodSpec` that says which options it takes (with defaults), how many samples it
needs and whether it needs full 3-D coverage. :func:`fit` is the single entry point: it
validates the input and options before any work, calls the method, then fills in the
fields every result shares (``method``, ``options``, ``n_samples``, ``residual_rms``,
coverage diagnostics) and marks reflections or non-finite results as failures.

Aliases (the paper's ``A``…``Dp``) map to a key with preset options.
"""

from __future__ import annotations

import importlib
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import DegenerateDataError, InputError, MagfitWarning
from magfit.core.numeric import calibrated_norms, centre_and_scatter
from magfit.core.recording import Recording, as_mag_array

__all__ = [
    "PLANAR_EXACT",
    "PLANAR_WARN",
    "FitProblem",
    "MethodSpec",
    "add_alias",
    "available",
    "describe",
    "fit",
    "planarity_index",
    "register",
    "resolve",
]

#: Planarity index below which data count as exactly planar (rounding-level thickness).
PLANAR_EXACT = 1e-6
#: Planarity index below which a full-matrix fit warns (``ALGORITHMS.md`` §2.4: 0.3 is
#: "warn", 0.1 "refuse 9-parameter fits"; magfit warns at 0.1 and leaves refusing to
#: ``auto`` because the paper's planar experiment must still be able to run every method).
PLANAR_WARN = 0.1


@dataclass
class FitProblem:
    r"""Validated input handed to a method function.

    Attributes
    ----------
    mag : ndarray, shape (N, 3)
        Raw magnetometer samples (finite, float64).
    field_strength : float
        Target magnitude ``F`` of the calibrated field (1.0 = normalised).
    unit : str or None
        Unit label of ``mag``.
    acc, gyr : ndarray, shape (N, 3), optional
        Accelerometer (specific force) and gyro samples on the same rows.
    t : ndarray, shape (N,), optional
        Time in seconds.
    inclination : float, optional
        Magnetic inclination (dip) in radians, positive down, when known.
    reference_magnitude : ndarray, shape (N,), optional
        Per-sample reference field magnitude ``|H_k|`` (spacecraft-style); ``None`` means
        the constant ``field_strength``.
    """

    mag: np.ndarray
    field_strength: float = 1.0
    unit: str | None = None
    acc: np.ndarray | None = None
    gyr: np.ndarray | None = None
    t: np.ndarray | None = None
    inclination: float | None = None
    reference_magnitude: np.ndarray | None = None

    _stats: tuple | None = field(default=None, repr=False)

    @property
    def n(self) -> int:
        return len(self.mag)

    def stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Sample mean (3,) and scatter matrix (3, 3) of ``mag``, computed once."""
        if self._stats is None:
            self._stats = centre_and_scatter(self.mag, keep_centred=True)
        return self._stats[0], self._stats[1]

    def centred_t(self) -> np.ndarray | None:
        """``(y − μ)ᵀ``, shape (3, N), when N is small enough to keep it; else ``None``."""
        self.stats()
        return self._stats[2]

    def precondition(self) -> tuple[np.ndarray, float]:
        r"""Centre ``μ`` and scale ``s`` (RMS of ``|y − μ|``) of §2.2, computed once."""
        mu, scatter = self.stats()
        return mu, float(np.sqrt(max(np.trace(scatter), 0.0) / self.n))


@dataclass(frozen=True)
class MethodSpec:
    """Description of a registered method."""

    key: str
    func: Callable[..., Calibration]
    summary: str
    defaults: dict = field(default_factory=dict)
    min_samples: int = 9
    full_matrix: bool = True
    paper: str = ""
    allow_planar: bool = False
    recovers: str = "ellipsoid"
    order_invariant: bool = True
    needs: tuple = ()


_METHODS: dict[str, MethodSpec] = {}
_ALIASES: dict[str, tuple[str, dict, str]] = {}


def register(
    key: str,
    *,
    summary: str,
    defaults: dict | None = None,
    min_samples: int = 9,
    full_matrix: bool = True,
    paper: str = "",
    allow_planar: bool = False,
    recovers: str = "ellipsoid",
    order_invariant: bool = True,
    needs: tuple = (),
) -> Callable[[Callable[..., Calibration]], Callable[..., Calibration]]:
    """Decorator that registers ``func(problem, **options) -> Calibration`` as ``key``.

    Parameters
    ----------
    key : str
        Short lowercase registry key.
    summary : str
        One line for ``magfit methods``.
    defaults : dict
        Every option the method accepts, with its default (types are checked).
    min_samples : int
        Fewer samples raise :class:`~magfit.core.errors.InputError`.
    full_matrix : bool
        Fits a full 3×3 matrix (warns on near-planar data).
    paper : str
        The paper's letter for this method, if any.
    allow_planar : bool
        Accept exactly planar data (otherwise :class:`~magfit.core.errors.DegenerateDataError`).
    recovers : {"ellipsoid", "diagonal", "sphere", "none"}
        What the method recovers exactly from noise-free data (used by the contract
        tests): any ellipsoid, axis-aligned ellipsoids, spheres only, or nothing by design
        (the paper's ill-posed Method D).
    order_invariant : bool
        Result independent of sample order (false for one-pass online estimators).
    needs : tuple of str
        Companion data the method requires, e.g. ``("acc",)``.
    """

    def decorator(func: Callable[..., Calibration]) -> Callable[..., Calibration]:
        if key in _METHODS or key in _ALIASES:
            raise RuntimeError(f"method {key!r} registered twice")
        _METHODS[key] = MethodSpec(
            key=key,
            func=func,
            summary=summary,
            defaults=dict(defaults or {}),
            min_samples=min_samples,
            full_matrix=full_matrix,
            paper=paper,
            allow_planar=allow_planar,
            recovers=recovers,
            order_invariant=order_invariant,
            needs=tuple(needs),
        )
        return func

    return decorator


def add_alias(alias: str, key: str, options: dict | None = None, summary: str = "") -> None:
    """Register ``alias`` for method ``key`` with preset ``options``."""
    if alias in _METHODS or alias in _ALIASES:
        raise RuntimeError(f"name {alias!r} registered twice")
    _ALIASES[alias] = (key, dict(options or {}), summary)


#: Where each built-in key and alias is registered: the module is imported on first use,
#: so one fit loads one method family (a test checks this table against the modules).
CATALOGUE: dict[str, str] = {
    "sphere": "sphere",
    "quadric": "quadric",
    "A": "quadric",
    "nls-full": "nls",
    "B": "nls",
    "nls-tri": "nls",
    "nls-sum": "nls",
    "D": "nls",
    "nls-sum-full": "nls",
    "Dp": "nls",
    "D'": "nls",
    "twostep": "twostep",
    "C": "twostep",
    "twostep-full": "twostep",
    "Cp": "twostep",
    "C'": "twostep",
    "nxp7": "nxp",
    "nxp10": "nxp",
    "li-griffiths": "ligriffiths",
    "magical": "magical",
    "ml": "ml",
    "robust-quadric": "robust",
    "aligned": "aligned",
    "auto": "auto",
    "minmax": "minmax",
    "swing": "minmax",
    "de": "de",
    "ekf": "online.ekf",
    "rls": "online.rls",
}


def _load(name: str | None = None) -> None:
    """Import the module that registers ``name`` (every built-in module when ``None``)."""
    modules = sorted(set(CATALOGUE.values())) if name is None else [CATALOGUE.get(name)]
    for module in modules:
        if module is not None:
            importlib.import_module(f"magfit.methods.{module}")


def resolve(name: str) -> tuple[MethodSpec, dict]:
    """Look up a key or alias; return the spec and the alias's preset options."""
    _load(name if isinstance(name, str) else None)
    if name in _METHODS:
        return _METHODS[name], {}
    if name in _ALIASES:
        key, preset, _ = _ALIASES[name]
        return _METHODS[key], dict(preset)
    valid = ", ".join(available(include_aliases=True))
    raise InputError(f"unknown method {name!r}; valid methods: {valid}")


def available(include_aliases: bool = False) -> list[str]:
    """Registered method keys (sorted), optionally followed by the aliases."""
    _load()
    names = sorted(_METHODS)
    if include_aliases:
        names += sorted(_ALIASES)
    return names


def describe() -> list[dict]:
    """One dictionary per key and alias: name, key, summary, options, min_samples."""
    _load()
    rows = []
    for key in sorted(_METHODS):
        spec = _METHODS[key]
        aliases = sorted(a for a, (k, _, _) in _ALIASES.items() if k == key)
        rows.append(
            {
                "name": key,
                "key": key,
                "alias_of": None,
                "aliases": aliases,
                "summary": spec.summary,
                "paper": spec.paper,
                "options": dict(spec.defaults),
                "min_samples": spec.min_samples,
            }
        )
    for alias in sorted(_ALIASES):
        key, preset, summary = _ALIASES[alias]
        spec = _METHODS[key]
        rows.append(
            {
                "name": alias,
                "key": key,
                "alias_of": key,
                "aliases": [],
                "summary": summary or spec.summary,
                "paper": spec.paper,
                "options": {**spec.defaults, **preset},
                "min_samples": spec.min_samples,
            }
        )
    return rows


def _check_options(spec: MethodSpec, options: dict) -> dict:
    merged = dict(spec.defaults)
    for name, value in options.items():
        if name not in spec.defaults:
            valid = ", ".join(sorted(spec.defaults)) or "none"
            raise InputError(f"method {spec.key!r} has no option {name!r}; valid options: {valid}")
        default = spec.defaults[name]
        if isinstance(default, bool):
            if not isinstance(value, (bool, np.bool_)):
                raise InputError(f"option {name!r} expects true or false, got {value!r}")
            value = bool(value)
        elif isinstance(default, (int, float)) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise InputError(f"option {name!r} expects a number, got {value!r}")
            if isinstance(default, int) and not float(value).is_integer():
                raise InputError(f"option {name!r} expects an integer, got {value!r}")
            value = type(default)(value)
        merged[name] = value
    return merged


def planarity_index(mag: np.ndarray, scatter: np.ndarray | None = None) -> float:
    r"""``sqrt(λ_min/λ_max)`` of the sample covariance (``ALGORITHMS.md`` §2.4).

    ≈ 1 for full-sphere coverage, → 0 for samples on one plane; 0 for identical samples.
    ``scatter`` (3, 3) may be passed when already known.
    """
    if scatter is None:
        scatter = centre_and_scatter(np.asarray(mag, dtype=float))[1]
    eig = np.linalg.eigvalsh(scatter)
    if eig[-1] <= 0:
        return 0.0
    return float(math.sqrt(max(eig[0], 0.0) / eig[-1]))


def _problem_from(data: Any, field_strength: float, unit: str | None, extras: dict) -> FitProblem:
    if isinstance(data, Recording):
        rec = data
    elif hasattr(data, "columns") and hasattr(data, "to_numpy"):
        from magfit.io.tables import recording_from_frame

        rec = recording_from_frame(data, unit=unit)
    else:
        rec = Recording(mag=as_mag_array(data))
    mag = as_mag_array(rec.mag)
    if not (
        isinstance(field_strength, (int, float, np.number)) and not isinstance(field_strength, bool)
    ):
        raise InputError(f"`field_strength` must be a positive number, got {field_strength!r}")
    if not (math.isfinite(float(field_strength)) and float(field_strength) > 0):
        raise InputError(f"`field_strength` must be a positive number, got {field_strength!r}")
    problem = FitProblem(
        mag=mag,
        field_strength=float(field_strength),
        unit=unit if unit is not None else rec.unit,
        acc=rec.acc,
        gyr=rec.gyr,
        t=rec.t,
    )
    for name, value in extras.items():
        if value is None:
            continue
        if name in ("acc", "gyr"):
            value = as_mag_array(value, name)
            if len(value) != len(mag):
                raise InputError(f"`{name}` has {len(value)} rows but `mag` has {len(mag)}")
        elif name == "reference_magnitude":
            value = np.asarray(value, dtype=float)
            if value.shape != (len(mag),) or not np.all(np.isfinite(value)) or np.any(value <= 0):
                raise InputError("`reference_magnitude` must be positive, finite, shape (N,)")
        elif name == "inclination":
            value = float(value)
        setattr(problem, name, value)
    return problem


def fit(
    data: Any,
    method: str = "quadric",
    *,
    field_strength: float = 1.0,
    unit: str | None = None,
    acc: Any = None,
    gyr: Any = None,
    inclination: float | None = None,
    reference_magnitude: Any = None,
    align: bool | str = False,
    **options: Any,
) -> Calibration:
    r"""Fit a calibration ``m = W (y − o)`` to raw magnetometer samples.

    Parameters
    ----------
    data : array_like, shape (N, 3), :class:`~magfit.Recording` or pandas.DataFrame
        Raw magnetometer samples (a recording also supplies ``acc``, ``gyr``, ``t``
        and its unit label).
    method : str
        Registry key or alias, see :func:`available` (default ``"quadric"``).
    field_strength : float
        Target magnitude of the calibrated field; 1.0 (default) normalises.
    unit : str, optional
        Unit label of the raw data, stored in the result and checked on apply.
    acc, gyr : array_like, shape (N, 3), optional
        Accelerometer (specific force) and gyro samples, for methods that use them.
    inclination : float, optional
        Known magnetic inclination in radians (positive down).
    reference_magnitude : array_like, shape (N,), optional
        Per-sample reference magnitude for methods that accept it (``twostep``).
    align : bool or {"auto", "acc", "gyro"}
        After the fit, rotate ``W`` into the accelerometer/gyro frame when the inertial
        data determine the rotation well (:func:`magfit.attitude.align.align_calibration`; frame
        ``"aligned"``); otherwise the frame is kept and ``message`` says why. ``True``
        means ``"auto"``. Default ``False``.
    **options
        Method options; unknown names raise :class:`~magfit.core.errors.InputError`.

    Returns
    -------
    Calibration
        ``success`` is ``False`` (with a ``message``) when the solver ran but produced no
        valid calibration (e.g. a hyperboloid, a reflection).

    Raises
    ------
    InputError
        Bad shapes, non-finite values, unknown method or option, too few samples.
    DegenerateDataError
        Data that cannot determine the model (identical samples, exactly planar data for
        a full-matrix method).

    Examples
    --------
    >>> import numpy as np, magfit
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(500, 3)); u /= np.linalg.norm(u, axis=1, keepdims=True)
    >>> raw = u @ np.diag([1.2, 0.9, 1.0]) + [10.0, -5.0, 3.0]
    >>> cal = magfit.fit(raw, "quadric")
    >>> np.round(cal.hard_iron_offset, 6)
    array([10., -5.,  3.])
    """
    spec, preset = resolve(method)
    merged = _check_options(spec, {**preset, **options})
    problem = _problem_from(
        data,
        field_strength,
        unit,
        {
            "acc": acc,
            "gyr": gyr,
            "inclination": inclination,
            "reference_magnitude": reference_magnitude,
        },
    )
    for name in spec.needs:
        if getattr(problem, name) is None:
            raise InputError(f"method {spec.key!r} needs `{name}` data (e.g. --{name}-columns)")
    if problem.n < spec.min_samples:
        raise InputError(
            f"method {spec.key!r} needs at least {spec.min_samples} samples, got {problem.n}"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        mu, scatter = problem.stats()
    peak = float(np.abs(mu).max()) + math.sqrt(abs(float(np.trace(scatter))) / problem.n)
    if not (np.isfinite(scatter).all() and peak < 1e100) or 0 < peak < 1e-100:
        raise InputError(
            f"magnetometer values reach {float(np.abs(problem.mag).max()):.3g}: outside the "
            "range magfit can fit (1e-100 to 1e100); rescale the data, e.g. record them in "
            "another unit"
        )
    kappa = planarity_index(problem.mag, scatter)
    spread = math.sqrt(max(float(np.trace(scatter)), 0.0) / problem.n)
    if spread <= 1e-12 * (float(np.abs(mu).max()) + 1e-300):
        raise DegenerateDataError("all samples are identical: nothing to fit")
    if not spec.allow_planar and kappa < PLANAR_EXACT:
        raise DegenerateDataError(
            f"samples lie on a plane (planarity index {kappa:.2g}): method {spec.key!r} "
            "cannot determine the out-of-plane parameters; rotate the sensor about a "
            "second axis"
        )
    if spec.full_matrix and kappa < PLANAR_WARN:
        warnings.warn(
            f"near-planar data (planarity index {kappa:.3f} < {PLANAR_WARN}): the out-of-plane "
            f"parameters of {spec.key!r} are poorly determined",
            MagfitWarning,
            stacklevel=2,
        )
    if align not in (False, True, "auto", "acc", "gyro"):
        raise InputError(f"`align` must be true, false, 'auto', 'acc' or 'gyro', got {align!r}")
    cal = spec.func(problem, **merged)
    cal = _finish(cal, spec, merged, problem, kappa, method)
    if align is not False and cal.success and "alignment" not in cal.diagnostics:
        from magfit.attitude.align import align_calibration

        cal = align_calibration(
            cal,
            problem.mag,
            acc=problem.acc,
            gyr=problem.gyr,
            t=problem.t,
            inclination=problem.inclination,
            source="auto" if align is True else align,
        )
    return cal


def _finish(
    cal: Calibration,
    spec: MethodSpec,
    options: dict,
    problem: FitProblem,
    kappa: float,
    requested: str,
) -> Calibration:
    cal.method = spec.key
    cal.options = dict(options)
    cal.n_samples = problem.n
    if cal.unit is None:
        cal.unit = problem.unit
    cal.diagnostics.setdefault("planarity_index", kappa)
    if requested != spec.key:
        cal.diagnostics.setdefault("alias", requested)
    finite = np.all(np.isfinite(cal.soft_iron_matrix)) and np.all(np.isfinite(cal.hard_iron_offset))
    if not finite:
        cal.success = False
        cal.message = cal.message or "solver returned non-finite parameters"
        cal.residual_rms = math.nan
        return cal
    det = float(np.linalg.det(cal.soft_iron_matrix))
    if cal.success and det <= 0:
        cal.success = False
        cal.message = (
            "soft-iron matrix is a reflection or singular (det W <= 0); check the axis "
            "order of the magnetometer columns"
        )
    if math.isnan(cal.residual_rms):
        res = calibrated_norms(problem.mag, cal.hard_iron_offset, cal.soft_iron_matrix)
        res -= cal.field_strength
        cal.residual_rms = float(np.sqrt(np.mean(res * res)))
    return cal
