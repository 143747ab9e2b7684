"""The simulated cell's device backends: IK motion, eye-in-hand camera, physical grasping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sinref_app.drivers import sim
from sinref_app.drivers.interfaces import Gripper, GripState, RGBDCamera, Robot
from sinref_app.drivers.sim.cell import T_CAM2FLANGE
from sinref_app.errors import UnreachableError, SafetyViolation
from sinref_app.geometry.transforms import invert_T, make_T, rotation_angle
from sinref_app.sim.scene import charuco_board

URL = "sim://pytest-cell?objects=none&scale=0.5&seed=3"
DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # tool z pointing at the table


@pytest.fixture(scope="module")
def cell():
    c = sim.get_cell(URL)
    yield c
    sim.close_cell(URL)


def test_one_url_shares_one_cell_and_backends_meet_the_protocols(cell):
    cam, robot, grip = sim.open_camera(URL), sim.open_robot(URL), sim.open_gripper(URL)
    assert isinstance(cam, RGBDCamera) and isinstance(robot, Robot) and isinstance(grip, Gripper)
    assert cam.cell is robot.cell is grip.cell is cell is sim.get_cell(URL)
    assert sim.open_robot(URL) is robot
    assert sim.get_cell("sim://pytest-other?objects=none") is not cell
    sim.close_cell("sim://pytest-other?objects=none")


def test_robot_moves_tcp_by_ik_and_the_camera_moves_with_it(cell):
    robot, cam = sim.open_robot(URL), sim.open_camera(URL)
    cam.start()
    # look at the board's centre from 0.35 m above it
    T_b2w = cell.T_board2world
    centre = T_b2w[:3, :3] @ np.array([0.1, 0.14, 0.0]) + T_b2w[:3, 3]
    T_cam_goal = make_T(DOWN, centre + [0.0, 0.0, 0.35])
    T_goal = T_cam_goal @ invert_T(T_CAM2FLANGE)
    robot.move_linear(T_goal, 0.3, 1.0)
    T = robot.T_flange2base()
    assert np.linalg.norm(T[:3, 3] - T_goal[:3, 3]) < 0.002
    assert rotation_angle(T[:3, :3].T @ T_goal[:3, :3]) < np.radians(0.5)
    st = robot.status()
    assert not st.moving and st.servo_on and np.allclose(st.T_flange2base, T)
    frame = cam.get_frame()
    assert frame.rgb.shape == (240, 320, 3) and frame.depth_raw.dtype == np.uint16
    d = frame.depth_m
    assert abs(np.median(d[d > 0]) - 0.35) < 0.03  # the table is 0.35 m below the camera
    # the board seen by the wrist camera is where T_flange2base @ T_cam2flange says it is
    det = cv2.aruco.CharucoDetector(charuco_board())
    cc, ids, _, _ = det.detectBoard(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY))
    assert ids is not None and len(ids) >= 12
    ok, rvec, tvec = cv2.solvePnP(charuco_board().getChessboardCorners()[ids.ravel()], cc, frame.intrinsics.K, None)
    T_b2c = invert_T(T @ T_CAM2FLANGE) @ T_b2w
    assert ok and np.linalg.norm(tvec.ravel() - T_b2c[:3, 3]) < 0.004


def test_robot_refuses_targets_beyond_the_reach_and_with_servo_off(cell):
    robot = sim.open_robot(URL)
    far = make_T(DOWN, [1.5, 0.0, 0.3])
    with pytest.raises(UnreachableError, match="reach"):
        robot.move_linear(far, 0.2, 1.0)
    robot.set_servo(False)
    try:
        with pytest.raises(SafetyViolation, match="servo"):
            robot.move_linear(robot.T_flange2base(), 0.2, 1.0)
    finally:
        robot.set_servo(True)


def _pick(cell, robot, grip, name: str, offset_m: float) -> tuple[float, GripState, GripState]:
    """Planned top-down grasp at the object's centre (+ offset), lift 12 cm; returns
    (object height after the lift, state after closing, state after lifting)."""
    T_obj = cell.object_pose(name)
    T_tcp = make_T(DOWN, T_obj[:3, 3] + [offset_m, 0.0, 0.0])
    T_fl = T_tcp @ invert_T(cell.T_tcp2flange)
    above = T_fl.copy()
    above[2, 3] += 0.12
    robot.move_linear(above, 0.3, 1.0)
    grip.open()
    robot.move_linear(T_fl, 0.1, 1.0)
    closed = grip.close(force=0.5).state
    robot.move_linear(above, 0.1, 1.0)
    lifted = grip.status().state
    z = float(cell.object_pose(name)[2, 3])
    grip.open()
    cell.step(240)
    return z, closed, lifted


def test_gripper_physically_lifts_a_box_from_a_planned_grasp_and_misses_5cm_off(cell):
    robot, grip = sim.open_robot(URL), sim.open_gripper(URL)
    grip.initialize()
    cell.add_box("box", (0.04, 0.04, 0.06), make_T(np.eye(3), [0.5, 0.1, 0.03]), mass_kg=0.2)
    cell.step(60)
    z0 = float(cell.object_pose("box")[2, 3])
    z, closed, lifted = _pick(cell, robot, grip, "box", 0.0)
    assert closed is GripState.OBJECT_CAUGHT and lifted is GripState.OBJECT_CAUGHT
    assert z > z0 + 0.10  # carried up with the hand by friction alone
    assert abs(float(cell.object_pose("box")[2, 3]) - z0) < 0.005  # released: it fell back onto the table
    z, closed, lifted = _pick(cell, robot, grip, "box", 0.05)
    assert closed is GripState.ARRIVED and lifted is GripState.ARRIVED
    assert abs(z - z0) < 0.005


def test_grip_force_limit_decides_whether_a_heavy_slippery_box_is_held(cell):
    robot, grip = sim.open_robot(URL), sim.open_gripper(URL)
    grip.initialize()
    # 2 kg with low friction: 20 % of 140 N per finger cannot hold its weight, 100 % can
    cell.add_box("heavy", (0.05, 0.05, 0.06), make_T(np.eye(3), [0.45, -0.1, 0.03]), mass_kg=2.0, friction=0.2)
    cell.step(60)
    z0 = float(cell.object_pose("heavy")[2, 3])
    results = {}
    for force in (0.2, 1.0):
        T_obj = cell.object_pose("heavy")
        T_fl = make_T(DOWN, T_obj[:3, 3]) @ invert_T(cell.T_tcp2flange)
        above = T_fl.copy()
        above[2, 3] += 0.12
        robot.move_linear(above, 0.3, 1.0)
        grip.open()
        robot.move_linear(T_fl, 0.1, 1.0)
        assert grip.close(force=force).state is GripState.OBJECT_CAUGHT
        assert grip.force_n == pytest.approx(140.0 * force)
        robot.move_linear(above, 0.1, 1.0)
        results[force] = (float(cell.object_pose("heavy")[2, 3]) - z0, grip.status().state)
        grip.open()
        cell.step(240)
    assert results[0.2][0] < 0.03 and results[0.2][1] is GripState.OBJECT_DROPPED
    assert results[1.0][0] > 0.10 and results[1.0][1] is GripState.OBJECT_CAUGHT


def test_hand_eye_calibration_on_sim_frames_recovers_the_camera_mount(cell):
    """Eye-in-hand consistency: robot poses + board detections give back T_CAM2FLANGE."""
    from sinref_app.geometry.transforms import look_at

    robot, cam = sim.open_robot(URL), sim.open_camera(URL)
    cam.start()
    T_b2w = cell.T_board2world
    centre = T_b2w[:3, :3] @ np.array([0.1, 0.14, 0.0]) + T_b2w[:3, 3]
    board = charuco_board()
    det = cv2.aruco.CharucoDetector(board)
    R_g2b, t_g2b, R_t2c, t_t2c = [], [], [], []
    for dx, dy in ((0.0, 0.0), (0.12, 0.0), (-0.1, 0.05), (0.05, 0.12), (0.0, -0.1), (-0.08, -0.08)):
        T_cam = look_at(centre + [dx, dy, 0.36], centre, up=(1.0, 0.3, 0.0))
        robot.move_linear(T_cam @ invert_T(T_CAM2FLANGE), 0.4, 1.0)
        frame = cam.get_frame()
        cc, ids, _, _ = det.detectBoard(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY))
        assert ids is not None and len(ids) >= 10
        ok, rvec, tvec = cv2.solvePnP(board.getChessboardCorners()[ids.ravel()], cc, frame.intrinsics.K, None)
        T_g = robot.T_flange2base()
        R_g2b.append(T_g[:3, :3])
        t_g2b.append(T_g[:3, 3:])
        R_t2c.append(cv2.Rodrigues(rvec)[0])
        t_t2c.append(tvec)
    R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=cv2.CALIB_HAND_EYE_PARK)
    assert np.linalg.norm(t.ravel() - T_CAM2FLANGE[:3, 3]) < 0.005
    assert rotation_angle(R.T @ T_CAM2FLANGE[:3, :3]) < np.radians(1.0)
