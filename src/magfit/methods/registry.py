r"""Method registry: every calibration method is registered here under a short key.

A method is a function ``func(problem: FitProblem, *, <options>) -> Calibration`` plus a
:class:`MethodSpec` that declares its options (:class:`~magfit.methods.options.Option`:
type, default, choices, bounds, unit), how many samples it needs and whether it needs
full 3-D coverage. The function's options are keyword-only parameters without defaults:
the declaration is the one place a default is written, and :func:`register` checks that
the two agree. :func:`magfit.fit` (in :mod:`magfit.methods.fitting`) is the entry point.

Aliases (the paper's ``A``…``Dp``) map to a key with preset options. Built-in modules are
imported on first use, from :data:`CATALOGUE`.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from magfit.core.calibration import Calibration, InvalidCalibrationError
from magfit.core.errors import InputError
from magfit.methods.options import Option, markdown_table, validate

__all__ = [
    "CATALOGUE",
    "FIT_KEYWORDS",
    "MethodSpec",
    "add_alias",
    "available",
    "call",
    "check_options",
    "describe",
    "option_tables",
    "register",
    "resolve",
    "run",
    "spec",
]

#: Keywords of :func:`magfit.fit` itself: no method option may take one of these names,
#: so a method option can never shadow (or be shadowed by) an argument of ``fit``.
FIT_KEYWORDS = frozenset(
    {
        "data",
        "method",
        "field_strength",
        "unit",
        "acc",
        "gyr",
        "t",
        "inclination",
        "reference_magnitude",
        "align",
        "options",
    }
)


@dataclass(frozen=True)
class MethodSpec:
    r"""Description of a registered method; :func:`register` sets every field.

    Attributes
    ----------
    key : str
        Short lowercase registry key.
    func : callable
        ``func(problem, *, <options>) -> Calibration``.
    summary : str
        One line for ``magfit methods``.
    options : tuple of Option
        Every option the method accepts.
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
    handles_align : bool
        The method reads ``problem.align`` and decides on the alignment itself (``auto``,
        ``aligned``), instead of :func:`magfit.fit` aligning its result afterwards.
    """

    key: str
    func: Callable[..., Calibration]
    summary: str
    options: tuple[Option, ...] = ()
    min_samples: int = 9
    full_matrix: bool = True
    paper: str = ""
    allow_planar: bool = False
    recovers: str = "ellipsoid"
    order_invariant: bool = True
    needs: tuple = ()
    handles_align: bool = False

    @property
    def defaults(self) -> dict:
        """Every declared option with its default, in declaration order."""
        return {opt.name: opt.default for opt in self.options}


_METHODS: dict[str, MethodSpec] = {}
_ALIASES: dict[str, tuple[str, dict, str]] = {}


def register(
    key: str, *, summary: str, options: Iterable[Option] = (), **traits: Any
) -> Callable[[Callable[..., Calibration]], Callable[..., Calibration]]:
    """Decorator that registers ``func(problem, *, <options>) -> Calibration`` as ``key``.

    Parameters
    ----------
    key : str
        Short lowercase registry key.
    summary : str
        One line for ``magfit methods``.
    options : iterable of Option
        Every option the method accepts. The function must take exactly these names as
        keyword-only parameters without defaults, and none may be a keyword of
        :func:`magfit.fit` (:data:`FIT_KEYWORDS`).
    **traits
        The other fields of :class:`MethodSpec` (``min_samples``, ``paper``, ``needs``,
        ...), each defaulting to the dataclass's default; an unknown name is a TypeError.
    """
    declared = tuple(options)
    if "needs" in traits:
        traits["needs"] = tuple(traits["needs"])

    def decorator(func: Callable[..., Calibration]) -> Callable[..., Calibration]:
        if key in _METHODS or key in _ALIASES:
            raise RuntimeError(f"method {key!r} registered twice")
        _check_signature(key, func, declared)
        _METHODS[key] = MethodSpec(key=key, func=func, summary=summary, options=declared, **traits)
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


def _check_signature(key: str, func: Callable, declared: tuple[Option, ...]) -> None:
    names = [opt.name for opt in declared]
    if len(set(names)) != len(names):
        raise RuntimeError(f"method {key!r} declares an option twice")
    clash = FIT_KEYWORDS.intersection(names)
    if clash:
        raise RuntimeError(f"method {key!r}: option {sorted(clash)[0]!r} is a keyword of fit()")
    params = list(inspect.signature(func).parameters.values())[1:]
    kw = [p for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY]
    if len(kw) != len(params) or [p.name for p in kw] != names:
        raise RuntimeError(
            f"method {key!r}: the function's keyword-only parameters {[p.name for p in kw]} "
            f"must be the declared options {names}, in order"
        )
    if any(p.default is not inspect.Parameter.empty for p in kw):
        raise RuntimeError(f"method {key!r}: defaults belong in the declarations, not in def")


def spec(name: str) -> MethodSpec:
    """The :class:`MethodSpec` of a key or alias."""
    return resolve(name)[0]


def check_options(spec: MethodSpec, options: dict) -> dict:
    """Validate ``options`` against ``spec``'s declarations; return every option's value."""
    return validate(spec.options, options, spec.key)


def run(name: str, problem, **options) -> Calibration:
    """Call method ``name`` on an already validated ``problem`` with validated options.

    For methods that build on other methods (``auto``, ``ml``'s start, the EKF's warm
    start): no input checks are repeated and the result is not post-processed.
    """
    found, preset = resolve(name)
    return call(found, problem, check_options(found, {**preset, **options}))


def call(found: MethodSpec, problem, options: dict) -> Calibration:
    """Run ``found``'s function with validated ``options``; the result's ``method`` is
    ``found.key`` when the function left it empty.

    A result the method marked successful but that is no calibration (a reflection, a
    singular or non-finite matrix: :class:`~magfit.core.calibration.InvalidCalibrationError`)
    comes back as a failed result instead of an exception.
    """
    try:
        cal = found.func(problem, **options)
    except InvalidCalibrationError as exc:
        cal = exc.failed()
    if not cal.method:  # named here, so that a caller inside a method can tell (auto)
        cal.method = found.key
    return cal


def option_tables() -> str:
    """Markdown: one option table per registered key (aliases list their presets)."""
    _load()
    out = []
    for key in sorted(_METHODS):
        found = _METHODS[key]
        out.append(f"### `{key}`\n\n{found.summary}.\n")
        aliases = sorted(a for a, (k, _, _) in _ALIASES.items() if k == key)
        for alias in aliases:
            preset = _ALIASES[alias][1]
            text = ", ".join(f"`{k}={v}`" for k, v in preset.items()) or "no presets"
            out.append(f"Alias `{alias}`: {text}.\n")
        out.append(markdown_table(found.options) if found.options else "No options.")
        out.append("")
    return "\n".join(out)
