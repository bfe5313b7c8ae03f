"""``magfit orient``: a simulated dance on disk → the oriented calibration → PX4 parameters."""

from __future__ import annotations

import json

import numpy as np
from scipy.spatial.transform import Rotation

import magfit
from magfit.cli.main import main
from magfit.io.tables import write_csv
from magfit.studies.simulate import (
    SensorModel,
    hand_trajectory,
    random_holds_trajectory,
    record,
    yaw_steps_trajectory,
)

# ROLL_180 (enum 8 in both tables): h_mag = diag(1, -1, -1) h_body
MOUNT = np.diag([1.0, -1.0, -1.0])


def _sensor() -> SensorModel:
    return SensorModel(misalignment_deg=np.degrees(Rotation.from_matrix(MOUNT.T).as_rotvec()))


def test_orient_then_export(tmp_path, capsys):
    rng = np.random.default_rng(21)
    calib = record(hand_trajectory(rng), _sensor(), rng)
    cal_path = tmp_path / "cal.json"
    magfit.fit(calib, "quadric").to_json(cal_path)
    dance = tmp_path / "dance.csv"
    write_csv(record(random_holds_trajectory(rng), _sensor(), rng), dance)
    out = tmp_path / "oriented.json"
    args = ["orient", str(cal_path), str(dance), "-o", str(out), "--unit", "mG", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["determined"] and doc["nearest"]["px4"]["value"] == 8
    oriented = magfit.Calibration.from_json(out)
    assert oriented.frame == "aligned"
    assert main(["export", str(out), "--format", "px4"]) == 0
    assert "\tCAL_MAG0_ROT\t8\t6" in capsys.readouterr().out
    assert main(["orient", str(cal_path), str(dance), "--unit", "mG"]) == 0
    text = capsys.readouterr().out
    assert "nearest CAL_MAGn_ROT 8 (ROTATION_ROLL_180)" in text and "determined      yes" in text


def test_orient_refuses_level_holds(tmp_path, capsys):
    rng = np.random.default_rng(22)
    cal_path = tmp_path / "cal.json"
    magfit.fit(record(hand_trajectory(rng), _sensor(), rng), "quadric").to_json(cal_path)
    level = tmp_path / "level.csv"
    write_csv(record(yaw_steps_trajectory(rng), _sensor(), rng), level)
    out = tmp_path / "oriented.json"
    args = ["orient", str(cal_path), str(level), "-o", str(out), "--source", "acc"]
    assert main(args) == 1
    assert "NO: attitude diversity" in capsys.readouterr().out
    assert not out.exists()
    assert main(["orient", str(cal_path), str(tmp_path / "missing.csv")]) == 2
