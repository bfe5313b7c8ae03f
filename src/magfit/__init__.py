r"""magfit — three-axis magnetometer calibration and its effect on heading accuracy.

Model: ``m = W (y − o)`` with ``o`` = ``hard_iron_offset`` and ``W`` = ``soft_iron_matrix``.

>>> import magfit
>>> "quadric" in magfit.available_methods()
True
"""

from __future__ import annotations

from .diagnostics import Quality, assess
from .errors import (
    DegenerateDataError,
    FormatVersionError,
    InputError,
    MagfitError,
    MagfitWarning,
    UnitMismatchError,
)
from .evaluate import Evaluation, evaluate
from .export import export_calibration
from .field import earth_field
from .io import read_any, read_csv, write_csv
from .io_ros import read_rosbag
from .io_ulog import read_ulog
from .model import Calibration
from .recording import Recording
from .registry import available, describe, fit

__version__ = "0.1.0"


#: Public names loaded on first use (importing them loads every method module).
_LAZY = {"EKFCalibrator": "online", "RLSCalibrator": "online"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'magfit' has no attribute {name!r}")


def available_methods(include_aliases: bool = False) -> list[str]:
    """Registry keys of every calibration method (and their aliases when asked)."""
    return available(include_aliases=include_aliases)


__all__ = [
    "Calibration",
    "DegenerateDataError",
    "EKFCalibrator",
    "Evaluation",
    "FormatVersionError",
    "InputError",
    "MagfitError",
    "MagfitWarning",
    "Quality",
    "RLSCalibrator",
    "Recording",
    "UnitMismatchError",
    "__version__",
    "assess",
    "available_methods",
    "describe",
    "earth_field",
    "evaluate",
    "export_calibration",
    "fit",
    "read_any",
    "read_csv",
    "read_rosbag",
    "read_ulog",
    "write_csv",
]
