"""Start-up time of the command line against ``python -c "import numpy, scipy.linalg"``.

Median wall time (fresh processes, compiled bytecode, interleaved so that load changes hit
every command alike) of

* ``python -c "import numpy, scipy.linalg"`` (the reference),
* ``magfit --help``, ``magfit methods``,
* ``magfit fit FILE.csv`` on a 2,300-row recording (``magfit simulate paper-cb``'s
  calibration set, written to a temporary folder),

with the ratios to the reference and the targets of docs/performance.md (≤ 0.5×,
≤ 1.0×, ≤ 1.2×). Also whether ``magfit fit FILE.csv`` imports pandas (from
``python -X importtime``).

Run: ``python benchmarks/bench_startup.py [--repeat R]`` (prints one JSON document).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

TARGETS = {"help": 0.5, "methods": 1.0, "fit_csv": 1.2}


def magfit_command() -> list[str]:
    """``python -m magfit``.

    Not the ``magfit`` console script: pymavlink installs a ``magfit.py`` next to it in
    the same ``bin`` folder, which the script would import instead of the package.
    """
    return [sys.executable, "-m", "magfit"]


def run_once(cmd: list[str], cwd: str) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def imported_modules(cmd: list[str], cwd: str) -> set[str]:
    """Top-level packages a command imports (``python -X importtime`` on its module)."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", *cmd[1:]],
        cwd=cwd,
        check=True,
        capture_output=True,
        text=True,
    )
    names = set()
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            name = line.rsplit("|", 1)[1].strip()
            names.add(name.split(".")[0])
    return names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15, help="runs per command (median)")
    args = parser.parse_args()
    magfit = magfit_command()
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [*magfit, "simulate", "paper-cb", "-o", "demo"],
            cwd=tmp,
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        csv = os.path.join(tmp, "demo_calib.csv")
        with open(csv) as fh:
            rows = sum(1 for _ in fh) - 1
        commands = {
            "reference": [sys.executable, "-c", "import numpy, scipy.linalg"],
            "help": [*magfit, "--help"],
            "methods": [*magfit, "methods"],
            "fit_csv": [*magfit, "fit", csv, "-o", os.path.join(tmp, "cal.json")],
        }
        for cmd in commands.values():  # warm the bytecode and the file cache
            run_once(cmd, tmp)
        times: dict[str, list[float]] = {name: [] for name in commands}
        for _ in range(args.repeat):
            for name, cmd in commands.items():
                times[name].append(run_once(cmd, tmp))
        fit_imports = imported_modules(commands["fit_csv"], tmp)
    medians = {name: statistics.median(t) for name, t in times.items()}
    ref = medians["reference"]
    doc = {
        "benchmark": "startup",
        "repeat": args.repeat,
        "csv_rows": rows,
        "median_s": medians,
        "ratio_to_reference": {k: medians[k] / ref for k in TARGETS},
        "targets": TARGETS,
        "meets_targets": {k: medians[k] / ref <= v for k, v in TARGETS.items()},
        "fit_csv_imports_pandas": "pandas" in fit_imports,
        "fit_csv_imports_matplotlib": "matplotlib" in fit_imports,
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
