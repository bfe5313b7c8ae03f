r"""The export format keys: plain data, so the command line can offer them cheaply.

:func:`magfit.outputs.export.export_calibration` writes each of them; the module imports
nothing, so ``magfit export --help`` lists the formats without loading the writers.
"""

from __future__ import annotations

__all__ = ["FORMATS", "FUSION_VERSIONS"]

#: Export format keys, in the order the CLI lists them.
FORMATS = ("json", "c-header", "fusion", "ardupilot", "px4", "matlab", "ros", "ros-madgwick")
#: x-io Fusion versions the ``fusion`` export targets: "1.2" (and later) applies
#: ``S (u − h)``, "1.0" and "1.1" apply ``S u − h``.
FUSION_VERSIONS = ("1.2", "1.1", "1.0")
