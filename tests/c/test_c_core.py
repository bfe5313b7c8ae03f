"""Parity of the C core (``c/``) with the float64 Python reference, through ctypes.

The shared library is built with CMake (or ``cc`` directly when CMake is missing) into a
temporary folder, once in float (the firmware configuration) and once in double. Float
results must agree with the Python reference within 1e-4 relative (offset error relative
to the fitted radius, matrix error relative to the largest entry of ``W``), double within
1e-9, on simulated data and on two real recordings. The shared vectors in
``tests/vectors`` must be what ``tests/vectors/generate.py`` produces today.
"""

from __future__ import annotations

import ctypes
import importlib.util
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import ellipsoid_data, inertial_data

REPO = Path(__file__).resolve().parents[2]
C_DIR = REPO / "c"
VECTORS = REPO / "tests" / "vectors"
_spec = importlib.util.spec_from_file_location("magfit_c_vectors", VECTORS / "generate.py")
vectors = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vectors)

METHODS = ["sphere", "quadric", "nxp10", "li-griffiths"]
METHOD_ID = vectors.METHOD_ID
OPTIONS = vectors.METHOD_OPTIONS
TOL = {"float": 1e-4, "double": 1e-9}
STATUS = {
    "ok": 0,
    "argument": 1,
    "not_finite": 2,
    "too_few": 3,
    "singular": 4,
    "not_ellipsoid": 5,
    "no_convergence": 6,
    "degenerate": 7,
}
WARNINGS = ["-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wdouble-promotion", "-pedantic"]
SOURCES = [
    "magfit_accumulate.c",
    "magfit_linalg.c",
    "magfit_solve.c",
    "magfit_apply.c",
    "magfit_heading.c",
    "magfit_gate.c",
]


# --------------------------------------------------------------------------- binding


def _build(out: Path, double: bool) -> Path:
    """Build ``libmagfit_ffi`` into ``out``; CMake when present, else ``cc``."""
    cmake = shutil.which("cmake")
    if cmake:
        flag = "ON" if double else "OFF"
        subprocess.run(
            [cmake, "-S", str(C_DIR), "-B", str(out), f"-DMAGFIT_USE_DOUBLE={flag}"],
            check=True,
            capture_output=True,
        )
        subprocess.run(
            [cmake, "--build", str(out), "--target", "magfit_ffi"], check=True, capture_output=True
        )
        return next(out.glob("libmagfit_ffi.*"))
    cc = shutil.which("cc") or shutil.which("gcc")
    lib = out / "libmagfit_ffi.so"
    cmd = [cc, "-std=c99", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-Werror"]
    cmd += ["-DMAGFIT_USE_DOUBLE"] if double else []
    cmd += [f"-I{C_DIR / 'magfit'}", "-o", str(lib)]
    cmd += [str(C_DIR / "magfit" / s) for s in SOURCES] + [str(C_DIR / "tests" / "ffi_shim.c")]
    subprocess.run([*cmd, "-lm"], check=True, capture_output=True)
    return lib


class CCore:
    """ctypes view of the C API for one ``magfit_real`` type."""

    def __init__(self, path: Path, double: bool) -> None:
        real = ctypes.c_double if double else ctypes.c_float
        self.real, self.np_real = real, (np.float64 if double else np.float32)
        self.lib = lib = ctypes.CDLL(str(path))

        class Settings(ctypes.Structure):
            _fields_ = [
                ("field_nominal", real),
                ("field_strength", real),
                ("forgetting", real),
                ("recentre_after", ctypes.c_uint32),
            ]

        class Accumulator(ctypes.Structure):
            _fields_ = [
                ("moment", real * 36),
                ("reference", real * 3),
                ("inv_nominal", real),
                ("field_strength", real),
                ("forgetting", real),
                ("count", ctypes.c_uint32),
                ("recentre_after", ctypes.c_uint32),
            ]

        class Calibration(ctypes.Structure):
            _fields_ = [
                ("offset", real * 3),
                ("matrix", real * 9),
                ("field_strength", real),
                ("radius", real),
                ("lambda_over_q", real * 3),
                ("n_samples", ctypes.c_uint32),
                ("method", ctypes.c_int),
            ]

        class GateSettings(ctypes.Structure):
            _fields_ = [
                ("field_nominal", real),
                ("min_step", real),
                ("max_per_bin", ctypes.c_uint8),
            ]

        class Gate(ctypes.Structure):
            _fields_ = [
                ("centre", real * 3),
                ("last", real * 3),
                ("min_step_sq", real),
                ("count", ctypes.c_uint8 * 96),
                ("max_per_bin", ctypes.c_uint8),
                ("has_centre", ctypes.c_uint8),
                ("has_last", ctypes.c_uint8),
            ]

        self.Settings, self.Accumulator, self.Calibration = Settings, Accumulator, Calibration
        self.GateSettings, self.Gate = GateSettings, Gate
        p = ctypes.POINTER
        preal = p(real)
        lib.magfit_ffi_sizeof.restype = ctypes.c_size_t
        lib.magfit_ffi_sizeof.argtypes = [ctypes.c_int]
        lib.magfit_ffi_weight_limit.restype = ctypes.c_double
        lib.magfit_ffi_weight_limit.argtypes = []
        lib.magfit_moment_index.restype = ctypes.c_int
        lib.magfit_moment_index.argtypes = [ctypes.c_int] * 3
        lib.magfit_gate_bin.restype = ctypes.c_int
        lib.magfit_gate_bin.argtypes = [preal]
        for name, args in {
            "magfit_accum_init": [p(Accumulator), p(Settings)],
            "magfit_accum_update": [p(Accumulator), preal],
            "magfit_accum_update_n": [p(Accumulator), preal, ctypes.c_size_t],
            "magfit_accum_recentre": [p(Accumulator), preal],
            "magfit_solve": [p(Accumulator), ctypes.c_int, p(Calibration)],
            "magfit_apply": [p(Calibration), preal, preal],
            "magfit_heading": [preal, preal, preal, preal],
            "magfit_gate_init": [p(Gate), p(GateSettings)],
            "magfit_gate_set_centre": [p(Gate), preal],
            "magfit_gate_check": [p(Gate), preal, p(ctypes.c_int)],
        }.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = args, ctypes.c_int
        self.default_settings = Settings.in_dll(lib, "magfit_settings_default")
        self.default_gate = GateSettings.in_dll(lib, "magfit_gate_settings_default")

    def vec(self, values) -> ctypes.Array:
        values = [float(v) for v in np.ravel(values)]
        return (self.real * len(values))(*values)

    def accumulator(self, *, field_nominal=1.0, field_strength=1.0, forgetting=1.0, recentre=32):
        s = self.Settings(field_nominal, field_strength, forgetting, recentre)
        accum = self.Accumulator()
        status = self.lib.magfit_accum_init(ctypes.byref(accum), ctypes.byref(s))
        return accum, status

    def feed(self, accum, mag: np.ndarray) -> int:
        buf = np.ascontiguousarray(mag, dtype=self.np_real)
        ptr = buf.ctypes.data_as(ctypes.POINTER(self.real))
        return self.lib.magfit_accum_update_n(ctypes.byref(accum), ptr, len(buf))

    def solve(self, accum, method: str):
        cal = self.Calibration()
        status = self.lib.magfit_solve(ctypes.byref(accum), METHOD_ID[method], ctypes.byref(cal))
        return status, cal

    def fit(self, mag, method, **settings):
        accum, st = self.accumulator(**settings)
        assert st == 0
        assert self.feed(accum, mag) == 0
        return self.solve(accum, method)


@pytest.fixture(scope="module", params=["float", "double"])
def core(request, tmp_path_factory) -> tuple[str, CCore]:
    if not (shutil.which("cmake") or shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("neither cmake nor a C compiler (cc) is installed")
    double = request.param == "double"
    lib = _build(tmp_path_factory.mktemp(f"magfit_c_{request.param}"), double)
    return request.param, CCore(lib, double)


def _arrays(cal) -> tuple[np.ndarray, np.ndarray, float]:
    return np.array(cal.offset[:]), np.array(cal.matrix[:]).reshape(3, 3), float(cal.radius)


def _rel_errors(cal, offset, matrix) -> tuple[float, float]:
    o, w, radius = _arrays(cal)
    matrix = np.asarray(matrix, dtype=float).reshape(3, 3)
    return (
        float(np.max(np.abs(o - offset)) / radius),
        float(np.max(np.abs(w - matrix)) / np.max(np.abs(matrix))),
    )


# --------------------------------------------------------------------------- vectors


def test_vectors_up_to_date():
    stale = [
        str(p.relative_to(REPO))
        for p, text in vectors.render_all().items()
        if not p.is_file() or p.read_text(encoding="utf-8") != text
    ]
    assert not stale, f"regenerate with `python tests/vectors/generate.py`: {stale}"


@pytest.mark.parametrize("method", ["sphere", "quadric"])
def test_weighted_reference_equals_fit_for_unit_weights(method):
    mag = ellipsoid_data(300, noise=1.0, seed=11)
    ref = vectors.weighted_reference(mag, method, np.ones(len(mag)))
    cal = magfit.fit(mag, method)
    np.testing.assert_allclose(ref["offset"], cal.hard_iron_offset, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref["matrix"], cal.soft_iron_matrix, rtol=1e-9, atol=0)


def test_weighted_reference_rejects_a_hyperboloid():
    case = json.loads((VECTORS / "hyperboloid.json").read_text())
    mag = np.array(case["mag"])
    res = vectors.weighted_reference(mag, "quadric", np.ones(len(mag)))
    assert res["status"] == "not_ellipsoid"


@pytest.mark.parametrize(
    "name",
    [
        "sphere_noisy",
        "ellipsoid_general",
        "ellipsoid_forgetting",
        "hyperboloid",
        "planar",
        "gated_holds",
    ],
)
def test_vectors_through_ctypes(core, name):
    kind, c = core
    case = json.loads((VECTORS / f"{name}.json").read_text())
    mag = np.array(case["mag"])
    accum, st = c.accumulator(field_nominal=case["field_nominal"], forgetting=case["forgetting"])
    assert st == 0
    if "gate" in case:
        g = case["gate"]
        gate = c.Gate()
        gs = c.GateSettings(case["field_nominal"], g["min_step"], g["max_per_bin"])
        assert c.lib.magfit_gate_init(ctypes.byref(gate), ctypes.byref(gs)) == 0
        assert c.lib.magfit_gate_set_centre(ctypes.byref(gate), c.vec(g["centre"])) == 0
        ok = ctypes.c_int()
        mask = []
        for y in mag:
            assert c.lib.magfit_gate_check(ctypes.byref(gate), c.vec(y), ctypes.byref(ok)) == 0
            mask.append(bool(ok.value))
        mask = np.array(mask)
        assert mask.sum() == g["n_accepted"]
        # the static holds contribute one sample each
        assert mask[:300].sum() == 5
        mag = mag[mask]
    assert c.feed(accum, mag) == 0
    for e in case["expected"]:
        st, cal = c.solve(accum, e["method"])
        assert st == STATUS[e["status"]], e["method"]
        if st == 0:
            err_o, err_w = _rel_errors(cal, e["offset"], e["matrix"])
            assert err_o < TOL[kind] and err_w < TOL[kind], (e["method"], err_o, err_w)


@pytest.mark.parametrize(
    ("program", "flags"),
    [
        ("tests/test_magfit.c", []),
        ("examples/quickstart.c", []),
        ("tests/test_fast_math.c", ["-ffast-math"]),
    ],
    ids=["tests", "quickstart", "fast-math"],
)
def test_c_programs_pass_with_strict_warnings(core, program, flags, tmp_path):
    """The C unit tests (the vectors in C), the quickstart, built as firmware would, and the
    NaN/inf rejection test with library and test compiled with -ffast-math."""
    kind, _ = core
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc) to build the C tests")
    exe = tmp_path / "prog"
    cmd = [cc, "-std=c99", "-O2", *flags, *WARNINGS]
    cmd += [f"-I{C_DIR / 'magfit'}", f"-I{C_DIR / 'tests'}"]
    cmd += ["-DMAGFIT_USE_DOUBLE"] if kind == "double" else []
    cmd += [str(C_DIR / program), *(str(C_DIR / "magfit" / s) for s in SOURCES)]
    subprocess.run([*cmd, "-o", str(exe), "-lm"], check=True, capture_output=True)
    run = subprocess.run([str(exe)], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-2000:]


# --------------------------------------------------------------------------- parity


def test_struct_layout_matches_c(core):
    _, c = core
    sizes = [c.Settings, c.Accumulator, c.Calibration, c.GateSettings, c.Gate, c.real]
    for code, t in enumerate(sizes):
        assert ctypes.sizeof(t) == c.lib.magfit_ffi_sizeof(code), t
    assert c.lib.magfit_ffi_sizeof(99) == 0
    d = c.default_settings
    assert (d.field_nominal, d.field_strength, d.forgetting, d.recentre_after) == (1, 1, 1, 32)


def test_quadric_state_fits_in_256_bytes(core):
    kind, c = core
    assert ctypes.sizeof(c.Accumulator) <= (256 if kind == "float" else 512)


@pytest.mark.parametrize("method", METHODS)
def test_parity_simulated(core, method):
    kind, c = core
    mag = ellipsoid_data(2000, noise=1.0, seed=3)
    cal_py = magfit.fit(mag, method, field_strength=50.0, **OPTIONS.get(method, {}))
    st, cal = c.fit(mag, method, field_nominal=500.0, field_strength=50.0)
    assert st == 0
    err_o, err_w = _rel_errors(cal, cal_py.hard_iron_offset, cal_py.soft_iron_matrix)
    assert err_o < TOL[kind] and err_w < TOL[kind], (err_o, err_w)
    # same calibrated output as Calibration.apply
    m = (c.real * 3)()
    y = mag[17]
    assert c.lib.magfit_apply(ctypes.byref(cal), c.vec(y), m) == 0
    np.testing.assert_allclose(m[:], cal_py.apply(y[None])[0], rtol=10 * TOL[kind])


RECORDINGS = [("tyrex/calib_mag_Nexus5_d1.csv.gz", 50.0), ("sunsided/full-sphere.csv.gz", 0.5)]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("recording", RECORDINGS, ids=["tyrex", "sunsided"])
def test_parity_recordings(core, data_dir, recording, method):
    kind, c = core
    rec = magfit.read_csv(data_dir / recording[0])
    cal_py = magfit.fit(rec.mag, method, **OPTIONS.get(method, {}))
    assert cal_py.success
    st, cal = c.fit(rec.mag, method, field_nominal=recording[1])
    assert st == 0
    err_o, err_w = _rel_errors(cal, cal_py.hard_iron_offset, cal_py.soft_iron_matrix)
    assert err_o < TOL[kind] and err_w < TOL[kind], (err_o, err_w)
    assert cal.n_samples == len(rec.mag)


def test_recentring_does_not_change_the_fit(core):
    kind, c = core
    mag = ellipsoid_data(500, noise=1.0, seed=8)
    _, a = c.fit(mag, "quadric", field_nominal=500.0, recentre=0)
    _, b = c.fit(mag, "quadric", field_nominal=500.0, recentre=32)
    accum, _ = c.accumulator(field_nominal=500.0, recentre=0)
    c.feed(accum, mag)
    assert c.lib.magfit_accum_recentre(ctypes.byref(accum), c.vec([440.0, -340.0, 240.0])) == 0
    _, r = c.solve(accum, "quadric")
    for other in (b, r):
        err_o, err_w = _rel_errors(other, a.offset[:], np.reshape(a.matrix[:], (3, 3)))
        assert err_o < TOL[kind] and err_w < TOL[kind]


def test_forgetting_tracks_a_changed_offset(core):
    _, c = core
    first = ellipsoid_data(3000, offset=np.array([450.0, -350.0, 250.0]), noise=1.0, seed=1)
    second = ellipsoid_data(3000, offset=np.array([300.0, -200.0, 100.0]), noise=1.0, seed=2)
    both = np.vstack((first, second))
    _, tracked = c.fit(both, "quadric", field_nominal=500.0, forgetting=0.995)
    _, batch = c.fit(both, "quadric", field_nominal=500.0)
    cal_second = magfit.fit(second, "quadric")
    # N_eff = 200 samples: the forgotten first half weighs 0.995^3000 ≈ 3e-7
    assert np.max(np.abs(np.array(tracked.offset[:]) - cal_second.hard_iron_offset)) < 2.0
    assert np.max(np.abs(np.array(batch.offset[:]) - cal_second.hard_iron_offset)) > 50.0


def test_weight_limit_halves_the_moments(core):
    """Fast path to Σw at the limit: the moments of one pass of 256 samples times 2^k (exact)
    are the state after 2^k passes. The next sample reaches the limit and every moment is
    halved; the fit stays the fit of one pass, ``count`` keeps counting. (c/tests/test_magfit.c
    runs the full 2^24 + 2^20 samples.)"""
    kind, c = core
    limit = c.lib.magfit_ffi_weight_limit()
    assert limit == (2.0**16 if kind == "float" else 2.0**52)
    mag = ellipsoid_data(256, noise=1.0, seed=21)
    _, one = c.fit(mag, "quadric", field_nominal=500.0)
    accum, _ = c.accumulator(field_nominal=500.0)
    assert c.feed(accum, mag) == 0
    passes = limit / 256
    for i in range(35):
        accum.moment[i] *= passes
    accum.count = int(min(limit, 2**32 - 1))
    before = np.array(accum.moment[:35])
    assert accum.moment[0] == limit
    assert c.feed(accum, mag[:1]) == 0
    # Σw = limit + 1 ≥ limit: halved (exactly: powers of two)
    assert accum.moment[0] == limit / 2 + 0.5
    assert accum.count == min(limit + 1, 2**32 - 1)
    # every moment is (before + the sample's monomials u^α) / 2, |u^α| ≤ max(1, |u|)^4
    u = np.max(np.abs(mag[0] - np.array(accum.reference[:]))) / 500.0
    assert np.max(np.abs(2 * np.array(accum.moment[:35]) - before)) <= 1.01 * max(1.0, u) ** 4
    assert c.feed(accum, mag[1:]) == 0
    assert accum.moment[0] == limit / 2 + 255.5
    st, cal = c.solve(accum, "quadric")
    assert st == 0
    err_o, err_w = _rel_errors(cal, one.offset[:], np.reshape(one.matrix[:], (3, 3)))
    assert err_o < TOL[kind] and err_w < TOL[kind], (err_o, err_w)


def test_error_statuses(core):
    _, c = core
    accum, st = c.accumulator(field_nominal=0.0)
    assert st == STATUS["argument"]
    accum, st = c.accumulator(forgetting=1.5)
    assert st == STATUS["argument"]
    accum, st = c.accumulator()
    assert c.lib.magfit_accum_update(ctypes.byref(accum), c.vec([1.0, math.nan, 0.0])) == 2
    assert accum.count == 0
    assert c.solve(accum, "quadric")[0] == STATUS["too_few"]
    c.feed(accum, ellipsoid_data(8, seed=1))
    assert c.solve(accum, "quadric")[0] == STATUS["too_few"]
    assert c.solve(accum, "sphere")[0] == STATUS["ok"]
    cal = c.Calibration()
    assert c.lib.magfit_solve(ctypes.byref(accum), 7, ctypes.byref(cal)) == STATUS["argument"]


def test_index_and_size_bounds(core):
    _, c = core
    seen = set()
    for a in range(5):
        for b in range(5 - a):
            for d in range(5 - a - b):
                seen.add(c.lib.magfit_moment_index(a, b, d))
    assert seen == set(range(35))
    for bad in [
        (-1, 0, 0),
        (5, 0, 0),
        (0, 0, 5),
        (2, 2, 1),
        (2**31 - 1, 2**31 - 1, 2),
        (-(2**31), 4, 0),
    ]:
        assert c.lib.magfit_moment_index(*bad) == -1, bad
    accum, _ = c.accumulator()
    y = c.vec([1.0, 2.0, 3.0])
    size_max = 2 ** (8 * ctypes.sizeof(ctypes.c_size_t)) - 1
    assert c.lib.magfit_accum_update_n(ctypes.byref(accum), y, size_max) == STATUS["argument"]
    assert (
        c.lib.magfit_accum_update_n(ctypes.byref(accum), y, size_max // 3 + 1) == STATUS["argument"]
    )
    assert accum.count == 0
    assert c.lib.magfit_gate_bin(c.vec([0.0, 0.0, 0.0])) == -1
    assert c.lib.magfit_gate_bin(c.vec([1.0, math.nan, 0.0])) == -1
    assert 0 <= c.lib.magfit_gate_bin(c.vec([1.0, 0.2, -0.3])) < 96


# --------------------------------------------------------------------------- heading


def _heading(c, accel, m, fwd=(1.0, 0.0, 0.0)) -> tuple[int, float]:
    out = c.real()
    st = c.lib.magfit_heading(c.vec(accel), c.vec(m), c.vec(fwd), ctypes.byref(out))
    return st, out.value


def test_heading_matches_scipy_yaw(core):
    kind, c = core
    d = inertial_data(300, T=np.eye(3), offset=np.zeros(3), field=50.0, seed=4)
    yaw, pitch, _ = d["rot"].as_euler("ZYX").T
    tol = 1e-5 if kind == "float" else 1e-10
    for k in np.flatnonzero(np.abs(pitch) < np.deg2rad(80)):
        st, psi = _heading(c, d["acc"][k], d["mag"][k])
        assert st == 0
        assert abs(math.remainder(psi - yaw[k], 2 * math.pi)) < tol


def test_heading_matches_euler_form_h2(core):
    kind, c = core
    rng = np.random.default_rng(5)
    rot = Rotation.random(200, random_state=rng)
    accel = rot.inv().apply([0.0, 0.0, -9.81])  # body FRD, NED world
    mag = rng.normal(size=(200, 3)) * 30.0
    d = -accel / np.linalg.norm(accel, axis=1, keepdims=True)
    phi, theta = np.arctan2(d[:, 1], d[:, 2]), np.arcsin(-d[:, 0])
    mx, my, mz = mag.T
    mhx = mx * np.cos(theta) + my * np.sin(theta) * np.sin(phi) + mz * np.sin(theta) * np.cos(phi)
    mhy = my * np.cos(phi) - mz * np.sin(phi)
    h2 = np.arctan2(-mhy, mhx)
    tol = 1e-4 if kind == "float" else 1e-9
    for k in range(200):
        if abs(d[k, 0]) > math.cos(math.radians(10)):
            continue
        st, psi = _heading(c, accel[k], mag[k])
        assert st == 0
        assert abs(math.remainder(psi - h2[k], 2 * math.pi)) < tol


def test_heading_on_a_real_recording(core, data_dir):
    kind, c = core
    rec = magfit.read_csv(data_dir / "sunsided/full-sphere.csv.gz")
    cal = magfit.fit(rec.mag, "quadric")
    m = cal.apply(rec.mag)
    accel = -rec.acc  # this recording reports gravity, not specific force
    d = -accel / np.linalg.norm(accel, axis=1, keepdims=True)
    e = np.cross(d, m)
    n = np.cross(e / np.linalg.norm(e, axis=1, keepdims=True), d)
    ref = np.arctan2(e[:, 0] / np.linalg.norm(e, axis=1), n[:, 0])
    tol = 1e-4 if kind == "float" else 1e-9
    for k in range(0, len(m), 97):
        if abs(d[k, 0]) > math.cos(math.radians(10)):
            continue
        st, psi = _heading(c, accel[k], m[k])
        assert st == 0 and abs(math.remainder(psi - ref[k], 2 * math.pi)) < tol


def test_heading_degenerate_inputs(core):
    _, c = core
    assert _heading(c, [0, 0, 0], [20, 0, 40])[0] == STATUS["degenerate"]
    assert _heading(c, [0, 0, -9.8], [0, 0, 40])[0] == STATUS["degenerate"]
    assert _heading(c, [0, 0, -9.8], [20, 0, 40], fwd=(0, 0, 1))[0] == STATUS["degenerate"]
    assert _heading(c, [0, 0, -9.8], [math.inf, 0, 40])[0] == STATUS["not_finite"]
