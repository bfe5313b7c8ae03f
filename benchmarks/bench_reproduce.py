"""Wall time of ``magfit reproduce --quick`` and of the default run (one JSON document).

Each measurement runs the real command line in a fresh interpreter
(``python -m magfit.cli.main reproduce ... --json``), so it includes start-up, imports and the
process pool. Budgets (magfit issue 4): ``--quick`` ≤ 30 s, the default run ≤ 5 min on a
2-core machine.

* ``quick``: median over ``--rounds`` runs of ``reproduce --quick``.
* ``default``: by default a documented fraction — ``reproduce --runs 2`` (2 of the default
  10 runs, i.e. one round of the 2-process pool) — extrapolated to 10 runs as
  ``startup + 5 · (t(2 runs) − startup)``; ``--full`` times the whole default run instead.
* ``startup`` (the baseline measured in the same run): median wall time of
  ``python -c "import magfit.studies.reproduce, magfit.cli.main"``.

Run: ``python benchmarks/bench_reproduce.py [--rounds 3] [--full]``. The machine is shared
and noisy: compare medians, and the CPU seconds next to them.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

DEFAULT_RUNS = 10
BUDGET_QUICK_S = 30.0
BUDGET_DEFAULT_S = 300.0


def _timed(args: list[str]) -> tuple[float, float]:
    """Wall and child CPU seconds of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, env={**os.environ})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _median(args: list[str], rounds: int) -> dict:
    walls, cpus = zip(*(_timed(args) for _ in range(rounds)), strict=True)
    return {
        "median_s": statistics.median(walls),
        "min_s": min(walls),
        "cpu_median_s": statistics.median(cpus),
        "rounds": rounds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help="repetitions of --quick")
    parser.add_argument("--full", action="store_true", help="time the whole default run")
    args = parser.parse_args()
    py = sys.executable
    cli = [py, "-m", "magfit.cli.main", "reproduce", "--json", "--seed", "0"]
    startup = _median([py, "-c", "import magfit.studies.reproduce, magfit.cli.main"], 3)
    quick = _median([*cli, "--quick"], args.rounds)
    if args.full:
        default = _median(cli, 1)
        estimate = default["median_s"]
        how = "measured: the whole default run"
    else:
        default = _median([*cli, "--runs", "2"], 1)
        base = startup["median_s"]
        estimate = base + (DEFAULT_RUNS / 2) * (default["median_s"] - base)
        how = "extrapolated from --runs 2: startup + 5 * (t(2 runs) - startup)"
    doc = {
        "benchmark": "reproduce",
        "cpu_count": os.cpu_count(),
        "startup": startup,
        "quick": {
            **quick,
            "budget_s": BUDGET_QUICK_S,
            "ratio_to_budget": quick["median_s"] / BUDGET_QUICK_S,
            "ratio_to_startup": quick["median_s"] / startup["median_s"],
        },
        "default": {
            **default,
            "estimate_s": estimate,
            "how": how,
            "budget_s": BUDGET_DEFAULT_S,
            "ratio_to_budget": estimate / BUDGET_DEFAULT_S,
        },
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
