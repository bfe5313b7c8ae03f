"""The live engine: its fits equal magfit.fit on the samples it names, rate, snapshot, controls."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

import magfit
from helpers import (
    F_MG,
    O_GEN,
    T_GEN,
    ellipsoid_data,
    inertial_data,
    paused_tumble,
    unit_vectors,
    with_junk,
)
from magfit.core.errors import InputError
from magfit.core.grid import COVERAGE_GRID
from magfit.live import engine as engine_module
from magfit.live.buffer import PER_CELL
from magfit.live.engine import EXPORT_NAMES, FIT_INTERVAL, MAX_POINTS, LiveEngine
from magfit.live.formats import LineDecoder, Samples
from magfit.outputs.export import export_calibration
from magfit.outputs.formats import FORMATS
from magfit.studies.simulate import simulate_scenario


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _assert_same_model(a: magfit.Calibration, b: magfit.Calibration, tol: float = 1e-9) -> None:
    scale = np.abs(b.hard_iron_offset).max()
    assert np.abs(a.hard_iron_offset - b.hard_iron_offset).max() <= tol * scale
    w = np.abs(b.soft_iron_matrix).max()
    assert np.abs(a.soft_iron_matrix - b.soft_iron_matrix).max() <= tol * w


def _poor_for_the_frame_only(quality) -> None:
    """Poor only because the data cannot measure the frame: the magnetometer's own part of
    the predicted error meets the target, and no reason but those two is given."""
    terms = quality.metrics["predicted_heading_error_terms_deg"]
    assert quality.verdict == "poor" and not quality.metrics["frame_determined"]
    assert math.sqrt(terms["total"] ** 2 - terms["frame"] ** 2) <= 1.5
    assert terms["frame"] > 1.5  # the prior alone exceeds the target
    assert len(quality.reasons) == 2
    assert "do not determine the rotation" in quality.reasons[1]


def _tumble(n: int = 3000, seed: int = 0) -> dict:
    return inertial_data(n, noise=1.0, seed=seed)


def test_final_fit_equals_magfit_fit_of_every_accepted_sample():
    data = _tumble()
    engine = LiveEngine(unit="mG", field=F_MG, fit_interval=0.0)
    for start in range(0, 3000, 250):
        engine.feed(Samples(data["mag"][start : start + 250], acc=data["acc"][start : start + 250]))
    cal, quality = engine.final()
    np.testing.assert_array_equal(engine.final_samples().mag, data["mag"])
    rec = magfit.Recording(data["mag"], acc=data["acc"], unit="mG")
    expected = magfit.fit(rec, "quadric", align=True, field_strength=F_MG)
    assert expected.diagnostics["alignment"]["applied"]  # the stream measures the frame
    _assert_same_model(cal, expected)
    assert cal.success and quality.verdict == "good"
    assert quality.metrics["frame"]["source"] == "accelerometer"
    assert cal.diagnostics["quality"]["verdict"] == "good"
    # and it recovers the truth (independent of the engine's own bookkeeping)
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_GEN * F_MG / cal.field_strength, compute_uv=False)
    np.testing.assert_allclose(sv, 1.0, atol=5e-3)
    assert np.abs(cal.hard_iron_offset - O_GEN).max() < 2.0


def test_beyond_the_store_the_final_fit_is_the_binned_buffer():
    y = ellipsoid_data(6000, noise=0.5, seed=3)
    engine = LiveEngine(field=F_MG, fit_interval=0.0, store_cap=5000)
    for start in range(0, 6000, 500):
        engine.feed(y[start : start + 500])
    used = engine.final_samples()
    assert len(used) <= PER_CELL * COVERAGE_GRID.n_cells < 6000
    rows = {tuple(r) for r in y}
    assert all(tuple(r) in rows for r in used.mag)
    cal, _ = engine.final()
    _assert_same_model(cal, magfit.fit(used.mag, "quadric", field_strength=F_MG))


def test_live_fit_equals_magfit_fit_of_the_buffer_it_used(monkeypatch):
    y = ellipsoid_data(2000, noise=0.5, seed=4)
    engine = LiveEngine(field=F_MG, fit_interval=1e9)  # no automatic fit
    engine.feed(y)
    used = engine._buffer.contents()
    engine.refit()
    _assert_same_model(engine.calibration(), magfit.fit(used.mag, "quadric", field_strength=F_MG))


def test_fits_run_at_the_fit_interval_of_the_stream():
    clock = FakeClock()
    engine = LiveEngine(field=F_MG, clock=clock)
    calls = []
    real = engine.refit
    engine.refit = lambda: (calls.append(clock.now), real())[1]
    y = ellipsoid_data(1000, noise=0.5, seed=5)
    for i in range(100):  # 10 s of a 100 Hz stream in 0.1 s blocks
        engine.feed(y[10 * i : 10 * i + 10])
        clock.now += 0.1
    gaps = np.diff(calls)
    assert len(calls) >= 20  # at least 2 Hz
    assert gaps.min() >= FIT_INTERVAL - 1e-9 and gaps.max() <= FIT_INTERVAL + 0.1 + 1e-9
    # the samples since the last fit are fitted once when due; then no new sample, no refit
    clock.now += 10.0
    engine.tick()
    n = len(calls)
    clock.now += 10.0
    engine.tick()
    assert len(calls) == n


def test_snapshot_contract():
    data = _tumble(2500, seed=1)
    engine = LiveEngine(unit="mG", field=F_MG, fit_interval=0.0)
    engine.feed(Samples(data["mag"], acc=data["acc"], read_time=123.5))
    engine.skipped(7)
    snap = engine.snapshot()
    json.dumps(snap, allow_nan=False)
    expected = {
        "seq", "n_samples", "n_accepted", "n_skipped", "unit", "raw", "calibrated", "coverage",
        "gauges", "verdict", "predicted_heading_error_deg", "advice", "heading_deg", "has_acc",
        "frozen", "fit_ok", "calibration", "last_sample_time", "formats", "frame_determined",
    }  # fmt: skip
    assert expected <= set(snap)
    assert (snap["n_accepted"], snap["n_skipped"], snap["n_samples"]) == (2500, 7, 2507)
    assert snap["unit"] == "mG" and snap["has_acc"] and snap["fit_ok"] and not snap["frozen"]
    assert snap["last_sample_time"] == 123.5
    assert snap["formats"] == list(FORMATS)
    raw, cal_pts = np.array(snap["raw"]), np.array(snap["calibrated"])
    assert 0 < len(raw) <= MAX_POINTS and raw.shape == cal_pts.shape
    norms = np.linalg.norm(cal_pts, axis=1)
    assert abs(np.median(norms) / F_MG - 1.0) < 0.01  # calibrated points in field units
    cov = snap["coverage"]
    assert len(cov["cells"]) == cov["n_lat"] * cov["n_lon"] == COVERAGE_GRID.n_cells
    assert cov["percent"] == pytest.approx(100.0 * np.count_nonzero(cov["cells"]) / 288)
    # the cells count the calibrated directions of the points shown
    np.testing.assert_array_equal(cov["cells"], COVERAGE_GRID.counts(cal_pts))
    assert [g["name"] for g in snap["gauges"]] == ["gaps", "variance", "wobble", "fit error"]
    q = engine.quality
    assert snap["verdict"] == q.verdict
    assert snap["predicted_heading_error_deg"] == pytest.approx(q.predicted_heading_error_deg)
    assert snap["gauges"][0]["value"] == pytest.approx(q.metrics["gaps_percent"])
    assert magfit.Calibration.from_dict(snap["calibration"]).allclose(engine.calibration())
    assert engine.snapshot() is snap  # nothing changed: the same snapshot
    assert engine.snapshot()["seq"] == snap["seq"]


def test_snapshot_before_any_fit():
    engine = LiveEngine()
    snap = engine.snapshot()
    json.dumps(snap, allow_nan=False)
    assert snap["n_accepted"] == 0 and snap["raw"] == [] and snap["verdict"] is None
    assert snap["calibration"] is None and not snap["fit_ok"] and snap["coverage"]["percent"] == 0
    assert snap["advice"] and snap["frame_determined"] is None
    engine.feed(unit_vectors(10, np.random.default_rng(0)))  # fewer than a fit needs
    assert engine.snapshot()["advice"] == snap["advice"]  # before a verdict: keep turning
    assert engine.calibration() is None and engine.snapshot()["n_accepted"] == 10


def test_heading_of_a_level_device_pointing_east():
    rng = np.random.default_rng(2)
    offset = np.array([0.3, -0.2, 0.1])
    engine = LiveEngine(fit_interval=0.0)
    u = unit_vectors(3000, rng)
    engine.feed(Samples(u + offset, acc=np.tile([0.0, 0.0, 9.81], (3000, 1))))
    # level FLU device, nose east: north on +y, the field dipping 60° (z down = -z)
    m = np.array([0.0, math.cos(math.radians(60)), -math.sin(math.radians(60))])
    engine.feed(Samples((m + offset)[None, :], acc=np.array([[0.0, 0.0, 9.81]])))
    assert engine.snapshot()["heading_deg"] == pytest.approx(90.0, abs=0.5)


def test_reset_and_freeze():
    y = ellipsoid_data(1500, noise=0.5, seed=6)
    engine = LiveEngine(field=F_MG, fit_interval=0.0)
    engine.feed(y[:1000])
    seq = engine.snapshot()["seq"]
    engine.set_frozen(True)
    engine.feed(y[1000:])
    snap = engine.snapshot()
    assert snap["frozen"] and snap["n_accepted"] == 1000 and snap["seq"] == seq + 1
    engine.set_frozen(False)
    engine.reset()
    snap = engine.snapshot()
    assert snap["n_accepted"] == 0 and snap["calibration"] is None and snap["raw"] == []
    assert len(engine.final_samples()) == 0
    assert not engine.final()[0].success


def test_layout_and_non_finite_samples_are_skipped():
    engine = LiveEngine(fit_interval=1e9)
    rng = np.random.default_rng(0)
    engine.feed(Samples(rng.normal(size=(5, 3)), acc=rng.normal(size=(5, 3))))
    engine.feed(rng.normal(size=(4, 3)))  # no accelerometer: another layout
    bad = rng.normal(size=(6, 3))
    bad[2, 1] = np.nan
    bad_acc = rng.normal(size=(6, 3))
    bad_acc[4, 0] = np.inf
    engine.feed(Samples(bad, acc=bad_acc))
    snap = engine.snapshot()
    assert (snap["n_accepted"], snap["n_skipped"]) == (9, 6)
    kept = engine.final_samples()
    assert np.all(np.isfinite(kept.mag)) and np.all(np.isfinite(kept.acc))


def test_export_every_format_through_the_exporter():
    data = _tumble(2500, seed=3)
    engine = LiveEngine(unit="mG", field=F_MG, fit_interval=0.0)
    with pytest.raises(InputError, match="no calibration"):
        engine.export("json")
    engine.feed(Samples(data["mag"], acc=data["acc"]))
    for fmt in FORMATS:
        approximate = fmt == "ros-madgwick"  # an offset-only format: refused unless asked
        if approximate:
            with pytest.raises(InputError, match="approximate"):
                engine.export(fmt)
        name, content = engine.export(fmt, approximate=approximate)
        assert name == EXPORT_NAMES[fmt]
        expected = export_calibration(engine.calibration(), fmt, approximate=approximate)
        assert content.decode() == expected
    assert engine.quality.verdict == "good"  # a good fit, exported as it is (no force)
    assert magfit.Calibration.from_json_text(engine.export("json")[1].decode()).allclose(
        engine.calibration()
    )
    with pytest.raises(InputError):
        engine.export("yaml")


def test_send_through_the_writer():
    engine = LiveEngine()
    with pytest.raises(InputError):
        engine.send(b"x")

    class Writer:
        name = "fake"
        writable = True
        got = b""

        def write(self, data: bytes) -> None:
            Writer.got += data

    engine.writer = Writer()
    engine.send(b"Cal1:0,0\r\n")
    assert Writer.got == b"Cal1:0,0\r\n"
    Writer.writable = False
    with pytest.raises(InputError, match="cannot be written"):
        engine.send(b"x")


def test_bad_method_or_option_fails_at_once():
    with pytest.raises(InputError):
        LiveEngine(method="nope")
    with pytest.raises(InputError):
        LiveEngine(method="rls", options={"forgetting": 2.0})
    with pytest.raises(InputError):
        LiveEngine(field=-1.0)


def test_replay_of_a_real_recording(data_dir):
    path = data_dir / "sunsided" / "full-sphere.csv.gz"
    if not path.exists():
        pytest.skip("sunsided/full-sphere.csv.gz not found")
    lines = gzip.open(path, "rb").read().splitlines()
    decoder = LineDecoder()
    engine = LiveEngine(fit_interval=0.0)
    for start in range(0, len(lines), 100):
        rows = decoder.decode(lines[start : start + 100])
        engine.feed(Samples.from_rows(rows), skipped=0)
    engine.feed(Samples.from_rows(decoder.finish()))
    assert decoder.format == "csv" and decoder.n_skipped == 1  # the header
    rec = magfit.read_csv(path)
    cal, quality = engine.final()
    assert engine.n_accepted == len(rec)
    _assert_same_model(cal, magfit.fit(rec, "quadric", align=True), tol=1e-6)
    # a continuous tumble: no still sample, and the gyro (deg/s, biased) does not fit the
    # magnetometer, so the frame is not measured and the verdict cannot be good
    assert not cal.diagnostics["alignment"]["applied"]
    assert quality.verdict == "poor" and not quality.metrics["frame_determined"]
    assert any("do not determine the rotation" in r for r in quality.reasons)
    # the live fits on the binned buffer agree with the full fit
    live = engine.calibration()
    assert engine.quality.verdict == "poor" and live.success
    assert (
        np.abs(live.hard_iron_offset - cal.hard_iron_offset).max()
        < 0.02 * np.abs(1.0 / np.linalg.eigvalsh(cal.soft_iron_matrix)).max()
    )


def test_every_second_fit_is_judged(monkeypatch):
    judged = []
    real = engine_module.judge
    monkeypatch.setattr(
        engine_module, "judge", lambda cal, rec, **kw: (judged.append(1), real(cal, rec, **kw))[1]
    )
    y = ellipsoid_data(2000, noise=0.5, seed=7)
    engine = LiveEngine(field=F_MG, fit_interval=1e9)
    engine.feed(y[:1000])
    for i in range(10):
        engine.feed(y[1000 + 100 * i : 1100 + 100 * i])
        engine.refit()
    assert (
        10 <= engine._n_fits <= 11
        and len(judged) == 1 + engine._n_fits // engine_module.JUDGE_EVERY
    )
    snap = engine.snapshot()
    assert snap["fit_ok"] and snap["verdict"] == "poor"  # magnetometer only
    _poor_for_the_frame_only(engine.quality)
    # the view says why, and that nothing but an accelerometer makes it good
    assert snap["frame_determined"] is False and not snap["has_acc"]
    assert snap["advice"] == engine_module.NO_ACC_ADVICE and engine.has_acc is False


def _uneven_feed(engine: LiveEngine, clock: FakeClock, seed: int) -> None:
    """The CSV board of tests/cli/test_live.py, decoded, fed in uneven blocks and time."""
    rec = simulate_scenario("paper-b", seed=2).recordings["calib"]
    lines = [",".join(f"{v:.4f}" for v in row) for row in np.c_[rec.acc, rec.gyr, rec.mag]]
    stream, _ = with_junk(lines, seed=1, every=25)
    decoder = LineDecoder()
    rng = np.random.default_rng(seed)
    i = 1  # the first line after opening is dropped
    while i < len(stream):
        n = int(rng.choice([1, 2, 5, 10, 50, 200]))
        rows = decoder.decode(stream[i : i + n])
        i += n
        clock.now += n / 100.0 * rng.choice([1, 1, 5])  # at times the machine is busy
        engine.feed(Samples.from_rows(rows))


def test_a_wild_early_fit_cannot_lock_the_buffer():
    # With this chunking an early fit from a short arc put the offset outside the data;
    # binning about it left 24 samples in four cells, below the fit minimum, for good
    # (the live verdict never came; `magfit live --until good` waited forever).
    # The board tumbles without a pause: no still sample, so the frame is not measured.
    clock = FakeClock()
    engine = LiveEngine(clock=clock)
    _uneven_feed(engine, clock, seed=10)
    assert len(engine._buffer) > 300
    _poor_for_the_frame_only(engine.quality)
    snap = engine.snapshot()
    assert snap["has_acc"] and snap["advice"] == engine_module.HOLD_STILL_ADVICE
    assert engine.snapshot()["coverage"]["percent"] > 40


@pytest.mark.parametrize("seed", [0, 1])
def test_a_tumble_with_pauses_reaches_good_live(seed):
    # the buffer keeps the pauses' still samples apart from the motion that passes through
    # their cells afterwards, so the live fit measures the frame and aligns into it
    rec = paused_tumble(seed=seed)
    engine = LiveEngine(unit="mG", fit_interval=0.0)
    good_at = None
    for start in range(0, len(rec), 20):
        stop = start + 20
        engine.feed(Samples(rec.mag[start:stop], acc=rec.acc[start:stop], gyr=rec.gyr[start:stop]))
        if good_at is None and engine.quality is not None and engine.quality.verdict == "good":
            good_at = stop
    q = engine.quality
    assert good_at is not None and q.verdict == "good"
    assert engine.snapshot()["frame_determined"] is True
    assert q.metrics["frame"]["source"] == "accelerometer"
    assert engine.calibration().diagnostics["alignment"]["applied"]
    # the engine's live fit without the still layer would not: the moving samples overwrite
    # the pauses (module docstring of magfit.live.buffer)
    plain = LiveEngine(unit="mG", fit_interval=0.0)
    plain._still = lambda block: None
    for start in range(0, len(rec), 20):
        stop = start + 20
        plain.feed(Samples(rec.mag[start:stop], acc=rec.acc[start:stop], gyr=rec.gyr[start:stop]))
    assert not plain.quality.metrics["frame_determined"]
