"""Hand-eye on synthetic ground truth (rendered boards, detected, PnP) and on bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.calibration.boards import load_board
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.errors import DegenerateMotionError, MismatchedInputsError, TooFewPosesError
from sinref_app.calibration.handeye import ALL_METHODS, calibrate_hand_eye, mean_pose, motion_stats
from sinref_app.calibration.pose_plan import WorkspaceLimits, plan_eye_in_hand, plan_eye_to_hand
from sinref_app.calibration.synthetic import simulate_hand_eye
from sinref_app.errors import CalibrationError, InputError
from sinref_app.geometry.transforms import (
    invert_T,
    look_at,
    make_T,
    random_rotation,
    rotation_error_deg,
    rotvec_to_R,
    translation_error,
)

BOARD = load_board("sinref_a4_5x7")
CAM = CameraModel.from_K([[900, 0, 639.5], [0, 900, 479.5], [0, 0, 1]], 1280, 960)
# eye-in-hand truth: camera 8 cm off the flange axis, turned ~86 deg; board on the table (z into the table)
X_EIH = make_T(rotvec_to_R([0.05, -0.1, 1.5]), [0.03, -0.05, 0.08])
Y_EIH = make_T(rotvec_to_R([np.pi, 0, 0.3]), [0.6, 0.1, 0.0])
# eye-to-hand truth: camera 0.9 m above the table looking down; board on the wrist
X_ETH = look_at([0.8, 0.0, 0.9], [0.8, 0.0, 0.0], up=(1, 0, 0))
Y_ETH = make_T(rotvec_to_R([0.2, 0.1, 0.4]), [0.02, -0.1, 0.12])


@pytest.fixture(scope="module")
def eye_in_hand():
    return simulate_hand_eye("eye-in-hand", BOARD, CAM, X_EIH, Y_EIH, 15, seed=3)


@pytest.fixture(scope="module")
def eye_to_hand():
    return simulate_hand_eye("eye-to-hand", BOARD, CAM, X_ETH, Y_ETH, 15, seed=2)


@pytest.mark.parametrize("which", ["eye_in_hand", "eye_to_hand"])
def test_synthetic_truth_recovered_within_1mm_01deg(which, request):
    sim = request.getfixturevalue(which)
    res = calibrate_hand_eye(sim.T_flange2base, sim.T_board2cam, sim.setup, board_points_m=BOARD.corner_points())
    assert {c.method for c in res.candidates} == set(ALL_METHODS) | {"refined"}
    assert translation_error(res.X[:3, 3], sim.X_true[:3, 3]) < 1e-3
    assert rotation_error_deg(res.X[:3, :3], sim.X_true[:3, :3]) < 0.1
    assert translation_error(res.Y[:3, 3], sim.Y_true[:3, 3]) < 1e-3
    # the chosen one is the most constant board pose among the candidates
    assert res.residuals.points_rms_m == min(c.score_m for c in res.candidates)
    s = res.residuals.summary()
    # per-view scatter (PnP noise), larger than the error of the averaged result
    assert s["translation_mm"]["max"] < 1.5 and s["rotation_deg"]["max"] < 0.3
    assert res.warnings == ()
    if sim.setup == "eye-in-hand":
        assert res.T_cam2flange is res.X and res.T_board2base is res.Y
        with pytest.raises(AttributeError):
            res.T_cam2base
    else:
        assert res.T_cam2base is res.X and res.T_board2flange is res.Y


def test_every_method_exact_on_noise_free_poses():
    rng = np.random.default_rng(0)
    robot = [make_T(random_rotation(rng), rng.uniform(-0.5, 0.5, 3)) for _ in range(8)]
    cams = [invert_T(X_EIH) @ invert_T(T) @ Y_EIH for T in robot]
    res = calibrate_hand_eye(robot, cams, "eye-in-hand", do_refine=False)
    for c in res.candidates:
        assert translation_error(c.X[:3, 3], X_EIH[:3, 3]) < 1e-6, c.method
        assert rotation_error_deg(c.X[:3, :3], X_EIH[:3, :3]) < 1e-5, c.method


def test_plan_respects_limits_and_diversity():
    limits = WorkspaceLimits((0.2, -0.4, 0.2), (1.0, 0.6, 0.8))
    plan = plan_eye_in_hand(Y_EIH, BOARD, X_EIH, 12, limits=limits, camera=CAM)
    assert len(plan.T_flange2base) == 12
    assert all(limits.contains(T[:3, 3]) for T in plan.T_flange2base)
    assert plan.motion.max_rotation_deg > 30 and plan.motion.axis_spread_deg > 10
    # the board is seen from the front (in front of the camera)
    assert all(C[2, 3] > 0.3 for C in plan.T_board2cam)
    with pytest.raises(CalibrationError, match="workspace limits"):
        plan_eye_in_hand(Y_EIH, BOARD, X_EIH, 12, limits=WorkspaceLimits((0, 0, 2.0), (0.1, 0.1, 2.1)))
    plan2 = plan_eye_to_hand(X_ETH, BOARD, Y_ETH, 10, camera=CAM)
    assert plan2.motion.axis_spread_deg > 10 and len(plan2.T_board2cam) == 10


def test_degenerate_motion_is_refused():
    rng = np.random.default_rng(1)
    # pure translation
    robot = [make_T(np.eye(3), rng.uniform(-0.3, 0.3, 3)) for _ in range(6)]
    cams = [invert_T(X_EIH) @ invert_T(T) @ Y_EIH for T in robot]
    with pytest.raises(DegenerateMotionError, match="rotates at most"):
        calibrate_hand_eye(robot, cams)
    # rotations about one axis only
    robot = [make_T(rotvec_to_R([0, 0, a]), rng.uniform(-0.3, 0.3, 3)) for a in np.linspace(0, 1.2, 6)]
    cams = [invert_T(X_EIH) @ invert_T(T) @ Y_EIH for T in robot]
    with pytest.raises(DegenerateMotionError, match="one axis"):
        calibrate_hand_eye(robot, cams)


def test_weak_motion_gives_warnings():
    rng = np.random.default_rng(2)
    robot = [make_T(rotvec_to_R(rng.normal(0, 0.04, 3)), rng.uniform(-0.2, 0.2, 3)) for _ in range(5)]
    cams = [invert_T(X_EIH) @ invert_T(T) @ Y_EIH for T in robot]
    res = calibrate_hand_eye(robot, cams)
    text = " ".join(res.warnings)
    assert "little rotation" in text and "only 5 pose pairs" in text
    assert motion_stats(robot).max_rotation_deg < 15


def test_bad_inputs():
    T = np.eye(4)
    with pytest.raises(MismatchedInputsError, match="3 robot poses but 4 board poses"):
        calibrate_hand_eye([T] * 3, [T] * 4)
    with pytest.raises(TooFewPosesError, match="at least 3"):
        calibrate_hand_eye([T] * 2, [T] * 2)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match=r"T_board2cam\[1\]"):
        calibrate_hand_eye([T] * 3, [T, bad, T])
    with pytest.raises(ValueError, match="setup"):
        calibrate_hand_eye([T] * 3, [T] * 3, "eye-on-hand")


def test_mean_pose_of_identical_poses():
    T = make_T(rotvec_to_R([0.1, 0.2, 0.3]), [1, 2, 3])
    np.testing.assert_allclose(mean_pose([T, T, T]), T, atol=1e-12)
