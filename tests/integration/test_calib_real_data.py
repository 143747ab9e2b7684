"""Hand-eye on real data: ROS-I ChArUco eye-to-hand set and Tabb & Ahmad Yousef Dataset 1.

The numbers are printed (``pytest -s``) for the report.
"""

from __future__ import annotations


from sinref_app.paths import shared_data_root

import numpy as np
import pytest

from sinref_app.calibration.boards import T_board2legacy, load_board
from sinref_app.calibration.camera_model import load_camera
from sinref_app.calibration.handeye import calibrate_hand_eye
from sinref_app.calibration.pose_files import read_tabb_dataset
from sinref_app.calibration.workflows import handeye_from_folders
from sinref_app.geometry.transforms import invert_T, make_T, quat_xyzw_to_R, rotation_error_deg, translation_error

CALIB = shared_data_root() / "calib"
ROSI = CALIB / "rosi_charuco_handeye"

# cal_data.yaml guesses (the source's own estimate): T_camera2base and T_target2flange (old board frame)
CAM_GUESS = make_T(quat_xyzw_to_R([-0.048080, -0.558686, 0.827604, -0.025104]), [-0.019646, 1.27843, 0.283965])
TARGET_GUESS = make_T(quat_xyzw_to_R([-0.633597, 0.262427, 0.664998, 0.295794]), [0.063314, 0.119958, 0.211056])


@pytest.fixture(scope="module")
def rosi():
    board = load_board("rosi_charuco_5x7")
    cam = load_camera(ROSI / "cal_data.yaml", (1600, 1200))
    res, views = handeye_from_folders(ROSI / "images", ROSI / "poses", board, cam, "eye-to-hand")
    return board, res, views


def test_rosi_eye_to_hand_converges(rosi):
    board, res, views = rosi
    assert len(views) == 16 and res.n_pairs >= 15
    assert res.refinement["run"] and res.refinement["converged"], res.refinement
    assert all(v.pose.rms_px < 1.5 for v in views if v.pose is not None)
    s = res.residuals.summary()
    tr_mean = float(np.mean(res.residuals.trans_m))
    rot_mean = float(np.mean(res.residuals.rot_deg))
    d_t = translation_error(res.T_cam2base[:3, 3], CAM_GUESS[:3, 3])
    d_r = rotation_error_deg(res.T_cam2base[:3, :3], CAM_GUESS[:3, :3])
    # the upstream board frame is the pre-4.6 one: convert before comparing (README "Board frame pitfall")
    Y_old = res.T_board2flange @ T_board2legacy(board)
    y_t = translation_error(Y_old[:3, 3], TARGET_GUESS[:3, 3])
    y_r = rotation_error_deg(Y_old[:3, :3], TARGET_GUESS[:3, :3])
    print(f"\nROS-I eye-to-hand: refinement {res.refinement['message']} ({res.refinement['nfev']} evaluations)")
    print(f"method {res.method}, {res.n_pairs} pairs; residual per pair: translation median"
          f" {s['translation_mm']['median']:.2f} mm mean {tr_mean * 1e3:.2f} max {s['translation_mm']['max']:.2f},"
          f" rotation median {s['rotation_deg']['median']:.3f} deg mean {rot_mean:.3f} max {s['rotation_deg']['max']:.3f}")
    print(f"T_cam2base vs source estimate: {d_t * 1e3:.1f} mm, {d_r:.2f} deg; "
          f"T_target2flange (old frame) vs source: {y_t * 1e3:.1f} mm, {y_r:.2f} deg")
    for c in res.candidates:
        print(f"  {c.method:<10} score {c.score_m * 1e3:.2f} mm, vs source"
              f" {translation_error(c.X[:3, 3], CAM_GUESS[:3, 3]) * 1e3:.1f} mm"
              f" {rotation_error_deg(c.X[:3, :3], CAM_GUESS[:3, :3]):.2f} deg")
    # upstream acceptance (examples/extrinsic_hand_eye.cpp): mean camera->target difference < 6 mm, < 1.5 deg
    assert tr_mean < 0.006 and rot_mean < 1.5
    assert d_t < 0.025 and d_r < 2.0
    assert y_t < 0.025 and y_r < 3.0
    # image 15 is the known outlier (SOURCE.md): it is the worst pair and is reported
    assert int(np.argmax(res.residuals.trans_m)) == 15
    assert any("15.png is an outlier" in w for w in res.warnings)


def test_tabb_robot_world_hand_eye_agrees_with_authors():
    d = read_tabb_dataset(CALIB / "tabb_rwhec_ds1")
    assert len(d["T_base2gripper"]) == 88
    robot = [invert_T(B) for B in d["T_base2gripper"]]  # T_gripper2base
    res = calibrate_hand_eye(robot, d["T_world2cam"], "eye-in-hand")
    Z_ref, X_ref = d["T_gripper2cam"], d["T_base2world"]
    print("\nTabb DS1 vs authors' AA_RPI solution (Z = T_gripper2cam, X = T_base2world):")
    for c in res.candidates:
        Z, X = invert_T(c.X), invert_T(c.Y)
        zt, zr = translation_error(Z[:3, 3], Z_ref[:3, 3]), rotation_error_deg(Z[:3, :3], Z_ref[:3, :3])
        xt, xr = translation_error(X[:3, 3], X_ref[:3, 3]), rotation_error_deg(X[:3, :3], X_ref[:3, :3])
        print(f"  {c.method:<10} Z {zt * 1e3:5.1f} mm {zr:.3f} deg | X {xt * 1e3:5.1f} mm {xr:.3f} deg"
              f" | score {c.score_m * 1e3:.2f} mm")
        # OpenCV's own regression test on this data accepts < 1 deg and < 50 mm
        assert zr < 1.0 and xr < 1.0 and zt < 0.06 and xt < 0.06, c.method
    Z, X = invert_T(res.X), invert_T(res.Y)
    assert res.method == "refined"
    assert translation_error(Z[:3, 3], Z_ref[:3, 3]) < 0.035 and rotation_error_deg(Z[:3, :3], Z_ref[:3, :3]) < 0.5
    assert translation_error(X[:3, 3], X_ref[:3, 3]) < 0.035 and rotation_error_deg(X[:3, :3], X_ref[:3, :3]) < 0.5
    # the shah/li robot-world solutions agree with OpenCV's documented numbers (README): Shah Z 0.55 deg / 34.6 mm
    shah = next(c for c in res.candidates if c.method == "shah")
    Zs = invert_T(shah.X)
    assert translation_error(Zs[:3, 3], Z_ref[:3, 3]) == pytest.approx(0.0346, abs=0.002)
    assert rotation_error_deg(Zs[:3, :3], Z_ref[:3, :3]) == pytest.approx(0.55, abs=0.02)
