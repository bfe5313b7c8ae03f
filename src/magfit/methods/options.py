r"""Method options as data: each method declares its options once, here is how.

An :class:`Option` holds everything about one option — type, default, choices, bounds and
what its unit means. :func:`validate` checks a user's options against a method's
declarations before any work is done, and :func:`markdown_table` renders the declarations
for the documentation (``docs/methods.md`` is generated from them, and a test keeps it up
to date). A method function takes its options as keyword-only parameters without
defaults, so the default exists in one place only: the declaration.

One name means one thing in every method. The shared options are built by the helpers at
the bottom of this module (:func:`tol`, :func:`max_nfev`, :func:`max_iter`, :func:`noise`,
:func:`f_scale`), so that, say, ``noise`` is always the per-axis noise σ in raw units.

>>> opt = Option("gating", False, bool, "drop samples whose direction cell is full")
>>> validate((opt,), {"gating": True}, "rls")
{'gating': True}
>>> validate((opt,), {"gate": True}, "rls")
Traceback (most recent call last):
...
magfit.core.errors.InputError: method 'rls' has no option 'gate'; valid options: gating
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from magfit.core.errors import InputError

__all__ = [
    "Option",
    "f_scale",
    "markdown_table",
    "max_iter",
    "max_nfev",
    "noise",
    "tol",
    "validate",
]

_KINDS = (bool, int, float, str)


@dataclass(frozen=True)
class Option:
    r"""Declaration of one method option.

    Parameters
    ----------
    name : str
        Option name, as given to :func:`magfit.fit` or ``--option NAME=VALUE``.
    default : bool, int, float, str or None
        Value used when the option is not given (``None`` only with ``nullable``).
    kind : {bool, int, float, str}
        Type of the value. An ``int`` option accepts integral numbers; a ``float`` option
        accepts any real number (and is stored as float).
    doc : str
        One line: what the option does.
    choices : tuple of str, optional
        The valid values of a ``str`` option.
    low, high : float, optional
        Bounds of a numeric option.
    low_open, high_open : bool
        Whether ``low`` / ``high`` are excluded (default: included).
    unit : str
        What one unit of the value means (e.g. ``"fraction of F"``, ``"σ"``, ``"samples"``).
    nullable : bool
        Whether ``None`` (JSON ``null``) is a valid value; its meaning goes in ``doc``.
    check : callable, optional
        Extra check ``check(value) -> str | None`` returning an error text, for values
        that depend on the registry (e.g. a base method's key).
    """

    name: str
    default: Any
    kind: type
    doc: str
    choices: tuple[str, ...] | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    nullable: bool = False
    check: Callable[[Any], str | None] | None = None

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise TypeError(f"option {self.name!r}: kind must be one of bool, int, float, str")
        if self.choices is not None and self.kind is not str:
            raise TypeError(f"option {self.name!r}: choices need kind str")
        if self.default is None and not self.nullable:
            raise TypeError(f"option {self.name!r}: default None needs nullable=True")
        if self.default is not None and self.coerce(self.default) != self.default:
            raise TypeError(f"option {self.name!r}: invalid default {self.default!r}")

    def domain(self) -> str:
        """The valid values in words, e.g. ``"one of trf, dogbox"`` or ``"a number > 0"``."""
        if self.kind is bool:
            text = "true or false"
        elif self.choices is not None:
            text = "one of " + ", ".join(self.choices)
        elif self.kind is str:
            text = "a string"
        else:
            text = "an integer" if self.kind is int else "a number"
            parts = []
            if self.low is not None:
                parts.append(f"{'>' if self.low_open else '>='} {self.low:g}")
            if self.high is not None:
                parts.append(f"{'<' if self.high_open else '<='} {self.high:g}")
            if parts:
                text += " " + " and ".join(parts)
        return text + (" or null" if self.nullable else "")

    def checked(self, value: Any, owner: str) -> Any:
        """``value`` in the option's type; :class:`InputError` naming ``owner`` if it is invalid.

        Parameters
        ----------
        value : object
            The value given.
        owner : str
            Who takes the option, for the message (e.g. ``"method 'rls'"``).
        """
        try:
            return self.coerce(value)
        except ValueError:
            raise InputError(
                f"option {self.name!r} of {owner} must be {self.domain()}, got {value!r}"
            ) from None

    def coerce(self, value: Any) -> Any:
        """Return ``value`` converted to the option's type; raise ``ValueError`` if invalid."""
        if value is None:
            if self.nullable:
                return None
            raise ValueError
        if self.kind is bool:
            if isinstance(value, (bool, np.bool_)):
                return bool(value)
            raise ValueError
        if self.kind is str:
            if not isinstance(value, str) or (
                self.choices is not None and value not in self.choices
            ):
                raise ValueError
            return value
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
            raise ValueError
        number = float(value)
        if not math.isfinite(number):
            raise ValueError
        if self.kind is int:
            if not number.is_integer():
                raise ValueError
            out: int | float = int(number)
        else:
            out = number
        if self.low is not None and (number < self.low or (self.low_open and number == self.low)):
            raise ValueError
        if self.high is not None and (
            number > self.high or (self.high_open and number == self.high)
        ):
            raise ValueError
        return out


def validate(declared: Iterable[Option], given: Mapping[str, Any], method: str) -> dict:
    """Merge ``given`` into the declared defaults, checking every value first.

    Parameters
    ----------
    declared : iterable of Option
        The method's declarations.
    given : mapping
        Option values from the user (and an alias's presets).
    method : str
        Method key, for the messages.

    Returns
    -------
    dict
        Every declared option, in declaration order, with its validated value.

    Raises
    ------
    InputError
        An unknown name (with the list of valid names) or an invalid value (with the
        valid values).
    """
    options = {opt.name: opt for opt in declared}
    for name in given:
        if name not in options:
            valid = ", ".join(sorted(options)) or "none"
            raise InputError(f"method {method!r} has no option {name!r}; valid options: {valid}")
    merged = {}
    for name, opt in options.items():
        if name not in given:
            merged[name] = opt.default
            continue
        merged[name] = opt.checked(given[name], f"method {method!r}")
        if opt.check is not None:
            problem = opt.check(merged[name])
            if problem:
                raise InputError(f"option {name!r} of method {method!r}: {problem}")
    return merged


def markdown_table(declared: Iterable[Option]) -> str:
    """The declarations as a Markdown table: name, default, valid values, unit, meaning."""
    rows = ["| option | default | valid values | unit | meaning |", "|---|---|---|---|---|"]
    for opt in declared:
        default = "null" if opt.default is None else opt.default
        if isinstance(default, bool):
            default = str(default).lower()
        rows.append(
            f"| `{opt.name}` | `{default}` | {opt.domain()} | {opt.unit or '—'} | {opt.doc} |"
        )
    return "\n".join(rows)


# ----------------------------------------------------------------- shared declarations
def tol(default: float) -> Option:
    """``tol``: the solver's convergence tolerance (``ftol = xtol = gtol``), relative."""
    return Option(
        "tol",
        default,
        float,
        "convergence tolerance of the solver",
        low=0,
        low_open=True,
        unit="relative",
    )


def max_nfev(default: int) -> Option:
    """``max_nfev``: the most residual evaluations a ``least_squares`` solve may take."""
    return Option(
        "max_nfev",
        default,
        int,
        "maximum number of residual evaluations",
        low=1,
        unit="evaluations",
    )


def max_iter(default: int) -> Option:
    """``max_iter``: the most outer iterations (passes of an alternating or reweighted fit)."""
    return Option(
        "max_iter", default, int, "maximum number of outer iterations", low=1, unit="iterations"
    )


def noise(default: float | None, doc: str) -> Option:
    """``noise``: the per-axis magnetometer noise σ in raw units; ``null`` = estimate it."""
    return Option(
        "noise", default, float, doc, low=0, low_open=True, unit="raw units (σ)", nullable=True
    )


def f_scale(default: float) -> Option:
    """``f_scale``: the robust loss's soft margin, as a fraction of the field strength F."""
    return Option(
        "f_scale",
        default,
        float,
        "soft margin of the robust loss",
        low=0,
        low_open=True,
        unit="fraction of F",
    )
