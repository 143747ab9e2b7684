"""Confirmations in operator terms; moves shorter than 1 mm / 0.5 deg are neither asked nor sent
(the safety layer's rule, issue 37)."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.drivers.interfaces import RobotMode, RobotStatus
from sinref_app.drivers.safety import Box, MotionRequest, SafeRobot, SafetyLimits
from sinref_app.errors import SafetyViolation

WS = Box((-1.0, -1.0, 0.0), (1.0, 1.0, 1.0), "cell")


def _rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    R = np.eye(3)
    R[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return R


class FakeRobot:
    """Records the moves it is sent; goes where it is told at once."""

    def __init__(self) -> None:
        self.T = np.eye(4)
        self.T[:3, 3] = [0.4, 0.0, 0.4]
        self.q = np.zeros(6)
        self.sent: list[tuple[str, np.ndarray]] = []

    def status(self) -> RobotStatus:
        return RobotStatus(self.T.copy(), self.q.copy(), RobotMode.REMOTE, True, False)

    def T_flange2base(self):
        return self.T.copy()

    def joints(self):
        return self.q.copy()

    def move_linear(self, T, speed, accel, *, wait=True, timeout_s=60.0):
        self.sent.append(("linear", np.asarray(T)))
        self.T = np.asarray(T, float).copy()

    def move_joints(self, q, speed, accel, *, wait=True, timeout_s=60.0):
        self.sent.append(("joints", np.asarray(q)))
        self.q = np.asarray(q, float).copy()

    def stop(self):
        pass


def _safe(robot, asked, **kw):
    def confirm(req):
        asked.append(req)
        return True

    return SafeRobot(robot, SafetyLimits(workspace=WS, joint_lower=(-3.0,) * 6, joint_upper=(3.0,) * 6),
                     confirm=confirm, **kw)


def _offset(robot, dx=0.0, rz_deg=0.0):
    T = robot.T_flange2base()
    T[0, 3] += dx
    T[:3, :3] = _rot_z(rz_deg) @ T[:3, :3]
    return T


@pytest.mark.parametrize("dx, rz", [(0.0, 0.0), (0.0009, 0.0), (0.0, 0.4), (0.0007, 0.3)])
def test_a_tiny_linear_move_is_neither_asked_nor_sent(dx, rz):
    robot, asked = FakeRobot(), []
    safe = _safe(robot, asked)
    safe.move_linear(_offset(robot, dx, rz), 0.1, 0.5)
    assert asked == [] and robot.sent == []
    assert len(safe.skipped) == 1 and any("not sent" in e for e in safe.events)


@pytest.mark.parametrize("dx, rz", [(0.0011, 0.0), (0.0, 0.6), (0.05, 0.0)])
def test_a_move_of_1_mm_or_half_a_degree_is_asked_and_sent(dx, rz):
    robot, asked = FakeRobot(), []
    safe = _safe(robot, asked)
    safe.move_linear(_offset(robot, dx, rz), 0.1, 0.5)
    assert len(asked) == 1 and len(robot.sent) == 1 and safe.skipped == []


def test_a_tiny_move_outside_the_limits_is_still_refused():
    robot, asked = FakeRobot(), []
    safe = _safe(robot, asked)
    safe.fault = "operator stop: STOP pressed"
    with pytest.raises(SafetyViolation, match="Acknowledge"):  # the latched refusal says what to do
        safe.move_linear(robot.T_flange2base(), 0.1, 0.5)
    safe.fault = None
    with pytest.raises(SafetyViolation, match="exceeds the cap"):
        safe.move_linear(robot.T_flange2base(), 5.0, 0.5)


def test_tiny_joint_moves_with_and_without_forward_kinematics():
    robot, asked = FakeRobot(), []
    safe = _safe(robot, asked)  # no FK: only a joint change under 0.045 deg is tiny
    safe.move_joints(np.deg2rad([0.01, 0, 0, 0, 0, 0]), 0.2, 0.5)
    assert robot.sent == [] and asked == []
    safe.move_joints(np.deg2rad([0.3, 0, 0, 0, 0, 0]), 0.2, 0.5)
    assert len(robot.sent) == 1 and len(asked) == 1

    def fk(q):  # a 1 m long arm turning about z with the first joint
        T = np.eye(4)
        T[:3, :3] = _rot_z(np.rad2deg(q[0]))
        T[:3, 3] = T[:3, :3] @ [1.0, 0.0, 0.0]
        return T

    robot2, asked2 = FakeRobot(), []
    robot2.T = fk(np.zeros(6))
    safe2 = _safe(robot2, asked2, forward_kinematics=fk)
    safe2.limits = SafetyLimits(workspace=Box((-2.0, -2.0, -1.0), (2.0, 2.0, 1.0)), joint_lower=(-3.0,) * 6,
                                joint_upper=(3.0,) * 6)
    safe2.move_joints(np.deg2rad([0.04, 0, 0, 0, 0, 0]), 0.2, 0.5)  # 0.7 mm at 1 m: tiny
    assert robot2.sent == []
    safe2.move_joints(np.deg2rad([0.1, 0, 0, 0, 0, 0]), 0.2, 0.5)  # 1.7 mm: asked and sent
    assert len(robot2.sent) == 1 and len(asked2) == 1
    assert "Target TCP" in asked2[0].details(np.eye(4)) and "mm" in asked2[0].details(np.eye(4))


def test_the_confirmation_text_says_what_for_the_target_tcp_length_and_speed():
    robot = FakeRobot()
    st = robot.status()
    T = _offset(robot, 0.1, 10.0)
    req = MotionRequest("linear", T, st, 0.15, 0.5)
    T_tcp2flange = np.eye(4)
    T_tcp2flange[2, 3] = 0.2  # the TCP 200 mm along the flange's z
    text = req.details(T_tcp2flange, purpose="put the wrist camera over the calibration board")
    assert "What for: put the wrist camera over the calibration board" in text
    assert "x 500.0, y 0.0, z 600.0 mm" in text  # flange at (500, 0, 400) mm, TCP 200 mm above
    assert "yaw 10.0 deg" in text
    assert "Length: 100.0 mm, turning 10.0 deg" in text
    assert "Speed: 150 mm/s" in text
    assert "Joints" not in text  # a linear move lists no joint angles


def test_the_window_controller_names_the_purpose_of_a_job():
    from sinref_app.ui.controller import motion_purpose

    assert motion_purpose("camera over board") == "put the wrist camera over the calibration board"
    assert "cracker" in motion_purpose("view cracker") and "annotation" in motion_purpose("view cracker")
    assert motion_purpose("something else") == "the job 'something else'"
    assert motion_purpose(None) == ""
