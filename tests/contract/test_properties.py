"""Property tests: generated garbage into the CSV reader and into `fit`.

Nothing but magfit's documented errors (MagfitError subclasses) and warnings may come out;
any other exception is a bug.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import magfit
from magfit.core.errors import MagfitError

SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def _accept(call):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return call()
        except MagfitError:
            return None


@SETTINGS
@given(st.binary(max_size=400))
def test_csv_reader_random_bytes(tmp_path, blob):
    path = tmp_path / "blob.csv"
    path.write_bytes(blob)
    _accept(lambda: magfit.read_csv(path))


cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.text(alphabet="abc,.-e+ \"'\t", max_size=6),
    st.just(""),
)


@SETTINGS
@given(
    header=st.lists(st.sampled_from(["t", "mx", "my", "mz", "ax", "x", "mx "]), max_size=6),
    rows=st.lists(st.lists(cell, min_size=0, max_size=7), max_size=12),
)
def test_csv_reader_structured_garbage(tmp_path, header, rows):
    text = ",".join(header) + "\n" + "\n".join(",".join(r) for r in rows)
    path = tmp_path / "g.csv"
    path.write_text(text)
    rec = _accept(lambda: magfit.read_csv(path))
    if rec is not None:
        assert rec.mag.ndim == 2 and rec.mag.shape[1] == 3
        assert np.isfinite(rec.mag).all()


arrays = hnp.arrays(
    dtype=np.float64,
    shape=hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=40),
    elements=st.floats(allow_nan=True, allow_infinity=True, width=64),
)


@SETTINGS
@given(arrays, st.sampled_from(["quadric", "A", "sphere"]))
def test_fit_garbage_arrays(data, method):
    cal = _accept(lambda: magfit.fit(data, method))
    if cal is not None:
        assert isinstance(cal, magfit.Calibration)
        if cal.success:
            assert (
                np.isfinite(cal.soft_iron_matrix).all() and np.linalg.det(cal.soft_iron_matrix) > 0
            )


@SETTINGS
@given(
    scale=st.sampled_from([1e-300, 1e-12, 1.0, 1e12, 1e300]),
    n=st.integers(0, 60),
    dup=st.integers(1, 30),
    seed=st.integers(0, 2**16),
    method=st.sampled_from(magfit.available_methods(include_aliases=True)),
)
def test_fit_extreme_magnitudes_and_duplicates(scale, n, dup, seed, method):
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(n, 3)) * scale
    y = np.repeat(y, dup, axis=0)
    cal = _accept(lambda: magfit.fit(y, method))
    if cal is not None and cal.success:
        assert np.isfinite(cal.hard_iron_offset).all()


@pytest.mark.parametrize("bad", [None, 3.0, [[1, 2, 3]], {"a": 1}, [["a", "b", "c"]] * 20])
def test_fit_rejects_non_arrays(bad):
    with pytest.raises(MagfitError):
        magfit.fit(bad)
