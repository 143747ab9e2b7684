"""Hand-eye pairs in the inverse convention: a message naming the mistake (exit 2), never a traceback."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from sinref_app.calibration import handeye
from sinref_app.calibration.handeye import PoseConventionError, calibrate_hand_eye
from sinref_app.calibration.pose_files import read_pairs, read_tabb_dataset, write_pairs
from sinref_app.errors import CalibrationError, InputError
from sinref_app.geometry.transforms import invert_T


@pytest.fixture(scope="module")
def tabb(shared_data):
    """Tabb DS1 as eye-in-hand pairs: 88 real robot poses and camera-board poses (metres)."""
    d = read_tabb_dataset(shared_data / "calib" / "tabb_rwhec_ds1")
    return [invert_T(B) for B in d["T_base2gripper"]][:30], d["T_world2cam"][:30]


def test_the_right_convention_still_calibrates(tabb):
    res = calibrate_hand_eye(*tabb, "eye-in-hand", do_refine=False)
    assert np.median(res.residuals.trans_m) < 0.010


@pytest.mark.parametrize("flip, needle", [
    ("camera", "T_cam2board (the camera in the board frame)"),
    ("robot", "the robot poses are inverted (T_base2flange"),
])
def test_inverse_convention_pairs_are_named(tabb, flip, needle):
    robot, cams = tabb
    if flip in ("camera", "both"):
        cams = [invert_T(C) for C in cams]
    if flip in ("robot", "both"):
        robot = [invert_T(T) for T in robot]
    with pytest.raises(PoseConventionError, match="do not fit as given") as e:
        calibrate_hand_eye(robot, cams, "eye-in-hand", do_refine=False)
    assert needle in str(e.value)


def test_the_command_line_exits_2_with_one_line(tabb, tmp_path):
    robot, cams = tabb
    pairs = write_pairs(tmp_path / "pairs.json", robot, [invert_T(C) for C in cams])
    proc = subprocess.run([sys.executable, "-m", "sinref_app", "calib", "handeye", "--pairs", str(pairs),
                           "--setup", "eye-in-hand", "--out", str(tmp_path / "he.json")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr and "T_cam2board" in lines[0]
    assert not (tmp_path / "he.json").exists()


def test_both_inverted_swaps_camera_and_board_and_is_warned_about(tabb):
    """X = inv(M) Y inv(C): the same equation with X and Y swapped, so the fit cannot reject it;
    the result puts the 'camera' metres from the flange, which is warned about."""
    robot, cams = tabb
    good = calibrate_hand_eye(robot, cams, "eye-in-hand", do_refine=False)
    assert not any("swap roles" in w for w in good.warnings)
    res = calibrate_hand_eye([invert_T(T) for T in robot], [invert_T(C) for C in cams], "eye-in-hand", do_refine=False)
    assert any("swap roles" in w for w in res.warnings)
    assert np.linalg.norm(res.X[:3, 3] - good.Y[:3, 3]) < 0.05  # X is the board's pose in the base


def test_a_solver_returning_nan_is_a_failed_method_not_a_traceback(tabb, monkeypatch):
    """The issue's traceback: a solver's NaN reached the SVD in orthonormalize (LinAlgError)."""
    real = cv2.calibrateHandEye

    def nan_for_park(*a, method, **kw):
        R, t = real(*a, method=method, **kw)
        return (np.full((3, 3), np.nan), t) if method == cv2.CALIB_HAND_EYE_PARK else (R, t)

    monkeypatch.setattr(handeye.cv2, "calibrateHandEye", nan_for_park)
    res = calibrate_hand_eye(*tabb, "eye-in-hand", do_refine=False)
    assert "park" not in {c.method for c in res.candidates}
    assert any("park: non-finite result" in w for w in res.warnings)
    monkeypatch.setattr(handeye.cv2, "calibrateHandEye", lambda *a, **kw: (np.full((3, 3), np.nan), np.zeros((3, 1))))
    with pytest.raises(CalibrationError, match="every hand-eye method failed"):
        calibrate_hand_eye(*tabb, "eye-in-hand", methods=("tsai", "park"), do_refine=False)


def test_pairs_files_may_name_the_inverse_poses(tabb, tmp_path):
    import json

    robot, cams = tabb
    entries = [{"T_base2flange": invert_T(r).tolist(), "T_cam2board": invert_T(c).tolist()} for r, c in zip(robot, cams)]
    (tmp_path / "inv.json").write_text(json.dumps(entries))
    r2, c2 = read_pairs(tmp_path / "inv.json")
    # the transcribed rotations are orthonormal to ~1e-6 (6 decimals), so inv(inv(T)) differs by that much
    assert np.allclose(r2[0], robot[0], atol=1e-5) and np.allclose(c2[-1], cams[-1], atol=1e-5)
    (tmp_path / "both.json").write_text(json.dumps([{**entries[0], "T_board2cam": cams[0].tolist()}]))
    with pytest.raises(InputError, match="gives both 'T_board2cam' and its inverse 'T_cam2board'"):
        read_pairs(tmp_path / "both.json")
