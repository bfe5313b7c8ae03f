"""Messages per second of magfit's DataFlash parser against pymavlink's ``DFReader``.

The log is the one the tests write (tests/helpers.py, ``write_dataflash``: ``PARM``, then
per step two ``IMU``, ``CTUN``, ``BAT``, ``RCOU`` and two ``MAG``), about ``--messages``
messages long. Both read the message types that ``parse_dataflash`` keeps:

* ``dfparse``: ``magfit.io.dfparse.scan_dataflash(path, names)`` (columns decoded);
* ``dfreader``: ``DFReader_binary(path).recv_match(type=names)`` until the end, as
  ``parse_dataflash`` did before (skipped, with a note, when pymavlink is not installed).

Median wall time of ``--repeat`` runs each, interleaved, the messages per second and
their ratio, and whether both found the same number of messages.

Run: ``python benchmarks/bench_dfparse.py [--messages N] [--repeat R]`` (one JSON document).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import write_dataflash
from magfit.io.dfparse import scan_dataflash

NAMES = ["MAG", "MAG2", "MAG3", "IMU", "ATT", "BAT", "CURR", "CTUN", "RCOU", "PARM"]
PER_STEP = 7  # messages written per step by write_dataflash


def _dfparse(path: Path) -> int:
    scan = scan_dataflash(path, NAMES)
    return sum(n for name, n in scan.counts.items() if name in NAMES)


def _dfreader(path: Path) -> int:
    from pymavlink import DFReader

    reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    count = 0
    while reader.recv_match(type=NAMES) is not None:
        count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    try:
        import pymavlink  # noqa: F401

        readers = {"dfparse": _dfparse, "dfreader": _dfreader}
    except ImportError:
        readers = {"dfparse": _dfparse}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "log.bin"
        write_dataflash(path, n=max(1, args.messages // PER_STEP))
        times: dict[str, list[float]] = {name: [] for name in readers}
        counts: dict[str, int] = {}
        for _ in range(args.repeat):
            for name, read in readers.items():
                start = time.perf_counter()
                counts[name] = read(path)
                times[name].append(time.perf_counter() - start)
        size = path.stat().st_size
    doc: dict = {"messages": counts["dfparse"], "bytes": size, "repeat": args.repeat}
    for name in readers:
        median = statistics.median(times[name])
        doc[name] = {
            "median_s": median,
            "messages_per_s": counts[name] / median,
            "messages": counts[name],
        }
    if "dfreader" in doc:
        doc["speedup"] = doc["dfparse"]["messages_per_s"] / doc["dfreader"]["messages_per_s"]
        doc["same_count"] = counts["dfparse"] == counts["dfreader"]
    else:
        doc["note"] = "pymavlink is not installed: DFReader not measured"
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
