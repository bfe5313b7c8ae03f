"""Tests of magfit.io.datasets against the real recordings (conventions checked on the data)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magfit.cli.main import build_parser
from magfit.core.errors import InputError
from magfit.core.recording import Recording
from magfit.io import datasets


@pytest.fixture(scope="module")
def tyrex(data_dir):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {
            stem: datasets.load("tyrex", stem, root=data_dir)
            for stem in ("calib_mag_Nexus5_d1", *datasets.PAIRINGS["tyrex-d1"].tests)
        }


def _world(rec: Recording, vectors: np.ndarray) -> np.ndarray:
    """Rotate body vectors into the world frame with scipy (independent of magfit)."""
    ok = rec.ref_valid & np.all(np.isfinite(rec.quat), axis=1)
    rot = Rotation.from_quat(rec.quat[ok][:, [1, 2, 3, 0]])  # qw,qx,qy,qz → SciPy's x,y,z,w
    return rot.apply(vectors[ok])


def test_every_pairing_file_exists_and_reads_with_its_unit(data_dir):
    for pairing in datasets.PAIRINGS.values():
        calib, tests = pairing.paths(data_dir)
        assert calib.is_file()
        assert len(tests) == len(pairing.tests)
        assert all(p.is_file() for p in tests)
    rec = datasets.load("sunsided", "pan-along-x-pointing-forward", root=data_dir)
    assert rec.unit == "G"
    assert rec.quat is None
    # HMC5883L at gain 1.3 Ga: values are multiples of 1/1090 G (SOURCE.md)
    lsb = rec.mag * 1090.0
    assert np.max(np.abs(lsb - np.round(lsb))) < 1e-3


@pytest.mark.parametrize("dataset", ["tyrex", "broad"])
def test_reference_is_body_to_enu_and_acc_is_specific_force(data_dir, dataset):
    # rotating the accelerometer into the world frame must give +g on z (ENU, z up) for a
    # body → world quaternion and a specific-force accelerometer (gravity_sign = +1)
    ds = datasets.DATASETS[dataset]
    stem = datasets.PAIRINGS[f"{dataset}-d1" if dataset == "tyrex" else "broad-34"].tests[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = datasets.load(dataset, stem, root=data_dir)
    acc_world = _world(rec, ds.gravity_sign * rec.acc).mean(axis=0)
    assert ds.world == "enu"
    assert 9.4 < acc_world[2] < 10.1
    assert np.hypot(acc_world[0], acc_world[1]) < 0.2


def test_broad_reference_north_is_magnetic_north(data_dir):
    # SOURCE.md: the horizontal field in the first rest phase points along y (azimuth ≈ 0)
    rec = datasets.load("broad", "02_undisturbed_slow_rotation_B", root=data_dir)
    rest = rec.select(rec.t < 30.0)
    m = _world(rest, rest.mag)
    azimuth = np.degrees(np.arctan2(np.median(m[:, 0]), np.median(m[:, 1])))
    assert abs(azimuth) < 3.0


def test_tyrex_forward_axis_y_is_horizontal_in_every_walk(tyrex):
    # the heading of the phone's y axis is defined (not near vertical) in all three walks,
    # texting (phone flat) and AR (phone upright, landscape) alike
    for stem in datasets.PAIRINGS["tyrex-d1"].tests:
        rec = tyrex[stem]
        y_world = _world(rec, np.tile([0.0, 1.0, 0.0], (len(rec), 1)))
        assert np.median(np.abs(y_world[:, 2])) < 0.3, stem
    assert datasets.DATASETS["tyrex"].forward == "y"


def test_tyrex_baseline_offsets_are_androids_hard_iron_in_uT(tyrex):
    cols = datasets.DATASETS["tyrex"].baseline_offset_columns
    for stem, rec in tyrex.items():
        if "_Dist_" in stem:
            continue  # magnetic perturbations along the path: |m| up to 400 µT there
        off = np.column_stack([rec.extra[c] for c in cols])
        corrected = np.linalg.norm(rec.mag - off, axis=1)
        raw = np.linalg.norm(rec.mag, axis=1)
        assert np.median(raw) > 350.0, stem  # raw phone offset ≈ 400 µT
        assert 35.0 < np.median(corrected) < 55.0, stem  # ≈ Earth field after Android's bias


@pytest.mark.parametrize(
    ("dataset", "stem", "rows"),
    [
        ("sunsided", "unmoved-with-x-pointing-forward", slice(None)),
        ("ckexplorer", "acc_mag_log", slice(0, 50)),  # lies flat at the start (SOURCE.md)
    ],
)
def test_gravity_sign_turns_the_accelerometer_into_specific_force(data_dir, dataset, stem, rows):
    ds = datasets.DATASETS[dataset]
    rec = datasets.load(dataset, stem, root=data_dir)
    assert ds.gravity_sign == -1.0
    specific_force_z = np.median(ds.gravity_sign * rec.acc[rows, 2])
    assert 0.9 < specific_force_z < 1.1  # +1 g on the up axis, in g


@pytest.mark.parametrize("name", ["broad-32", "broad-34"])
def test_broad_windows_lie_inside_the_attached_magnet_phase(data_dir, name):
    # the magnet moves with the board, so the world-frame field changes by far more than
    # the undisturbed ±1 µT in both the fit and the test window, and not in the first rest
    pairing = datasets.PAIRINGS[name]
    rec = datasets.load("broad", pairing.calib, root=data_dir)
    rest = rec.select(rec.t < 30.0)
    rest_field = np.median(_world(rest, rest.mag), axis=0)
    for window in (pairing.fit_range, pairing.test_range):
        part = rec.time_slice(window)
        deviation = np.linalg.norm(_world(part, part.mag) - rest_field, axis=1)
        assert np.median(deviation) > 8.0, window
    assert pairing.fit_range[1] <= pairing.test_range[0]  # fit and test do not overlap


def test_load_time_range_keeps_start_and_drops_end(data_dir):
    rec = datasets.load(
        "broad", "34_disturbed_attached_magnet_3cm", root=data_dir, time_range=(45, 70)
    )
    assert rec.t.min() >= 45.0
    assert rec.t.max() < 70.0
    same = datasets.load(
        "broad", "34_disturbed_attached_magnet_3cm", root=data_dir, time_range="45:70"
    )
    np.testing.assert_array_equal(rec.mag, same.mag)
    # 285.714 Hz for 25 s
    assert abs(len(rec) - 25 * 285.714) < 3


def test_dataset_of_finds_the_folder(data_dir):
    path = datasets.find_file("tyrex", "calib_mag_Nexus5_d1", data_dir)
    assert datasets.dataset_of(path) is datasets.DATASETS["tyrex"]
    assert datasets.dataset_of("/tmp/somewhere/log.csv") is None


def test_errors_name_the_problem(data_dir, tmp_path):
    with pytest.raises(InputError, match="unknown dataset 'nope'"):
        datasets.find_file("nope", "x", data_dir)
    with pytest.raises(InputError, match="has no recording 'missing'"):
        datasets.find_file("tyrex", "missing", data_dir)
    with pytest.raises(InputError, match="data directory not found"):
        datasets.data_dir(tmp_path / "absent")
    with pytest.raises(InputError, match="no samples in time range"):
        datasets.load("tyrex", "calib_mag_Nexus5_d1", root=data_dir, time_range=(500, 600))


def test_data_dir_honours_magfit_data(monkeypatch, data_dir):
    monkeypatch.setenv("MAGFIT_DATA", str(data_dir))
    assert datasets.data_dir() == data_dir


def test_cli_args_parse_to_the_pairing_options(data_dir):
    for pairing in datasets.PAIRINGS.values():
        args = build_parser().parse_args(["compare", *pairing.cli_args(data_dir)])
        opts = pairing.options()
        assert args.world == opts["world"]
        assert args.forward == opts["forward"]
        assert args.gravity_sign == opts["gravity_sign"]
        assert args.unit == opts["unit"]
        fit = None if args.fit_range is None else tuple(map(float, args.fit_range.split(":")))
        assert fit == opts["fit_range"]
        cols = opts["baseline_offset_columns"]
        assert args.baseline_offset_columns == (None if cols is None else ",".join(cols))
        assert len(args.tests) == len(pairing.tests)
