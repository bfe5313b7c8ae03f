r"""Writing output files: one mechanism for every writer of magfit.

:func:`atomic_write_bytes` (or, for content written piece by piece,
:func:`atomic_open`) is the only way magfit writes a file. Its rules
(docs/inputs.md "Outputs"):

* ``"-"`` is standard output.
* A target that resolves to an *input* of the running command (declared with
  :func:`protect_inputs`; compared by resolved path and :func:`os.path.samefile`) is
  refused with :class:`~magfit.core.errors.InputError`, before anything is written.
* A regular file (or a symlink to one) is replaced atomically through a temporary file in
  the same folder: it appears whole or not at all, also on Ctrl-C. An existing file keeps
  its permission bits; a new one gets ``0o666`` minus the umask.
* A non-regular target (character device, FIFO, socket, or a symlink to one) is written
  in place and never replaced by a rename.

:func:`message_text` is the one way text from outside (file names, cells) is quoted in
a message: one line, control and non-ASCII characters escaped, at most ~80 characters.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import stat
import sys
import tempfile
import unicodedata
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from magfit.core.errors import InputError

__all__ = [
    "STDIO",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_not_input",
    "message_text",
    "protect_inputs",
]

#: The file name that stands for standard input (as an input) or output (as ``-o``).
STDIO = "-"

_PROTECTED: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar(
    "magfit_protected_inputs", default=()
)


def message_text(value: object, limit: int = 80, *, ascii_only: bool = False) -> str:
    r"""``value`` as text fit for a one-line message.

    Parameters
    ----------
    value : object
        A file name, a cell, any text from outside.
    limit : int
        Characters kept before ``...`` is appended.
    ascii_only : bool
        Escape every non-ASCII character too (for generated files).

    Returns
    -------
    str
        One line: control, format and line/paragraph-separator characters (Unicode
        categories C*, Zl, Zp) are written as Python escapes (``\n``, ``\x1b``,
        ``\u2028``), so the result cannot break a line or move a terminal's cursor.

    Examples
    --------
    >>> message_text("a\nb"), message_text("x" * 100, 5), message_text("é", ascii_only=True)
    ('a\\nb', 'xxxxx...', '\\xe9')
    """
    text = str(value)
    cut = len(text) > limit
    out = []
    for ch in text[:limit]:
        code = ord(ch)
        if 32 <= code < 127:
            out.append(ch)
        elif (
            code < 128
            or ascii_only
            or unicodedata.category(ch)[0] == "C"
            or (unicodedata.category(ch) in ("Zl", "Zp"))
        ):
            out.append(ch.encode("unicode_escape").decode("ascii"))
        else:
            out.append(ch)
    return "".join(out) + ("..." if cut else "")


@contextlib.contextmanager
def protect_inputs(paths: Iterable[str | os.PathLike | None]) -> Iterator[None]:
    r"""Within the block, :func:`atomic_write_bytes` refuses to write any of ``paths``.

    Parameters
    ----------
    paths : iterable of path-like or None
        The inputs of the running command (``None`` and ``"-"`` are skipped).
    """
    names = tuple(os.fspath(p) for p in paths if p is not None and os.fspath(p) != STDIO)
    token = _PROTECTED.set(_PROTECTED.get() + names)
    try:
        yield
    finally:
        _PROTECTED.reset(token)


def _same_file(a: str, b: str) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_not_input(path: str | os.PathLike) -> None:
    r"""Raise :class:`InputError` when ``path`` is an input protected by :func:`protect_inputs`."""
    target = os.fspath(path)
    if target == STDIO:
        return
    for name in _PROTECTED.get():
        if _same_file(target, name):
            raise InputError(
                f"output {message_text(target)} is the input {message_text(name)}: refusing to "
                "overwrite an input; choose another -o"
            )


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    r"""Write ``data`` to ``path`` by the rules of this module.

    Parameters
    ----------
    path : str or os.PathLike
        Target; ``"-"`` is standard output.
    data : bytes
        The whole content.

    Raises
    ------
    InputError
        ``path`` is an input of the command, or cannot be written; no partial file is left.
    """
    with atomic_open(path) as handle:
        handle.write(data)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike) -> Iterator[BinaryIO]:
    r"""A binary handle whose content replaces ``path`` when the block ends normally.

    The rules of :func:`atomic_write_bytes`, for content written piece by piece (a
    stream recorded as it arrives): a regular file appears whole when the block ends,
    and not at all when it ends with an exception (Ctrl-C included); ``"-"`` is standard
    output and a device or FIFO is written in place.

    Raises
    ------
    InputError
        ``path`` is an input of the command, or cannot be written; no partial file is left.
    """
    check_not_input(path)
    if os.fspath(path) == STDIO:
        out = getattr(sys.stdout, "buffer", None)
        if out is None:
            yield _TextSink(sys.stdout)
            return
        sys.stdout.flush()
        yield out
        out.flush()
        return
    shown = message_text(os.fspath(path))
    try:
        info = os.stat(path)
    except FileNotFoundError:
        info = None
    except OSError as exc:
        raise InputError(f"cannot write {shown}: {exc.strerror or exc}") from None
    if info is not None and stat.S_ISDIR(info.st_mode):
        raise InputError(f"cannot write {shown}: it is a folder")
    if info is not None and not stat.S_ISREG(info.st_mode):
        try:
            handle = open(path, "wb")  # device, FIFO: written in place, never replaced
        except OSError as exc:
            raise InputError(f"cannot write {shown}: {exc.strerror or exc}") from None
        try:
            with handle:
                yield handle
        except OSError as exc:
            raise InputError(f"cannot write {shown}: {exc.strerror or exc}") from None
        return
    target = Path(os.path.realpath(path)) if info is not None else Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if info is not None:
        mode = stat.S_IMODE(info.st_mode)
    else:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write {shown}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise InputError(f"cannot write {shown}: {exc.strerror or exc}") from None
        raise


class _TextSink:
    """A binary ``write`` onto a text stream (standard output replaced by a test)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, data: bytes) -> int:
        self._stream.write(data.decode("utf-8"))
        return len(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    r"""Write UTF-8 ``text`` by the rules of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))
