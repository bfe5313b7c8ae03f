"""Readers and writers of recordings: CSV tables, ROS bags, PX4 ULog, the known datasets.

The names are those of :mod:`magfit.io.tables` (declared once, in its ``__all__``).
"""

from magfit.io import tables as _tables
from magfit.io.tables import *  # noqa: F403 - re-exports exactly tables.__all__

__all__ = list(_tables.__all__)
