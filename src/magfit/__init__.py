r"""magfit — three-axis magnetometer calibration and its effect on heading accuracy.

Model: ``m = W (y − o)`` with ``o`` = ``hard_iron_offset`` and ``W`` = ``soft_iron_matrix``.

>>> import magfit
>>> "quadric" in magfit.available_methods()
True
"""

from __future__ import annotations

from .errors import (
    DegenerateDataError,
    FormatVersionError,
    InputError,
    MagfitError,
    MagfitWarning,
    UnitMismatchError,
)
from .io import read_csv, write_csv
from .model import Calibration
from .recording import Recording
from .registry import available, describe, fit

__version__ = "0.1.0"


def available_methods(include_aliases: bool = False) -> list[str]:
    """Registry keys of every calibration method (and their aliases when asked)."""
    return available(include_aliases=include_aliases)


__all__ = [
    "Calibration",
    "DegenerateDataError",
    "FormatVersionError",
    "InputError",
    "MagfitError",
    "MagfitWarning",
    "Recording",
    "UnitMismatchError",
    "__version__",
    "available_methods",
    "describe",
    "fit",
    "read_csv",
    "write_csv",
]
