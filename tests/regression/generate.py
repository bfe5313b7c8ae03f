"""Write ``baseline.json``: every method's result on the regression cases.

Run ``python tests/regression/generate.py`` only when a numerical change is intended, and
say so in the commit message; the test compares against this file to 1e-9 relative.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

import magfit  # noqa: E402
from conftest import _data_dir  # noqa: E402
from regression import cases  # noqa: E402


def main() -> None:
    out: dict = {}
    methods = magfit.available_methods(include_aliases=True)
    inputs = {name: cases.simulated(name) for name, *_ in cases.SIMULATED}
    root = _data_dir()
    if root is None:
        raise SystemExit("the real recordings are needed: set MAGFIT_DATA")
    inputs[cases.REAL[0]] = cases.real(root)
    for name, rec in inputs.items():
        out[name] = {m: cases.result(rec, m) for m in methods}
    path = HERE / "baseline.json"
    path.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path} ({len(methods)} methods × {len(inputs)} inputs)")


if __name__ == "__main__":
    main()
