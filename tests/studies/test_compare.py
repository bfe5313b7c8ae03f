"""Tests of magfit.studies.compare and ``magfit compare`` on the real recordings."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magfit.cli.main import main
from magfit.core.errors import InputError
from magfit.core.recording import Recording
from magfit.io import datasets
from magfit.methods.registry import available, describe
from magfit.studies.compare import (
    BEFORE,
    DEVICE,
    SLOW_METHODS,
    ComparisonResult,
    compare,
    default_methods,
    format_table,
)

PAPER = ("A", "B", "C", "Cp", "D", "Dp")
PAPER_KEYS = ("quadric", "nls-full", "twostep", "twostep-full", "nls-sum", "nls-sum-full")
NODIST_TEXTING, NODIST_AR, DIST_TEXTING = datasets.PAIRINGS["tyrex-d1"].tests


def _run(name: str, data_dir, methods=("quadric",), **extra) -> ComparisonResult:
    pairing = datasets.PAIRINGS[name]
    calib, tests = pairing.paths(data_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compare(calib, tests, methods=list(methods), **{**pairing.options(), **extra})


@pytest.fixture(scope="module")
def tyrex(data_dir):
    return _run("tyrex-d1", data_dir, methods=("quadric", "sphere"))


def _test(result: ComparisonResult, method: str, stem: str):
    row = result[method]
    return next(t for t in row.tests if stem in t.path)


def _azimuth_rmse_oracle(mag: np.ndarray, quat: np.ndarray) -> float:
    """Azimuth RMSE computed with scipy only (independent of magfit.attitude.heading/evaluate)."""
    world = Rotation.from_quat(np.asarray(quat)[:, [1, 2, 3, 0]]).apply(mag)  # scalar last
    az = np.arctan2(world[:, 0], world[:, 1])
    offset = math.atan2(np.sin(az).sum(), np.cos(az).sum())
    err = np.mod(az - offset + math.pi, 2 * math.pi) - math.pi
    return math.degrees(math.sqrt(np.mean(err**2)))


# ---------------------------------------------------------------- the accuracy goals
def test_tyrex_quadric_meets_the_heading_goals(tyrex):
    assert _test(tyrex, "quadric", NODIST_AR).azimuth_rmse_deg <= 4.0
    assert _test(tyrex, "quadric", NODIST_TEXTING).azimuth_rmse_deg <= 6.0
    for stem in (NODIST_AR, NODIST_TEXTING):
        raw = _test(tyrex, BEFORE, stem).azimuth_rmse_deg
        assert 90.0 < raw < 110.0  # ≈ uniform error (103.9°): the raw offset is ≈ 400 µT


@pytest.mark.parametrize(("name", "limit"), [("broad-32", 14.0), ("broad-34", 7.0)])
def test_broad_attached_magnet_quadric_fit_window_to_test_window(data_dir, name, limit):
    result = _run(name, data_dir)
    stem = datasets.PAIRINGS[name].tests[0]
    got = _test(result, "quadric", stem)
    assert got.azimuth_rmse_deg <= limit
    assert _test(result, BEFORE, stem).azimuth_rmse_deg > 2 * limit
    # the windows were applied: 25 s of fit and ≤ 23 s of test at 285.714 Hz
    assert abs(result.n_fit_samples - 25 * 285.714) < 3
    assert 0 < got.n_samples <= 23 * 285.714 + 2


def test_disturbed_walk_is_worse_than_its_undisturbed_twin(tyrex):
    for method in ("quadric", "sphere", DEVICE):
        dist = _test(tyrex, method, DIST_TEXTING)
        nodist = _test(tyrex, method, NODIST_TEXTING)
        assert dist.azimuth_rmse_deg > nodist.azimuth_rmse_deg + 10.0, method
        assert dist.heading_rmse_deg > nodist.heading_rmse_deg, method


def test_before_and_device_rows_match_a_scipy_oracle(data_dir, tyrex):
    cols = datasets.DATASETS["tyrex"].baseline_offset_columns
    rec = datasets.load("tyrex", NODIST_AR, root=data_dir)
    off = np.column_stack([rec.extra[c] for c in cols])
    assert rec.ref_valid.all()  # the oracle below uses every row
    raw = _azimuth_rmse_oracle(rec.mag, rec.quat)
    device = _azimuth_rmse_oracle(rec.mag - off, rec.quat)
    assert _test(tyrex, BEFORE, NODIST_AR).azimuth_rmse_deg == pytest.approx(raw, abs=1e-6)
    assert _test(tyrex, DEVICE, NODIST_AR).azimuth_rmse_deg == pytest.approx(device, abs=1e-6)
    # the calibrated row equals the oracle on the calibrated field too
    cal = tyrex["quadric"].calibration
    want = _azimuth_rmse_oracle(cal.apply(rec.mag), rec.quat)
    assert _test(tyrex, "quadric", NODIST_AR).azimuth_rmse_deg == pytest.approx(want, abs=1e-6)


def test_quadric_beats_androids_own_hard_iron_on_the_undisturbed_walks(tyrex):
    for stem in (NODIST_AR, NODIST_TEXTING):
        assert (
            _test(tyrex, "quadric", stem).azimuth_rmse_deg
            < _test(tyrex, DEVICE, stem).azimuth_rmse_deg
        )


# ---------------------------------------------------------------- every paper method, every file
@pytest.mark.parametrize("name", ["tyrex-d1", "broad-32", "broad-34", "sunsided"])
def test_every_paper_method_completes_or_reports_failure(data_dir, name):
    result = _run(name, data_dir, methods=PAPER + PAPER_KEYS)
    assert [r.method for r in result.results[-len(PAPER + PAPER_KEYS) :]] == list(
        PAPER + PAPER_KEYS
    )
    has_ref = datasets.DATASETS[datasets.PAIRINGS[name].dataset].has_reference
    for row in result.results:
        assert len(row.tests) == len(datasets.PAIRINGS[name].tests)
        if row.key is None:
            continue
        assert not row.message.startswith("internal error"), (row.method, row.message)
        if not row.success:
            assert row.message, row.method  # a failure always says why
            continue
        assert row.fit_time_s is not None and row.fit_time_s >= 0.0
        for t in row.tests:
            assert t.field_spread_pct is not None and math.isfinite(t.field_spread_pct)
            if has_ref:
                assert math.isfinite(t.azimuth_rmse_deg), (row.method, t.path)
                assert math.isfinite(t.heading_rmse_deg), (row.method, t.path)
            else:
                assert t.azimuth_rmse_deg is None and t.heading_rmse_deg is None


@pytest.mark.parametrize(
    ("dataset", "stem"), [("xio", "sensor_data"), ("ckexplorer", "acc_mag_log")]
)
def test_paper_methods_on_the_fixtures_without_reference(data_dir, dataset, stem):
    # xio never turns upside down (a quadric fit is a hyperboloid there): the full-matrix
    # fits must fail *with a message*, not crash; CK-Explorer has full coverage
    ds = datasets.DATASETS[dataset]
    path = datasets.find_file(dataset, stem, data_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = compare(
            path, [path], methods=PAPER + PAPER_KEYS, gravity_sign=ds.gravity_sign, unit=ds.unit
        )
    for row in result.results[1:]:
        assert not row.message.startswith("internal error"), (row.method, row.message)
        assert row.success or row.message, row.method
    if dataset == "xio":
        assert not result["A"].success and "hyperboloid" in result["A"].message
    else:
        for name in ("A", "quadric", "C", "nls-full"):
            # raw |m| varies by 32 % (0.4 G hard iron); an ellipsoid fit leaves ≈ 1.3 %
            assert result[name].tests[0].field_spread_pct < 2.0, name
        assert result[BEFORE].tests[0].field_spread_pct > 25.0


def test_sunsided_two_ccw_turns_and_a_rounder_field(data_dir):
    # no reference: the described motion of rotate-ccw-around-z is two counter-clockwise
    # 360° turns seen from above (compass heading falls by 720°); gravity_sign = −1
    result = _run("sunsided", data_dir, methods=("quadric",))
    turn = _test(result, "quadric", "rotate-ccw-around-z").heading_turn_deg
    assert turn == pytest.approx(-720.0, abs=20.0)
    for stem in ("rotate-ccw-around-z", "rotate-ccw-around-x", "roll-and-tilt"):
        before = _test(result, BEFORE, stem).field_spread_pct
        after = _test(result, "quadric", stem).field_spread_pct
        assert after < before / 3, stem
    # rolling about the forward x axis leaves its heading unchanged: a calibrated heading
    # wobbles less than the raw one
    roll_before = _test(result, BEFORE, "rotate-ccw-around-x").heading_sd_deg
    roll_after = _test(result, "quadric", "rotate-ccw-around-x").heading_sd_deg
    assert roll_after < roll_before / 2


# ---------------------------------------------------------------- selection and failure rows
def _synthetic(n: int = 400, planar: bool = False, seed: int = 0) -> Recording:
    """Level-ish rotations with a reference; raw = field + offset (known truth)."""
    rng = np.random.default_rng(seed)
    if planar:
        rot = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (n, 1)))
    else:
        rot = Rotation.random(n, random_state=seed)
    field_world = np.array([0.0, 20.0, -40.0])
    mag = rot.inv().apply(field_world) + np.array([30.0, -10.0, 5.0])
    acc = rot.inv().apply([0.0, 0.0, 9.81])
    return Recording(
        mag=mag,
        acc=acc,
        quat=rot.as_quat()[:, [3, 0, 1, 2]],  # SciPy's scalar last → qw,qx,qy,qz
        t=np.arange(n) * 0.01,
        unit="uT",
        source="synthetic-planar" if planar else "synthetic",
    )


def test_failed_fit_is_reported_not_dropped():
    calib = _synthetic(planar=True)
    test = _synthetic(seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = compare(calib, [test], methods=["quadric", "sphere"])
    failed = result["quadric"]
    assert failed.success is False
    assert "DegenerateDataError" in failed.message and "plane" in failed.message
    assert failed.tests[0].azimuth_rmse_deg is None
    assert failed.tests[0].message == "fit failed"
    assert [r.method for r in result.results] == [BEFORE, "quadric", "sphere"]
    assert result[BEFORE].tests[0].azimuth_rmse_deg > 1.0  # the raw row is still evaluated
    text = format_table(result)
    assert "failed fits:" in text and "quadric: DegenerateDataError" in text
    doc = result.to_dict()["results"][1]
    assert doc["success"] is False and "plane" in doc["message"]
    assert doc["tests"][0]["azimuth_rmse_deg"] is None


def test_exact_synthetic_data_give_zero_error():
    calib, test = _synthetic(seed=2), _synthetic(seed=3)
    result = compare(calib, [test], methods=["quadric"])
    assert result["quadric"].tests[0].azimuth_rmse_deg < 1e-6
    assert result["quadric"].tests[0].heading_rmse_deg < 1e-6
    assert result[BEFORE].tests[0].azimuth_rmse_deg > 10.0


def test_fit_and_test_ranges_select_rows():
    rec = _synthetic(n=1000, seed=4)  # t = 0 … 9.99 s
    result = compare(rec, [rec], methods=["quadric"], fit_range="0:4", test_range=(5.0, 7.5))
    assert result.n_fit_samples == 400
    assert result["quadric"].tests[0].n_samples == 250
    assert result.options["fit_range"] == (0.0, 4.0)
    with pytest.raises(InputError, match="no samples in time range"):
        compare(rec, [rec], methods=["quadric"], test_range="20:30")


def test_static_only_keeps_fewer_rows(data_dir):
    # BROAD 34: test on 72 s to the end, which includes the final rest phase
    full = _run("broad-34", data_dir, test_range=(72.0, 200.0))
    static = _run("broad-34", data_dir, test_range=(72.0, 200.0), static_only=True)
    n_full = full["quadric"].tests[0].n_samples
    n_static = static["quadric"].tests[0].n_samples
    assert 0 < n_static < n_full
    assert static.options["static_only"] is True


def test_default_methods_cover_keys_and_option_aliases():
    names = default_methods()
    keys = [k for k in available() if k not in SLOW_METHODS]
    assert names[: len(keys)] == keys
    assert not set(SLOW_METHODS) & set(names)
    rows = {r["name"]: r for r in describe()}
    for name in names[len(keys) :]:
        row = rows[name]
        assert row["alias_of"] is not None
        assert row["options"] != rows[row["alias_of"]]["options"]
    assert "A" in names  # the paper's raw-data quadric differs from `quadric`
    # no two default names fit the same key with the same options (C' and Cp are one)
    fitted = [(rows[n]["key"], json.dumps(rows[n]["options"], sort_keys=True)) for n in names]
    assert len(set(fitted)) == len(fitted)


def test_to_dict_follows_the_design_contract(tyrex):
    doc = json.loads(json.dumps(tyrex.to_dict(), allow_nan=False))
    methods = [r["method"] for r in doc["results"]]
    assert methods[:2] == [BEFORE, DEVICE]
    for r in doc["results"]:
        assert {"method", "success", "fit_time_s", "tests"} <= set(r)
        assert [t["path"] for t in r["tests"]] == doc["tests"]
        for t in r["tests"]:
            assert {"path", "heading_rmse_deg", "azimuth_rmse_deg"} <= set(t)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"world": "nwu"}, "`world` must be"),
        ({"forward": "w"}, "`forward` must be"),
        ({"gravity_sign": 0.5}, "`gravity_sign` must be"),
        ({"methods": "quadric,nope"}, "unknown method 'nope'"),
        ({"methods": ""}, "`methods` must be non-empty"),
        ({"baseline_offset_columns": "a,b"}, "needs 3 comma-separated"),
        ({"baseline_offset_columns": "a,b,c"}, "missing baseline offset column"),
        ({"fit_range": "5:1"}, "is empty"),
    ],
)
def test_bad_arguments_raise_input_error(kwargs, match):
    rec = _synthetic(n=50)
    with pytest.raises(InputError, match=match):
        compare(rec, [rec], **{"methods": ["quadric"], **kwargs})


def test_bad_tests_and_calib_types():
    rec = _synthetic(n=50)
    with pytest.raises(InputError, match="at least one test"):
        compare(rec, [], methods=["quadric"])
    with pytest.raises(InputError, match="`calib` must be a path or a Recording"):
        compare(42, [rec], methods=["quadric"])
    with pytest.raises(InputError, match="`metric` must be"):
        format_table(compare(rec, rec, methods=["quadric"]), metric="all")


# ---------------------------------------------------------------- command line
def test_cli_json(data_dir, capsys):
    args = datasets.PAIRINGS["broad-34"].cli_args(data_dir)
    code = main(["compare", *args, "--methods", "quadric,sphere", "--json"])
    out = capsys.readouterr().out
    assert code == 0
    doc = json.loads(out)
    rows = {r["method"]: r for r in doc["results"]}
    assert set(rows) == {BEFORE, "quadric", "sphere"}
    assert rows["quadric"]["success"] is True
    assert rows["quadric"]["tests"][0]["azimuth_rmse_deg"] <= 7.0
    assert rows["quadric"]["tests"][0]["path"].endswith("34_disturbed_attached_magnet_3cm.csv.gz")


def test_cli_table(data_dir, capsys):
    calib, tests = datasets.PAIRINGS["tyrex-d1"].paths(data_dir)
    code = main(
        [
            "compare",
            str(calib),
            str(tests[1]),
            "--forward",
            "y",
            "--methods",
            "quadric",
            "--unit",
            "uT",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    line = next(x for x in out.splitlines() if x.startswith("quadric"))
    head, azim = map(float, line.split()[1:3])
    assert azim <= 4.0 and head < 10.0


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--methods", "quadric,bogus"], "unknown method 'bogus'"),
        (["--fit-range", "9:3"], "is empty"),
        (["--baseline-offset-columns", "nope_x,nope_y,nope_z"], "missing baseline offset"),
        (["--world", "xyz"], "invalid choice"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(data_dir, capsys, extra, match):
    calib, tests = datasets.PAIRINGS["broad-34"].paths(data_dir)
    try:
        code = main(["compare", str(calib), str(tests[0]), *extra])
    except SystemExit as exc:  # argparse usage errors exit from the parser
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert match in err


def test_cli_missing_file(tmp_path, capsys):
    code = main(["compare", str(tmp_path / "none.csv"), str(tmp_path / "t.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "file not found" in err and len(err.strip().splitlines()) == 1


def test_no_reference_heading_stats_match_closed_forms():
    # a level FLU device (x forward, y left, z up) turning counter-clockwise about z by two
    # full turns: compass heading ψ(t) = 30° − 720°·t/T; field 20 µT north, 40 µT down
    n = 2001
    yaw = np.radians(np.linspace(0.0, 720.0, n))  # CCW rotation about z (up)
    psi = np.radians(30.0) - yaw  # compass heading (clockwise from north)
    north_body = np.column_stack([np.cos(psi), np.sin(psi), np.zeros(n)])  # FLU: north
    mag = 20.0 * north_body + [0.0, 0.0, -40.0]
    turning = Recording(mag=mag, acc=np.tile([0.0, 0.0, 9.81], (n, 1)), unit="uT")
    static = Recording(mag=mag[:1].repeat(50, axis=0), acc=np.tile([0.0, 0.0, 9.81], (50, 1)))
    result = compare(turning, [turning, static], methods=["sphere"])
    t_turn, t_static = result[BEFORE].tests
    assert t_turn.heading_turn_deg == pytest.approx(-720.0, abs=1e-6)
    assert t_turn.azimuth_rmse_deg is None and "no reference" in t_turn.message
    assert t_static.heading_mean_deg == pytest.approx(30.0, abs=1e-9)
    assert t_static.heading_sd_deg == pytest.approx(0.0, abs=1e-6)
    assert t_static.field_spread_pct == pytest.approx(0.0, abs=1e-9)
    # gravity reported instead of specific force: the same numbers with --gravity-sign
    flipped = Recording(mag=static.mag, acc=-static.acc)
    again = compare(turning, [flipped], methods=["sphere"], gravity_sign=-1)
    assert again[BEFORE].tests[0].heading_mean_deg == pytest.approx(30.0, abs=1e-9)
