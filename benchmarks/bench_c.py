r"""Instruction counts and sizes of the C core (``c/``), printed as one JSON document.

Builds ``c/`` in the firmware configuration (float, -O2) with CMake, then runs
``magfit_bench`` under ``valgrind --tool=callgrind``:

* per-sample update cost = (Ir(N2) − Ir(N1)) / (N2 − N1), through the batch entry point
  ``magfit_accum_update_n`` and through one ``magfit_accum_update`` call per sample (both
  include the benchmark's loop);
* solve cost = instructions inside ``magfit_solve`` (``--toggle-collect``), per method: on
  the benchmark's generated samples at each ``--solve-n`` (default 1,000 and 10,240) and on
  every test vector in ``tests/vectors`` (gated through ``magfit_gate`` where the vector is);
  the target applies to the largest of them. The programs run with ``LD_BIND_NOW=1``, so
  that the dynamic linker's lazy binding of ``cbrtf`` (≈ 620 instructions on the first
  call, absent on a microcontroller) is not charged to the first solve;
* ``sizeof`` of the state structs;
* code size for Cortex-M4F (``-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os``,
  ``arm-none-eabi-size``) when ``arm-none-eabi-gcc`` is installed.

Instruction counts are deterministic, so one run per configuration is the median.
Targets: update ≤ 150 (both entry points), quadric state ≤ 256 bytes, solve ≤ 20,000.

With ``--parity`` it also prints the float (and double) accuracy against the float64
Python reference on the two parity recordings and on simulated data of growing length
(needs the recordings in ``MAGFIT_DATA`` or ``../shared/data``). With ``--long-run`` it
prints the accuracy of long float runs (a pseudo-random noisy stream, ``magfit_bench N
quadric stream``) against the same stream accumulated in double, for the default weight
limit, for ``MAGFIT_ACCUM_WEIGHT_LIMIT`` = 2^23 and without a limit.

Usage::

    python benchmarks/bench_c.py [--n1 1000] [--n2 11000] [--solve-n 1000 10240]
                                 [--build-dir DIR] [--parity] [--long-run]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
C_DIR = REPO / "c"
VECTORS = REPO / "tests" / "vectors"
METHODS = ["sphere", "quadric", "nxp10", "li-griffiths"]
TARGETS = {"update_instructions": 150, "state_bytes": 256, "solve_instructions": 20000}
ARM_FLAGS = [
    "-std=c99",
    "-mcpu=cortex-m4",
    "-mthumb",
    "-mfpu=fpv4-sp-d16",
    "-mfloat-abi=hard",
    "-Os",
    "-ffunction-sections",
    "-fdata-sections",
]


def _build(build: Path, double: bool = False, cflags: str = "") -> Path:
    cmd = ["cmake", "-S", str(C_DIR), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"]
    cmd += [f"-DMAGFIT_USE_DOUBLE={'ON' if double else 'OFF'}", f"-DCMAKE_C_FLAGS={cflags}"]
    subprocess.run(cmd, check=True, capture_output=True)
    subprocess.run(
        ["cmake", "--build", str(build), "--target", "magfit_bench"],
        check=True,
        capture_output=True,
    )
    return build / "magfit_bench"


def _callgrind(exe: Path, args: list[str], out: Path, toggle: str | None = None) -> tuple[int, str]:
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"]
    if toggle:
        cmd.append(f"--toggle-collect={toggle}")
    env = {**os.environ, "LD_BIND_NOW": "1"}
    proc = subprocess.run([*cmd, str(exe), *args], capture_output=True, text=True, env=env)
    m = re.search(r"I\s+refs:\s+([\d,]+)", proc.stderr)
    if m is None:
        raise RuntimeError(f"no instruction count from valgrind: {proc.stderr[-500:]}")
    return int(m.group(1).replace(",", "")), proc.stdout


def _arm_size(work: Path) -> dict | None:
    gcc, size = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-size")
    if not (gcc and size):
        return None
    objs = []
    for src in sorted((C_DIR / "magfit").glob("*.c")):
        obj = work / (src.stem + ".o")
        subprocess.run(
            [gcc, *ARM_FLAGS, f"-I{C_DIR / 'magfit'}", "-c", str(src), "-o", str(obj)], check=True
        )
        objs.append(obj)
    out = subprocess.run([size, *map(str, objs)], check=True, capture_output=True, text=True).stdout
    per_file = {}
    for line in out.splitlines()[1:]:
        text, data, bss, *_rest, name = line.split()
        per_file[Path(name).stem] = {"text": int(text), "data": int(data), "bss": int(bss)}
    return {
        "flags": " ".join(ARM_FLAGS),
        "text_total": sum(v["text"] for v in per_file.values()),
        "data_bss_total": sum(v["data"] + v["bss"] for v in per_file.values()),
        "per_file": per_file,
        "note": "library objects only; sqrtf/atan2f/cbrtf come from the C library",
    }


def _vector_cases(work: Path) -> dict[str, Path]:
    """Write each test vector with samples as a ``magfit_bench file`` case."""
    cases = {}
    for path in sorted(VECTORS.glob("*.json")):
        case = json.loads(path.read_text(encoding="utf-8"))
        if "mag" not in case:
            continue  # the heading vectors
        gate = case.get("gate")
        head = [case["field_nominal"], case["forgetting"], 1 if gate else 0]
        head += (
            [gate["min_step"], gate["max_per_bin"], *gate["centre"]] if gate else [0, 1, 0, 0, 0]
        )
        lines = [" ".join(repr(float(v)) if isinstance(v, float) else str(v) for v in head)]
        lines.append(str(len(case["mag"])))
        lines += [" ".join(repr(float(v)) for v in y) for y in case["mag"]]
        out = work / f"{case['name']}.txt"
        out.write_text("\n".join(lines) + "\n", encoding="utf-8")
        cases[case["name"]] = out
    return cases


def _solve_counts(exe: Path, work: Path, solve_n: list[int]) -> tuple[dict, dict]:
    """Instructions in ``magfit_solve`` per workload and method, and the sizes."""
    counts: dict = {}
    info: dict = {}
    for n in solve_n:
        row = counts[f"generated_n{n}"] = {}
        for method in METHODS:
            ir, out = _callgrind(exe, [str(n), method], work / "cgs", toggle="magfit_solve")
            info = json.loads(out.strip().splitlines()[-1])
            row[method] = {"instructions": ir, "status": info["status"]}
    for name, path in _vector_cases(work).items():
        row = counts[f"vector_{name}"] = {}
        for method in METHODS:
            ir, out = _callgrind(
                exe, ["file", str(path), method], work / "cgs", toggle="magfit_solve"
            )
            res = json.loads(out.strip().splitlines()[-1])
            row[method] = {"instructions": ir, "status": res["status"]}
    return counts, info


def _long_run(work: Path) -> dict:
    """Float vs double on one pseudo-random stream: offset error / radius, matrix error / max."""
    builds = {
        "double": (True, ""),
        "float (default limit 2^16)": (False, ""),
        "float, MAGFIT_ACCUM_WEIGHT_LIMIT = 2^23": (
            False,
            "-DMAGFIT_ACCUM_WEIGHT_LIMIT=8388608.0f",
        ),
        "float, no limit (before)": (False, "-DMAGFIT_ACCUM_WEIGHT_LIMIT=1e30f"),
    }
    exes = {
        name: _build(work / f"long_{i}", double, flags)
        for i, (name, (double, flags)) in enumerate(builds.items())
    }
    out: dict = {
        "columns": ["status", "weight sum", "offset error / radius", "matrix error / max |W|"]
    }
    for n in (10**5, 10**6, 2**24 + 2**20):
        row = out[f"n{n}"] = {}
        results = {}
        for name, exe in exes.items():
            proc = subprocess.run(
                [str(exe), str(n), "quadric", "stream"], capture_output=True, text=True
            )
            results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
        ref = results["double"]
        for name, res in results.items():
            if name == "double":
                continue
            err_o = (
                max(abs(a - b) for a, b in zip(res["offset"], ref["offset"], strict=True))
                / ref["radius"]
            )
            err_w = max(abs(a - b) for a, b in zip(res["matrix"], ref["matrix"], strict=True))
            err_w /= max(abs(v) for v in ref["matrix"])
            row[name] = [
                res["status"],
                res["weight_sum"],
                float(f"{err_o:.2g}"),
                float(f"{err_w:.2g}"),
            ]
    return out


def _parity(work: Path) -> dict:
    """Relative errors of the C core vs :func:`magfit.fit` (offset/radius, matrix/max)."""
    import magfit

    tests = Path(__file__).resolve().parents[1] / "tests"
    sys.path[:0] = [str(tests), str(tests / "c")]
    import test_c_core as tc

    from helpers import ellipsoid_data

    env = os.environ.get("MAGFIT_DATA")
    data = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
    out: dict = {}
    for kind in ("float", "double"):
        core = tc.CCore(tc._build(work / f"ffi_{kind}", kind == "double"), kind == "double")
        res: dict = {}
        for rec, nominal in tc.RECORDINGS:
            path = data / rec
            if not path.is_file():
                continue
            mag = magfit.read_csv(path).mag
            for method in METHODS:
                ref = magfit.fit(mag, method, **tc.OPTIONS.get(method, {}))
                _, cal = core.fit(mag, method, field_nominal=nominal)
                err = tc._rel_errors(cal, ref.hard_iron_offset, ref.soft_iron_matrix)
                res[f"{rec.split('/')[0]}/{method}"] = [float(f"{e:.2g}") for e in err]
        for n in (10**3, 10**4, 10**5, 10**6):
            mag = ellipsoid_data(n, noise=1.0, seed=3)
            ref = magfit.fit(mag, "quadric")
            _, cal = core.fit(mag, "quadric", field_nominal=500.0)
            err = tc._rel_errors(cal, ref.hard_iron_offset, ref.soft_iron_matrix)
            res[f"simulated_n{n}/quadric"] = [float(f"{e:.2g}") for e in err]
        out[kind] = res
    out["columns"] = ["max offset error / radius", "max matrix error / max |W|"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n1", type=int, default=1000)
    ap.add_argument("--n2", type=int, default=11000)
    ap.add_argument("--solve-n", type=int, nargs="+", default=[1000, 10240])
    ap.add_argument("--build-dir", type=Path)
    ap.add_argument("--parity", action="store_true", help="also measure accuracy vs Python")
    ap.add_argument("--long-run", action="store_true", help="also measure long float runs")
    args = ap.parse_args(argv)
    missing = [t for t in ("cmake", "valgrind") if not shutil.which(t)]
    if missing:
        print(json.dumps({"skipped": f"missing tools: {missing}"}))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        exe = _build(args.build_dir or work / "build")
        update = {}
        for mode in ("batch", "single"):
            ir1, _ = _callgrind(exe, [str(args.n1), "none", mode], work / "cg1")
            ir2, _ = _callgrind(exe, [str(args.n2), "none", mode], work / "cg2")
            update[mode] = (ir2 - ir1) / (args.n2 - args.n1)
        solve, sizes = _solve_counts(exe, work, args.solve_n)
        arm = _arm_size(work)
        parity = _parity(work) if args.parity else None
        long_run = _long_run(work) if args.long_run else None
    solve_max = {m: max(row[m]["instructions"] for row in solve.values()) for m in METHODS}
    result = {
        "config": "x86-64 gcc, float, -O2 (CMake Release), callgrind Ir, LD_BIND_NOW=1",
        "n": [args.n1, args.n2],
        "update_instructions_per_sample": update,
        "solve_instructions": solve,
        "solve_instructions_max": solve_max,
        "sizeof_bytes": {
            "accumulator": sizes["sizeof_accumulator"],
            "gate": sizes["sizeof_gate"],
            "calibration": sizes["sizeof_calibration"],
            "real": sizes["sizeof_real"],
        },
        "cortex_m4_code_bytes": arm,
        "parity": parity,
        "long_run": long_run,
        "targets": TARGETS,
        "meets": {
            "update_batch": update["batch"] <= TARGETS["update_instructions"],
            "update_single": update["single"] <= TARGETS["update_instructions"],
            "state": sizes["sizeof_accumulator"] <= TARGETS["state_bytes"],
            **{f"solve_{m}": solve_max[m] <= TARGETS["solve_instructions"] for m in METHODS},
        },
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
