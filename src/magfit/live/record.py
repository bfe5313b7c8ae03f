r"""``--record FILE.csv``: the accepted stream as a magfit CSV, written as it arrives.

The file has the default columns of docs/contracts.md ("Data files"): ``t`` when the
device sends a time stamp, ``mx,my,mz``, then ``ax,ay,az`` and ``gx,gy,gz`` when the
stream has them, every number with 17 significant digits (a float64 read back is the
same number), so ``magfit fit FILE.csv`` fits exactly the samples the live session
accepted. The file is written through :func:`magfit.core.files.atomic_open`: it appears
whole when the session ends, also after Ctrl-C, and not at all when the session fails.
A ``.gz`` name compresses it.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import os
from typing import Any

import numpy as np

from magfit.core.files import atomic_open
from magfit.io.tables import DEFAULT_COLUMNS
from magfit.live.formats import Samples

__all__ = ["Recorder"]


class Recorder:
    r"""Append blocks of samples to a CSV file that appears when :meth:`close` succeeds.

    Parameters
    ----------
    path : str or os.PathLike
        The target (``.gz``: gzip-compressed).

    Raises
    ------
    InputError
        The target is an input of the command or cannot be written.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = path
        self.n = 0
        self._stack = contextlib.ExitStack()
        handle: Any = self._stack.enter_context(atomic_open(path))
        if str(path).endswith(".gz"):
            handle = self._stack.enter_context(gzip.GzipFile(fileobj=handle, mode="wb", mtime=0))
        self._handle = handle
        self._layout: tuple[bool, bool, bool] | None = None

    def add(self, block: Samples) -> None:
        r"""Write ``block`` (the first block fixes the columns)."""
        if len(block) == 0:
            return
        layout = (block.t is not None, block.acc is not None, block.gyr is not None)
        if self._layout is None:
            self._layout = layout
            names = [
                *(DEFAULT_COLUMNS["t"] if layout[0] else ()),
                *DEFAULT_COLUMNS["mag"],
                *(DEFAULT_COLUMNS["acc"] if layout[1] else ()),
                *(DEFAULT_COLUMNS["gyr"] if layout[2] else ()),
            ]
            self._handle.write((",".join(names) + "\n").encode("ascii"))
        if layout != self._layout:
            return  # the engine refuses such blocks too
        parts = [block.t[:, None]] if layout[0] else []
        parts.append(block.mag)
        parts += [a for a, on in ((block.acc, layout[1]), (block.gyr, layout[2])) if on]
        text = io.StringIO()
        np.savetxt(text, np.hstack(parts), fmt="%.17g", delimiter=",")
        self._handle.write(text.getvalue().encode("ascii"))
        self.n += len(block)

    def close(self) -> None:
        r"""Finish the file (it appears now, whole)."""
        self._stack.close()

    def abort(self, exc: BaseException) -> None:
        r"""Drop the file: nothing is written."""
        self._stack.__exit__(type(exc), exc, exc.__traceback__)
