r"""The export format keys: plain data, so the command line can offer them cheaply.

:func:`magfit.outputs.export.export_calibration` writes each of them; the module imports
nothing, so ``magfit export --help`` lists the formats without loading the writers.
"""

from __future__ import annotations

__all__ = ["FORMATS"]

#: Export format keys, in the order the CLI lists them.
FORMATS = ("json", "c-header", "fusion", "ardupilot", "px4", "matlab", "ros")
