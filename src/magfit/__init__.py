r"""magfit — three-axis magnetometer calibration and its effect on heading accuracy.

Model: ``m = W (y − o)`` with ``o`` = ``hard_iron_offset`` and ``W`` = ``soft_iron_matrix``.

This module is the facade: it names the public API and loads each part on first use, so
``import magfit`` (and every command) pays only for what it uses. The package layout is
described in docs/architecture.md.

>>> import magfit
>>> "quadric" in magfit.available_methods()
True
"""

from __future__ import annotations

import importlib
from typing import Any

from magfit.core.errors import (
    DegenerateDataError,
    FormatVersionError,
    InputError,
    MagfitError,
    MagfitWarning,
    UnitMismatchError,
)
from magfit.core.version import __version__

#: Public name → the module that defines it (imported when the name is first used).
_PUBLIC = {
    "Calibration": "magfit.core.calibration",
    "Recording": "magfit.core.recording",
    "Interference": "magfit.core.interference",
    "Quality": "magfit.analysis.diagnostics",
    "assess": "magfit.analysis.diagnostics",
    "Evaluation": "magfit.analysis.evaluate",
    "evaluate": "magfit.analysis.evaluate",
    "export_calibration": "magfit.outputs.export",
    "earth_field": "magfit.attitude.field",
    "detect_orientation": "magfit.attitude.orientation",
    "oriented_calibration": "magfit.attitude.orientation",
    "read_any": "magfit.io.tables",
    "read_csv": "magfit.io.tables",
    "write_csv": "magfit.io.tables",
    "read_rosbag": "magfit.io.ros",
    "read_ulog": "magfit.io.ulog",
    "read_dataflash": "magfit.io.dataflash",
    "read_instances": "magfit.io.tables",
    "fit": "magfit.methods.fitting",
    "available": "magfit.methods.registry",
    "describe": "magfit.methods.registry",
    "EKFCalibrator": "magfit.methods.online.ekf",
    "RLSCalibrator": "magfit.methods.online.rls",
    "batch": "magfit.batch",  # a subpackage: magfit.batch.run(paths, ...) -> DataFrame
}


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'magfit' has no attribute {name!r}")
    imported = importlib.import_module(module)
    value = imported if module == f"{__name__}.{name}" else getattr(imported, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))


def available_methods(include_aliases: bool = False) -> list[str]:
    """Registry keys of every calibration method (and their aliases when asked)."""
    return __getattr__("available")(include_aliases=include_aliases)


__all__ = [
    "Calibration",
    "DegenerateDataError",
    "EKFCalibrator",
    "Evaluation",
    "FormatVersionError",
    "InputError",
    "Interference",
    "MagfitError",
    "MagfitWarning",
    "Quality",
    "RLSCalibrator",
    "Recording",
    "UnitMismatchError",
    "__version__",
    "assess",
    "available_methods",
    "batch",
    "describe",
    "detect_orientation",
    "earth_field",
    "evaluate",
    "export_calibration",
    "fit",
    "oriented_calibration",
    "read_any",
    "read_csv",
    "read_dataflash",
    "read_instances",
    "read_rosbag",
    "read_ulog",
    "write_csv",
]
