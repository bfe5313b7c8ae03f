"""progress(): a tqdm bar on a terminal, the iterable itself otherwise."""

from __future__ import annotations

import io
import sys

import pytest

from magfit.core.progress import progress, progress_enabled


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Broken(io.StringIO):
    def isatty(self) -> bool:
        raise ValueError("I/O operation on closed file")


def test_disabled_returns_the_iterable_itself():
    items = [1, 2, 3]
    assert progress(items, enabled=False) is items
    gen = (i for i in range(3))
    assert progress(gen, total=3, desc="x", enabled=False) is gen


def test_auto_follows_the_terminal(monkeypatch):
    pytest.importorskip("tqdm")
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert not progress_enabled()
    items = [1, 2]
    assert progress(items) is items  # not a terminal: no bar
    assert progress_enabled(None, stream=_Tty())
    assert not progress_enabled(None, stream=_Broken())
    assert progress_enabled(True)


def test_bar_goes_to_stderr_only(monkeypatch, capsys):
    pytest.importorskip("tqdm")
    fake = _Tty()
    monkeypatch.setattr(sys, "stderr", fake)
    out = list(progress(range(5), desc="demo", enabled=None, leave=True))
    assert out == [0, 1, 2, 3, 4]
    assert "demo" in fake.getvalue() and "5/5" in fake.getvalue()
    assert capsys.readouterr().out == ""


def test_without_tqdm_it_is_a_no_op(monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm -> ImportError
    items = [1]
    assert not progress_enabled(True)
    assert progress(items, enabled=True) is items
