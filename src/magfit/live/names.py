r"""The line format names: plain data, so the command line can offer them cheaply.

:mod:`magfit.live.formats` decodes each of them; this module imports nothing, so
``magfit live --help`` lists the formats without loading numpy.
"""

from __future__ import annotations

__all__ = ["LINE_FORMATS"]

#: Line format names, in the order detection prefers them (docs/live.md "Line formats").
LINE_FORMATS = ("raw", "uni", "json", "kv", "csv")
