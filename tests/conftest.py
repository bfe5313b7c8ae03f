"""Shared fixtures: the real recordings in ../shared/data and synthetic data."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


def _data_dir() -> Path | None:
    env = os.environ.get("MAGFIT_DATA")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [
        here.parents[1].parent / "shared" / "data",
        Path.cwd().parent / "shared" / "data",
    ]
    for c in candidates:
        if c.is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """Folder of the real recordings (``MAGFIT_DATA`` or ``../shared/data``)."""
    d = _data_dir()
    if d is None:
        pytest.skip("real recordings not found: set MAGFIT_DATA or place ../shared/data")
    return d
