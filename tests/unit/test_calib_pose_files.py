"""Pose / pair / intrinsics file readers and the one-aruco-module rule."""

from __future__ import annotations

import json
import re
from pathlib import Path

from sinref_app.paths import shared_data_root

import numpy as np
import pytest

import sinref_app.calibration as calib_pkg
from sinref_app.cli import cmd_calib
from sinref_app.calibration.camera_model import load_camera
from sinref_app.calibration.pose_files import read_pairs, read_pose_file, write_pairs
from sinref_app.errors import CorruptFileError, InputError, IntrinsicsError, MissingFileError
from sinref_app.geometry.transforms import make_T, quat_xyzw_to_R, rotvec_to_R

CALIB = shared_data_root() / "calib"


def test_rosi_yaml_pose_read_by_key_name():
    T = read_pose_file(CALIB / "rosi_charuco_handeye" / "poses" / "0.yaml")
    # 0.yaml lists z, qz, qx, qw, qy in that order; the reader must go by name
    R = quat_xyzw_to_R([-0.518597252130659, 0.81563769080842988, 0.09319502827772819, 0.2389701531981282])
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.113074204220918, 0.5892802789268905, 0.652673790716681])


def test_json_pose_forms_and_errors(tmp_path):
    T = make_T(rotvec_to_R([0.1, -0.2, 0.3]), [0.4, 0.5, 0.6])
    (tmp_path / "a.json").write_text(json.dumps(T.tolist()))
    (tmp_path / "b.json").write_text(json.dumps({"T_flange2base": T.tolist()}))
    for f in ("a.json", "b.json"):
        np.testing.assert_allclose(read_pose_file(tmp_path / f), T)
    (tmp_path / "c.json").write_text(json.dumps({"x": 1, "y": 2, "z": 3}))
    with pytest.raises(InputError, match="qx"):
        read_pose_file(tmp_path / "c.json")
    (tmp_path / "d.json").write_text(json.dumps((T * 2).tolist()))
    with pytest.raises(InputError, match="rigid"):
        read_pose_file(tmp_path / "d.json")
    (tmp_path / "e.json").write_text("[[1, 2")
    with pytest.raises(CorruptFileError):
        read_pose_file(tmp_path / "e.json")
    with pytest.raises(MissingFileError):
        read_pose_file(tmp_path / "none.yaml")


def test_pairs_round_trip(tmp_path):
    A = [make_T(rotvec_to_R([0, 0, k]), [k, 0, 0]) for k in range(3)]
    B = [make_T(rotvec_to_R([k, 0, 0]), [0, k, 0]) for k in range(3)]
    write_pairs(tmp_path / "p.json", A, B)
    ra, rb = read_pairs(tmp_path / "p.json")
    np.testing.assert_allclose(np.array(ra), np.array(A), atol=1e-12)
    np.testing.assert_allclose(np.array(rb), np.array(B), atol=1e-12)
    (tmp_path / "q.json").write_text(json.dumps({"T_flange2base": []}))
    with pytest.raises(InputError, match="JSON list"):
        read_pairs(tmp_path / "q.json")


def test_intrinsics_readers(tmp_path):
    cam = load_camera(CALIB / "charuco_photos" / "tutorial_camera_charuco.yml")
    assert (cam.intrinsics.width, cam.intrinsics.height) == (640, 480) and len(cam.dist) == 5
    assert cam.intrinsics.fx == pytest.approx(452.5107, abs=1e-3)
    rosi = load_camera(CALIB / "rosi_charuco_handeye" / "cal_data.yaml", (1600, 1200))
    assert rosi.intrinsics.fy == pytest.approx(1356.14287) and rosi.dist == ()
    with pytest.raises(IntrinsicsError, match="image size"):
        load_camera(CALIB / "rosi_charuco_handeye" / "cal_data.yaml")
    (tmp_path / "k.json").write_text(json.dumps({"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}))
    assert load_camera(tmp_path / "k.json").K[0, 2] == 320
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 500, "fy": 500, "cx": 2000, "cy": 240, "width": 640, "height": 480}))
    with pytest.raises(IntrinsicsError, match="outside"):
        load_camera(tmp_path / "bad.json")


def test_only_one_module_touches_cv2_aruco():
    pkg = Path(calib_pkg.__file__).parent
    code_use = re.compile(r"cv2\.aruco\.\w+|from cv2 import aruco|import cv2\.aruco")
    files = list(pkg.rglob("*.py")) + [Path(cmd_calib.__file__)]
    users = sorted(p.name for p in files if code_use.search(p.read_text()))
    assert users == ["charuco.py"]
