"""io.csvread: the line limit against a brute-force oracle, and the Limits checks."""

from __future__ import annotations

import io
import random

import pytest

import magfit.io.csvread as csvread
from magfit.core.errors import InputError
from magfit.io.csvread import Limits, open_csv


@pytest.mark.parametrize("block", [7, 50, 4 << 20])
def test_line_limit_matches_brute_force(monkeypatch, block):
    monkeypatch.setattr(csvread, "_BLOCK", block)
    rng = random.Random(block)
    for _ in range(300):
        limit = rng.randint(4, 40)
        lines = [b"x" * rng.randint(0, 2 * limit) for _ in range(rng.randint(1, 30))]
        data = b"\n".join(lines) + (b"\n" if rng.random() < 0.5 else b"")
        expect = max(len(line) for line in lines) > limit
        reader = csvread._Capped(io.BytesIO(data), None, "f", Limits(max_line_bytes=limit))
        refused = False
        try:
            while reader.read(rng.randint(1, 50)):
                pass
        except InputError:
            refused = True
        assert refused == expect, (limit, [len(line) for line in lines])


@pytest.mark.parametrize(
    "kwargs", [{"max_rows": 0}, {"max_bytes": -1}, {"chunk_rows": 1.5}, {"max_gzip_ratio": 0.5}]
)
def test_limits_are_validated(kwargs):
    with pytest.raises(InputError, match="Limits"):
        Limits(**kwargs)


def test_header_checks(tmp_path):
    for text, match in [
        ("", "is empty"),
        ("1,2,3\n4,5,6\n", "no header row"),
        ("t,,mz\n", "empty column name"),
        ('t,"mx\n', "unclosed quote"),
        ("t\rmx\r", "carriage return"),
    ]:
        path = tmp_path / "h.csv"
        path.write_text(text, newline="")
        with pytest.raises(InputError, match=match), open_csv(path) as stream:
            stream.header()
