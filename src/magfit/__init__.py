r"""magfit — three-axis magnetometer calibration and its effect on heading accuracy.

Model: ``m = W (y − o)`` with ``o`` = ``hard_iron_offset`` and ``W`` = ``soft_iron_matrix``.

>>> import magfit
>>> "quadric" in magfit.available_methods()
True
"""

from __future__ import annotations

from magfit.analysis.diagnostics import Quality, assess
from magfit.analysis.evaluate import Evaluation, evaluate
from magfit.attitude.field import earth_field
from magfit.core.calibration import Calibration
from magfit.core.errors import (
    DegenerateDataError,
    FormatVersionError,
    InputError,
    MagfitError,
    MagfitWarning,
    UnitMismatchError,
)
from magfit.core.recording import Recording
from magfit.core.version import __version__
from magfit.io.ros import read_rosbag
from magfit.io.tables import read_any, read_csv, write_csv
from magfit.io.ulog import read_ulog
from magfit.methods.fitting import fit
from magfit.methods.registry import available, describe
from magfit.outputs.export import export_calibration

#: Public names loaded on first use (importing them loads every method module).
_LAZY = {"EKFCalibrator": "methods.online.streaming", "RLSCalibrator": "methods.online.streaming"}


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
