"""Versioned calibration files: round trip, backups, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sinref_app.calibration.errors import CalibrationFileError
from sinref_app.calibration.store import load_calibration, make_record, save_calibration
from sinref_app.errors import MissingFileError
from sinref_app.geometry.transforms import make_T, rotvec_to_R


def he_record(tx=0.03):
    X = make_T(rotvec_to_R([0.1, 0.2, 0.3]), [tx, 0.0, 0.1])
    Y = make_T(np.eye(3), [0.5, 0.0, 0.0])
    return make_record("hand_eye", {"setup": "eye-in-hand", "method": "park", "T_cam2flange": X, "T_board2base": Y},
                       {"rotation_deg": {"median": 0.1}}, {"n_pairs": 12}, ["a warning"])


def test_round_trip_and_backups(tmp_path):
    p = tmp_path / "cell" / "handeye.json"
    path, backup = save_calibration(p, he_record(0.03))
    assert backup is None
    rec = load_calibration(path, kind="hand_eye")
    assert rec["version"] == 1 and rec["units"]["length"] == "m"
    assert rec["created_utc"].endswith("Z") and "opencv" in rec["software"]
    assert "camera frame" in rec["frames"]["T_cam2flange"]
    assert isinstance(rec["result"]["T_cam2flange"], np.ndarray)
    assert rec["result"]["T_cam2flange"][0, 3] == pytest.approx(0.03)
    assert rec["inputs"]["n_pairs"] == 12 and rec["warnings"] == ["a warning"]
    # a second save keeps the first one
    _, backup = save_calibration(p, he_record(0.04))
    assert backup is not None and backup.exists()
    assert json.loads(backup.read_text())["result"]["T_cam2flange"][0][3] == pytest.approx(0.03)
    assert load_calibration(p)["result"]["T_cam2flange"][0, 3] == pytest.approx(0.04)
    _, backup2 = save_calibration(p, he_record(0.05))
    assert backup2 != backup and backup.exists()
    assert not list(p.parent.glob("*.tmp"))  # atomic writes leave no temp files


def test_loading_validates(tmp_path):
    good = json.loads(json.dumps(he_record(), default=lambda o: o.tolist()))
    cases = {
        "version": ({**good, "version": 7}, "version"),
        "schema": ({**good, "schema": "other"}, "schema"),
        "kind": ({**good, "kind": "magic"}, "kind"),
        "units": ({**good, "units": {"length": "mm"}}, "length unit"),
        "rigid": ({**good, "result": {**good["result"], "T_cam2flange": np.diag([2, 1, 1, 1]).tolist()}}, "rigid"),
        "missing": ({**good, "result": {"setup": "eye-in-hand", "T_board2base": good["result"]["T_board2base"]}},
                    "lacks T_cam2flange"),
    }
    for name, (rec, msg) in cases.items():
        f = tmp_path / f"{name}.json"
        f.write_text(json.dumps(rec))
        with pytest.raises(CalibrationFileError, match=msg):
            load_calibration(f)
    f = tmp_path / "good.json"
    f.write_text(json.dumps(good))
    with pytest.raises(CalibrationFileError, match="expected tcp"):
        load_calibration(f, kind="tcp")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(CalibrationFileError, match="cannot read"):
        load_calibration(tmp_path / "broken.json")
    with pytest.raises(MissingFileError):
        load_calibration(tmp_path / "none.json")


def test_make_record_refuses_non_rigid_results():
    with pytest.raises(CalibrationFileError):
        make_record("tcp", {"T_flange2tool": np.zeros((4, 4))}, {}, {})
