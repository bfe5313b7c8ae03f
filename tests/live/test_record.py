"""--record: a magfit CSV of the accepted samples, exact numbers, atomic."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

import magfit
from magfit.core.errors import InputError
from magfit.core.files import protect_inputs
from magfit.live.formats import Samples
from magfit.live.record import Recorder


def test_columns_follow_the_stream_and_numbers_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    mag, acc, t = rng.normal(size=(50, 3)) * 1e3, rng.normal(size=(50, 3)), np.arange(50) / 3
    path = tmp_path / "r.csv"
    rec = Recorder(path)
    rec.add(Samples(mag[:20], acc=acc[:20], t=t[:20]))
    rec.add(Samples(mag[20:], acc=acc[20:], t=t[20:]))
    rec.add(Samples(mag[:5]))  # another layout: the engine refused it too
    assert not path.exists()  # appears at the end only
    rec.close()
    assert path.read_text().splitlines()[0] == "t,mx,my,mz,ax,ay,az"
    back = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(back, np.c_[t, mag, acc])  # 17 digits: the same floats
    assert rec.n == 50
    read = magfit.read_csv(path)
    np.testing.assert_array_equal(read.mag, mag)


def test_gzip_and_abort(tmp_path):
    path = tmp_path / "r.csv.gz"
    rec = Recorder(path)
    rec.add(Samples(np.ones((3, 3))))
    rec.close()
    assert gzip.decompress(path.read_bytes()).decode().splitlines() == ["mx,my,mz"] + ["1,1,1"] * 3
    other = tmp_path / "o.csv"
    rec = Recorder(other)
    rec.add(Samples(np.ones((3, 3))))
    rec.abort(RuntimeError("the session failed"))
    assert not other.exists() and not list(tmp_path.glob(".o.csv*"))


def test_an_input_is_refused(tmp_path):
    path = tmp_path / "in.csv"
    path.write_text("x")
    with protect_inputs([path]), pytest.raises(InputError, match="input"):
        Recorder(path)
    assert path.read_text() == "x"
