"""Small synthetic-data helpers shared by the tests (independent of magfit.studies.simulate).

These build noise-free or noisy ellipsoid data directly from the model
``y = T h + o`` so that estimator tests do not depend only on magfit's own simulator.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
from scipy.spatial.transform import Rotation

#: A general distortion with a 3.2° polar rotation (docs/theory.md §2, §7.3), raw mG.
T_GEN = np.array([[1.30, 0.15, -0.10], [0.05, 0.80, 0.20], [-0.10, 0.25, 1.20]])
O_GEN = np.array([450.0, -350.0, 250.0])
F_MG = 507.7
INCLINATION_DEG = 53.70


def unit_vectors(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` directions uniform on the sphere; shape (n, 3)."""
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def ellipsoid_data(
    n: int = 2300,
    *,
    T: np.ndarray = T_GEN,
    offset: np.ndarray = O_GEN,
    field: float = F_MG,
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """Raw samples ``y = field·T h + o + ε`` with ``h`` uniform unit vectors; shape (n, 3)."""
    rng = np.random.default_rng(seed)
    h = unit_vectors(n, rng) * field
    y = h @ np.asarray(T).T + offset
    if noise:
        y = y + rng.normal(scale=noise, size=y.shape)
    return y


def inertial_data(
    n: int = 2300,
    *,
    T: np.ndarray = T_GEN,
    offset: np.ndarray = O_GEN,
    field: float = F_MG,
    inclination_deg: float = INCLINATION_DEG,
    noise: float = 0.0,
    seed: int = 0,
) -> dict:
    """Static samples at uniform random attitudes with matching accelerometer rows.

    World frame NED, field ``F [cos I, 0, sin I]``; accelerometer = specific force
    ``R_kᵀ [0, 0, −g]`` (reads +g on the up axis). Returns a dict with ``mag``, ``acc``
    (m/s²), ``quat`` (scalar first, body → NED) and ``rot`` (scipy Rotation).
    """
    rng = np.random.default_rng(seed)
    rot = Rotation.random(n, random_state=rng)
    inc = np.deg2rad(inclination_deg)
    m_n = field * np.array([np.cos(inc), 0.0, np.sin(inc)])
    h = rot.inv().apply(m_n)
    acc = rot.inv().apply(np.array([0.0, 0.0, -9.81]))
    y = h @ np.asarray(T).T + offset
    if noise:
        y = y + rng.normal(scale=noise, size=y.shape)
    q = rot.as_quat()  # scalar last
    quat = np.c_[q[:, 3], q[:, :3]]
    return {"mag": y, "acc": acc, "quat": quat, "rot": rot}


def singular_values_of_product(W: np.ndarray, T: np.ndarray, field: float = 1.0) -> np.ndarray:
    """Singular values of ``W·T·field``: all 1 when W inverts T up to a rotation."""
    return np.linalg.svd(W @ np.asarray(T) * field, compute_uv=False)


#: The symmetric part of :data:`T_GEN` (a distortion without polar rotation).
T_SYM = 0.5 * (T_GEN + T_GEN.T)


def soft_iron_sv(cal, T: np.ndarray, field: float = F_MG) -> np.ndarray:
    """Singular values of ``W·T·field / F_cal`` of a calibration: all 1 when exact."""
    return np.linalg.svd(cal.soft_iron_matrix @ T * field, compute_uv=False) / cal.field_strength


def assert_recovers(
    cal, tol: float = 1e-8, T: np.ndarray = T_GEN, offset: np.ndarray = O_GEN, field: float = F_MG
) -> None:
    """``cal`` succeeded and recovers ``offset`` and ``T`` (up to a rotation) to ``tol``."""
    assert cal.success, cal.message
    assert np.abs(cal.hard_iron_offset - offset).max() / np.linalg.norm(offset) < tol
    sv = singular_values_of_product(cal.soft_iron_matrix, T, field / cal.field_strength)
    np.testing.assert_allclose(sv, 1.0, atol=tol)


def hyperboloid_data(n: int = 600, seed: int = 0) -> np.ndarray:
    """Points of the one-sheet hyperboloid x² + y² − z²/4 = 1 (|z| < 0.5), radius 50."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-0.5, 0.5, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(1 + z**2 / 4)
    return np.c_[r * np.cos(ang), r * np.sin(ang), z] * 50 + [5.0, 6.0, 7.0]


def disturbed_data(
    seed: int = 5, frac: float = 0.05, noise: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2300 samples of ``T_SYM`` data with a fraction ``frac`` of the field vectors disturbed
    by 0.25 F; returns ``(y, indices of the disturbed rows, |‖h‖ − F|)``."""
    rng = np.random.default_rng(seed)
    n = 2300
    h = unit_vectors(n, rng) * F_MG
    bad = np.sort(rng.choice(n, size=int(frac * n), replace=False))
    h[bad] += unit_vectors(len(bad), rng) * 0.25 * F_MG
    dev = np.abs(np.linalg.norm(h, axis=1) - F_MG)
    y = h @ T_SYM.T + O_GEN + rng.normal(scale=noise, size=(n, 3))
    return y, bad, dev


def ring_data(
    n: int = 1500, tilt_deg: float = 0.0, noise: float = 0.0, seed: int = 0
) -> np.ndarray:
    """Rotation about one axis (a level turn) with Gaussian tilt; raw mG."""
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(0.0, 2.0 * np.pi, n)
    tilt = np.deg2rad(tilt_deg) * rng.normal(size=n)
    inc = np.deg2rad(53.7)
    h = np.c_[np.cos(inc) * np.cos(yaw), np.cos(inc) * np.sin(yaw), np.full(n, np.sin(inc))]
    hy = h[:, 1] * np.cos(tilt) - h[:, 2] * np.sin(tilt)
    hz = h[:, 1] * np.sin(tilt) + h[:, 2] * np.cos(tilt)
    h = np.c_[h[:, 0], hy, hz]
    y = F_MG * h @ T_GEN.T + O_GEN
    return y + rng.normal(scale=noise, size=y.shape) if noise else y


def near_planar_data(
    tau_deg: float = 3.0, n: int = 2300, seed: int = 0, acc_noise: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """Level turns with Gaussian tilt of ``tau_deg`` (σ = 2 mG); returns ``(mag, acc)``."""
    rng = np.random.default_rng(seed)
    rot = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi, n)[:, None]) * Rotation.from_euler(
        "xy", rng.normal(scale=np.radians(tau_deg), size=(n, 2))
    )
    inc = np.radians(53.7)
    h = rot.inv().apply(F_MG * np.array([np.cos(inc), 0, np.sin(inc)]))
    y = h @ T_GEN.T + O_GEN + rng.normal(scale=2.0, size=(n, 3))
    acc = rot.inv().apply([0, 0, -9.81]) + rng.normal(scale=acc_noise, size=(n, 3))
    return y, acc


# ---------------------------------------------------------------------- live streams
#: Lines a board prints before its data (ESP32 ROM, an Arduino sketch's banner).
BOOT_LINES = (
    "ets Jun  8 2016 00:22:57",
    "rst:0x1 (POWERON_RESET),boot:0x13 (SPI_FAST_FLASH_BOOT)",
    "load:0x3fff0018,len:4",
    "Adafruit LIS3MDL test!",
    "LIS3MDL Found!",
    "Range set to: +-4 gauss",
)


def motioncal_raw(rec) -> tuple[list[str], np.ndarray]:
    """MotionCal ``Raw:`` lines of a simulated recording (mG) and the field each encodes, µT.

    An independent copy of MotionCal's scales: acceleration ``a·8192/9.8`` counts,
    rate ``°/s·16``, field ``µT·10`` (= mG) counts, each rounded to an integer.
    """
    acc = np.round(rec.acc * 8192.0 / 9.8).astype(int)
    gyr = np.round(np.degrees(rec.gyr) * 16.0).astype(int)
    mag = np.round(rec.mag).astype(int)
    lines = [
        "Raw:" + ",".join(str(v) for v in (*acc[i], *gyr[i], *mag[i])) for i in range(len(rec))
    ]
    return lines, mag / 10.0


def with_junk(lines: list[str], seed: int = 0, every: int = 37) -> tuple[list[str], np.ndarray]:
    """Boot lines first, then ``lines`` with about one in ``every`` torn in half.

    Returns the stream and a mask of the lines of ``lines`` that stayed whole. A torn
    line keeps its first half (too few fields), as a serial port read mid-line gives.
    """
    rng = np.random.default_rng(seed)
    torn = rng.random(len(lines)) < 1.0 / every
    out = list(BOOT_LINES)
    for line, cut in zip(lines, torn, strict=True):
        out.append(line[: max(4, len(line) // 3)] if cut else line)
    return out, ~torn


class PtyDevice:
    """A simulated serial device: a pseudo-terminal whose master side emits lines.

    ``path`` is the slave's name (what pyserial opens). ``emit(lines, rate)`` writes the
    lines with CR LF at ``rate`` Hz in a thread; ``done`` is set after the last one.
    """

    def __init__(self) -> None:
        import threading
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line editing: what a USB serial port gives
        self.path = os.ttyname(self.slave)
        self.done = threading.Event()
        self._thread = None

    def emit(self, lines: list[str], rate: float = 100.0) -> None:
        import threading
        import time

        def run() -> None:
            start = time.monotonic()
            for i, line in enumerate(lines):
                wait = start + i / rate - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                try:
                    os.write(self.master, (line + "\r\n").encode("ascii"))
                except OSError:  # closed: the test is over
                    return
            self.done.set()

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)
