"""Robot contract: the same tests against every backend (HSES emulator over UDP; sim:// when present)."""

from __future__ import annotations

import time

import numpy as np

from sinref_app.drivers.interfaces import Robot, RobotMode, RobotStatus
from sinref_app.geometry.transforms import check_T


def test_robot_satisfies_protocol_and_reports_state(robot_backend):
    robot, _ = robot_backend
    assert isinstance(robot, Robot)
    st = robot.status()
    assert isinstance(st, RobotStatus)
    check_T(st.T_flange2base)
    assert isinstance(st.mode, RobotMode) and isinstance(st.alarms, tuple)
    assert np.allclose(robot.T_flange2base(), st.T_flange2base, atol=1e-6)
    assert robot.joints().ndim == 1 and robot.joints().size >= 6


def test_servo_on_then_linear_move_arrives(robot_backend, pose_close):
    robot, _ = robot_backend
    robot.set_servo(True)
    assert robot.status().servo_on
    T0 = robot.T_flange2base()
    T1 = T0.copy()
    T1[:3, 3] += [0.02, -0.01, 0.015]
    robot.move_linear(T1, 0.2, 1.0, timeout_s=10)
    st = robot.status()
    assert not st.moving
    assert pose_close(st.T_flange2base, T1), st.T_flange2base[:3, 3]
    assert not pose_close(st.T_flange2base, T0)


def test_joint_move_arrives(robot_backend):
    robot, _ = robot_backend
    robot.set_servo(True)
    q0 = robot.joints()
    q1 = q0.copy()
    q1[:5] += [0.1, -0.05, 0.05, 0.0, 0.1]
    robot.move_joints(q1, 0.5, 1.0, timeout_s=10)
    assert np.allclose(robot.joints(), q1, atol=2e-3)


def test_stop_halts_a_running_move_and_reset_allows_the_next(robot_backend, pose_close):
    robot, emu = robot_backend
    robot.set_servo(True)
    T0 = robot.T_flange2base()
    T1 = T0.copy()
    T1[0, 3] += 0.10
    robot.move_linear(T1, 0.05, 0.5, wait=False)  # 2 s move
    if emu is not None:
        assert emu.move_started.wait(2)
    robot.stop()
    # a real arm decelerates after HOLD: wait (bounded) until it reports standstill
    deadline = time.monotonic() + 3.0
    while robot.status().moving:
        assert time.monotonic() < deadline, "robot still moving 3 s after stop()"
        time.sleep(0.02)
    T_stop = robot.T_flange2base()
    assert not pose_close(T_stop, T1)
    assert np.allclose(robot.T_flange2base(), T_stop, atol=1e-3)  # it stays put
    robot.reset_alarms()
    T2 = T_stop.copy()
    T2[2, 3] += 0.01
    robot.move_linear(T2, 0.2, 1.0, timeout_s=10)
    assert pose_close(robot.T_flange2base(), T2)
