"""ROS 1 / ROS 2 bag reading, on small bags written with rosbags' own writers.

Messages are built from rosbags' bundled type stores (ROS 2 Humble, ROS 1 Noetic),
serialised with ``Typestore.serialize_cdr`` / ``serialize_ros1`` and written with
``rosbags.rosbag2.Writer`` (SQLite3 and MCAP storage) and ``rosbags.rosbag1.Writer``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import magfit
from helpers import F_MG, ellipsoid_data
from magfit.core.errors import InputError, MagfitWarning
from magfit.io.ros import interpolate_onto, is_rosbag, read_rosbag

try:
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore
except ImportError:  # pragma: no cover - the test extra installs rosbags
    Writer1 = Writer2 = StoragePlugin = Stores = get_typestore = None

needs_rosbags = pytest.mark.skipif(Writer1 is None, reason="rosbags is not installed")

RAW_UT = ellipsoid_data(120, seed=7) / 10  # mG -> µT
MAG_T0_NS = 1_700_000_000_250_000_000  # header stamps, integer ns (as ROS stores them)


def _acc_line(t):
    return np.column_stack([0.2 * t, 1.0 - 0.1 * t, 9.81 + 0.0 * t])


def _messages(ts, ros1: bool):
    mf = ts.types["sensor_msgs/msg/MagneticField"]
    imu = ts.types["sensor_msgs/msg/Imu"]
    header = ts.types["std_msgs/msg/Header"]
    stamp = ts.types["builtin_interfaces/msg/Time"]
    vec = ts.types["geometry_msgs/msg/Vector3"]
    quat = ts.types["geometry_msgs/msg/Quaternion"]

    def hdr(t_ns, i):
        kw = {"seq": i} if ros1 else {}
        sec, ns = divmod(int(t_ns), 1_000_000_000)
        return header(**kw, stamp=stamp(sec=sec, nanosec=ns), frame_id="imu_link")

    mags = []
    for i, (x, y, z) in enumerate(RAW_UT * 1e-6):  # MagneticField is in tesla
        t = MAG_T0_NS + 20_000_000 * i  # 50 Hz
        msg = mf(
            header=hdr(t, i),
            magnetic_field=vec(x=x, y=y, z=z),
            magnetic_field_covariance=np.zeros(9),
        )
        mags.append((t, msg))
    imus = []
    t_imu = MAG_T0_NS - 10_000_000 + 5_000_000 * np.arange(4 * len(RAW_UT) + 4)  # 200 Hz
    for i, t in enumerate(t_imu):
        a = _acc_line(np.array([(t - MAG_T0_NS) * 1e-9]))[0]
        msg = imu(
            header=hdr(t, i),
            orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=vec(x=0.1, y=-0.2, z=0.3),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec(x=a[0], y=a[1], z=a[2]),
            linear_acceleration_covariance=np.zeros(9),
        )
        imus.append((t, msg))
    return mags, imus


def _write(writer, ts, ros1: bool, *, extra_mag_topic: bool = False, imu: bool = True):
    mags, imus = _messages(ts, ros1)
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    mt, it = "sensor_msgs/msg/MagneticField", "sensor_msgs/msg/Imu"
    c_mag = writer.add_connection("/imu/mag", mt, typestore=ts)
    c_imu = writer.add_connection("/imu/data", it, typestore=ts) if imu else None
    c_two = writer.add_connection("/mag2", mt, typestore=ts) if extra_mag_topic else None
    rows = [(t, c_mag, m, mt) for t, m in mags]
    if imu:
        rows += [(t, c_imu, m, it) for t, m in imus]
    if extra_mag_topic:
        rows += [(t, c_two, m, mt) for t, m in mags[:5]]
    for t, conn, msg, kind in sorted(rows, key=lambda r: r[0]):
        writer.write(conn, int(t), ser(msg, kind))


def _bag2(path, storage=None, **kw):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    storage = StoragePlugin.SQLITE3 if storage is None else storage
    with Writer2(path, version=9, storage_plugin=storage) as w:
        _write(w, ts, False, **kw)
    return path


def _bag1(path, **kw):
    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer1(path) as w:
        _write(w, ts, True, **kw)
    return path


def _check(rec):
    assert rec.unit == "uT" and len(rec) == len(RAW_UT)
    np.testing.assert_allclose(rec.mag, RAW_UT, rtol=1e-12)
    np.testing.assert_allclose(rec.t, 0.02 * np.arange(len(RAW_UT)), atol=2e-9)
    np.testing.assert_allclose(rec.acc, _acc_line(rec.t), atol=1e-6)
    np.testing.assert_allclose(rec.gyr, np.tile([0.1, -0.2, 0.3], (len(rec), 1)), atol=1e-12)


@needs_rosbags
def test_ros2_sqlite_folder_and_db3_file(tmp_path):
    bag = _bag2(tmp_path / "bag_sql")
    _check(read_rosbag(bag))
    (db3,) = bag.glob("*.db3")
    _check(read_rosbag(db3))


@needs_rosbags
def test_ros2_mcap(tmp_path):
    bag = _bag2(tmp_path / "bag_mcap", storage=StoragePlugin.MCAP)
    _check(read_rosbag(bag))
    (mcap,) = bag.glob("*.mcap")
    _check(magfit.io.read_any(mcap))


@needs_rosbags
def test_ros1_bag_and_fit(tmp_path):
    bag = _bag1(tmp_path / "log.bag")
    rec = magfit.io.read_any(bag)
    _check(rec)
    cal = magfit.fit(rec, "quadric", field_strength=F_MG / 10)
    assert cal.unit == "uT"
    np.testing.assert_allclose(np.linalg.norm(cal.apply(RAW_UT), axis=1), F_MG / 10, rtol=1e-9)


@needs_rosbags
def test_topic_selection(tmp_path):
    bag = _bag1(tmp_path / "two.bag", extra_mag_topic=True)
    with pytest.raises(InputError, match=r"several mag topics \(/imu/mag, /mag2\).*--mag-topic"):
        read_rosbag(bag)
    assert len(read_rosbag(bag, mag_topic="/mag2", use_imu=False)) == 5
    with pytest.raises(InputError, match="no topic '/nope'; topics: /imu/data"):
        read_rosbag(bag, mag_topic="/nope")
    with pytest.raises(InputError, match="has type sensor_msgs/msg/Imu, expected"):
        read_rosbag(bag, mag_topic="/imu/data")
    rec = read_rosbag(bag, mag_topic="/imu/mag", use_imu=False)
    assert rec.acc is None and len(rec) == len(RAW_UT)


@needs_rosbags
def test_bag_without_imu_and_without_mag(tmp_path):
    bag = _bag2(tmp_path / "mag_only", imu=False)
    rec = read_rosbag(bag)
    assert rec.acc is None and rec.gyr is None
    with pytest.raises(InputError, match="no topic '/imu/data'"):
        read_rosbag(bag, imu_topic="/imu/data")
    ts = get_typestore(Stores.ROS2_HUMBLE)
    empty = tmp_path / "no_mag"
    with Writer2(empty, version=9) as w:
        w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
    with pytest.raises(
        InputError, match=r"no sensor_msgs/msg/MagneticField topic; topics: /chatter"
    ):
        read_rosbag(empty)


@needs_rosbags
def test_partial_imu_span_drops_rows(tmp_path):
    ts = get_typestore(Stores.ROS1_NOETIC)
    mags, imus = _messages(ts, True)
    path = tmp_path / "late_imu.bag"
    with Writer1(path) as w:
        cm = w.add_connection("/mag", "sensor_msgs/msg/MagneticField", typestore=ts)
        ci = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        for t, m in mags:
            w.write(cm, int(t), ts.serialize_ros1(m, "sensor_msgs/msg/MagneticField"))
        for t, m in imus[200:]:  # IMU starts ~1 s late
            w.write(ci, int(t), ts.serialize_ros1(m, "sensor_msgs/msg/Imu"))
    with pytest.warns(MagfitWarning, match="outside the IMU topic's time span"):
        rec = read_rosbag(path)
    assert 0 < len(rec) < len(RAW_UT) and rec.t[0] == 0.0


@needs_rosbags
def test_errors(tmp_path):
    with pytest.raises(InputError, match="bag not found"):
        read_rosbag(tmp_path / "missing.bag")
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V1.0\n garbage")
    with pytest.raises(InputError, match="not a readable ROS bag"):
        read_rosbag(bad)


@needs_rosbags
def test_read_any_unit_conflict_and_cli(tmp_path, capsys):
    from magfit.cli.main import main

    bag = _bag1(tmp_path / "log.bag")
    with pytest.raises(InputError, match=r"in 'uT' .*--unit mG does not apply"):
        magfit.io.read_any(bag, unit="mG")
    assert main(["fit", str(bag), "--json", "--mag-topic", "/imu/mag"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["unit"] == "uT" and doc["n_samples"] == len(RAW_UT)


# ---------------------------------------------------------------------- no rosbags needed
def test_is_rosbag_and_interpolation(tmp_path):
    assert is_rosbag("x.bag") and is_rosbag("x.MCAP") and is_rosbag("x.db3")
    assert not is_rosbag("x.csv") and not is_rosbag(tmp_path)
    (tmp_path / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert is_rosbag(tmp_path)
    t_src = np.array([2.0, 0.0, 1.0, 1.0])  # unsorted, with a duplicate time
    v = np.array([[4.0], [0.0], [2.0], [99.0]])
    np.testing.assert_allclose(interpolate_onto(np.array([0.5, 1.5]), t_src, v), [[1.0], [3.0]])


def test_dataframe_input():
    """A pandas DataFrame goes straight into magfit.fit (io.recording_from_frame)."""
    pd = pytest.importorskip("pandas")
    frame = pd.DataFrame(RAW_UT, columns=["mx", "my", "mz"])
    frame["t"] = 0.02 * np.arange(len(frame))
    cal = magfit.fit(frame, "quadric", field_strength=F_MG / 10, unit="uT")
    assert cal.unit == "uT" and cal.n_samples == len(RAW_UT)
    np.testing.assert_allclose(np.linalg.norm(cal.apply(RAW_UT), axis=1), F_MG / 10, rtol=1e-9)
    other = pd.DataFrame(RAW_UT, columns=["Bx", "By", "Bz"])
    with pytest.raises(InputError, match="missing magnetometer column"):
        magfit.fit(other, "quadric")
    rec = magfit.io.recording_from_frame(other, mag_columns="Bx,By,Bz", unit="uT")
    assert magfit.fit(rec, "quadric").n_samples == len(RAW_UT)


def test_missing_rosbags_is_one_clear_error(monkeypatch, tmp_path):
    import sys

    from magfit.core.errors import MagfitError

    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    with pytest.raises(MagfitError, match=r"pip install 'magfit\[ros\]'"):
        read_rosbag(tmp_path / "x.bag")


@needs_rosbags
def test_real_recording_through_a_bag(tmp_path, data_dir):
    """The HMC5883L full-sphere recording (gauss) written as MagneticField (tesla) and read
    back: same samples in µT, and the fit equals the fit of the CSV up to the unit."""
    rec = magfit.read_csv(data_dir / "sunsided" / "full-sphere.csv.gz", unit="G")
    rec = rec.select(np.arange(0, len(rec), 4))
    ts = get_typestore(Stores.ROS2_HUMBLE)
    mf = ts.types["sensor_msgs/msg/MagneticField"]
    header = ts.types["std_msgs/msg/Header"]
    stamp = ts.types["builtin_interfaces/msg/Time"]
    vec = ts.types["geometry_msgs/msg/Vector3"]
    path = tmp_path / "real"
    with Writer2(path, version=9) as w:
        conn = w.add_connection("/mag", mf.__msgtype__, typestore=ts)
        for i, (x, y, z) in enumerate(rec.mag * 1e-4):  # gauss -> tesla
            t_ns = 1_000_000_000 + 13_000_000 * i
            sec, ns = divmod(t_ns, 1_000_000_000)
            msg = mf(
                header=header(stamp=stamp(sec=sec, nanosec=ns), frame_id="mag"),
                magnetic_field=vec(x=x, y=y, z=z),
                magnetic_field_covariance=np.zeros(9),
            )
            w.write(conn, t_ns, ts.serialize_cdr(msg, mf.__msgtype__))
    back = read_rosbag(path)
    np.testing.assert_allclose(back.mag, rec.mag * 100, rtol=1e-12)  # 1 G = 100 µT
    a, b = magfit.fit(rec, "quadric"), magfit.fit(back, "quadric")
    np.testing.assert_allclose(b.hard_iron_offset, a.hard_iron_offset * 100, rtol=1e-7)
    np.testing.assert_allclose(b.soft_iron_matrix, a.soft_iron_matrix / 100, rtol=1e-6)
