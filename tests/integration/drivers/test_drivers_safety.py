"""Safety layer against a real protocol peer (the HSES emulator): refusals carry the reason, nothing
is clamped, nothing is sent for a refused, declined or dry-run motion."""

from __future__ import annotations

import importlib.util
import time

import numpy as np
import pytest

from sinref_app.drivers import hses_protocol as hp
from sinref_app.drivers.safety import Box, MotionRequest, SafeRobot, SafetyLimits
from sinref_app.errors import DeviceTimeoutError, SafetyViolation

WS = Box((0.3, -0.3, 0.1), (0.8, 0.3, 0.7), "bench")  # emulator home flange is at (0.5, 0, 0.4)


@pytest.fixture
def robot(hses_robot):
    hses_robot.set_servo(True)
    return hses_robot


def _moves(emu) -> int:
    return len(emu.commands(hp.CMD_MOVE_CARTESIAN)) + len(emu.commands(hp.CMD_MOVE_PULSE))


def _target(robot, dx=0.0, dy=0.0, dz=0.0):
    T = robot.T_flange2base()
    T[:3, 3] += [dx, dy, dz]
    return T


def test_target_outside_workspace_is_rejected_with_reason(robot, hses_emu):
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True)
    with pytest.raises(SafetyViolation, match=r"leaves the workspace at \[0.5, 0.0, 0.75\]"):
        safe.move_linear(_target(robot, dz=0.35), 0.1, 0.5)
    assert _moves(hses_emu) == 0  # never clamped to the boundary and sent


def test_tool_points_are_checked_too(robot, hses_emu):
    # a finger tip 0.35 m along the flange z axis (pointing down) is below the box floor at z = 0.1
    lim = SafetyLimits(workspace=WS, tool_points=((0, 0, 0), (0, 0, 0.35)))
    safe = SafeRobot(robot, lim, assume_yes=True)
    with pytest.raises(SafetyViolation, match="leaves the workspace"):
        safe.move_linear(_target(robot, dx=0.01), 0.1, 0.5)
    assert _moves(hses_emu) == 0


def test_straight_path_through_keep_out_is_rejected(robot, hses_emu):
    pillar = Box((0.58, -0.3, 0.1), (0.62, 0.3, 0.7), "pillar")
    safe = SafeRobot(robot, SafetyLimits(workspace=WS, keep_out=(pillar,)), assume_yes=True)
    with pytest.raises(SafetyViolation, match="path to the target enters keep-out zone pillar"):
        safe.move_linear(_target(robot, dx=0.2), 0.1, 0.5)  # both ends are outside the pillar
    assert _moves(hses_emu) == 0
    safe.move_linear(_target(robot, dx=0.05), 0.2, 0.5, timeout_s=10)  # short of the pillar: fine
    assert _moves(hses_emu) == 1


@pytest.mark.parametrize("speed, accel, what", [(0.26, 0.5, "linear speed 0.26"), (0.1, 2.0, "linear acceleration"),
                                                (0.0, 0.5, "must be positive")])
def test_speed_and_accel_caps_refuse_rather_than_clamp(robot, hses_emu, speed, accel, what):
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True)
    with pytest.raises(SafetyViolation, match=what):
        safe.move_linear(_target(robot, dx=0.01), speed, accel)
    assert _moves(hses_emu) == 0


def test_default_cap_is_reduced_speed(robot, hses_emu):
    """By default moves are held to ISO 10218-1 reduced speed, 250 mm/s: a move at 0.25 m/s is
    accepted, one at 0.251 m/s refused (behaviour, not the constant against its own definition)."""
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True, dry_run=True)
    safe.move_linear(_target(robot, dx=0.01), 0.25, 0.5)
    assert len(safe.planned) == 1
    with pytest.raises(SafetyViolation, match="linear speed 0.251"):
        safe.move_linear(_target(robot, dx=0.01), 0.251, 0.5)
    assert _moves(hses_emu) == 0


def test_headless_motion_needs_an_explicit_flag(robot, hses_emu):
    safe = SafeRobot(robot, SafetyLimits(workspace=WS))
    with pytest.raises(SafetyViolation, match="assume_yes"):
        safe.move_linear(_target(robot, dx=0.01), 0.1, 0.5)
    assert _moves(hses_emu) == 0


def test_confirmation_callback_sees_the_move_and_can_decline(robot, hses_emu):
    seen: list[MotionRequest] = []

    def decline(req: MotionRequest) -> bool:
        seen.append(req)
        return False

    safe = SafeRobot(robot, SafetyLimits(workspace=WS), confirm=decline)
    with pytest.raises(SafetyViolation, match="operator declined"):
        safe.move_linear(_target(robot, dy=0.02), 0.1, 0.5)
    assert _moves(hses_emu) == 0
    assert seen[0].kind == "linear" and "20.0 mm" in seen[0].describe() and "100 mm/s" in seen[0].describe()
    ok = SafeRobot(robot, SafetyLimits(workspace=WS), confirm=lambda req: True)
    ok.move_linear(_target(robot, dy=0.02), 0.2, 0.5, timeout_s=10)
    assert _moves(hses_emu) == 1


def test_dry_run_checks_but_sends_nothing(robot, hses_emu):
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), dry_run=True)
    T = _target(robot, dx=0.05)
    safe.move_linear(T, 0.1, 0.5)
    assert _moves(hses_emu) == 0 and len(safe.planned) == 1
    assert np.allclose(safe.planned[0].target, T)
    with pytest.raises(SafetyViolation):  # limits still apply in a dry run
        safe.move_linear(_target(robot, dz=1.0), 0.1, 0.5)


def test_joint_moves_need_limits_and_respect_them(robot, hses_emu):
    q = robot.joints()
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True)
    with pytest.raises(SafetyViolation, match="need joint limits"):
        safe.move_joints(q, 0.2, 0.5)
    lim = SafetyLimits(workspace=WS, joint_lower=(-1.0,) * 6, joint_upper=(1.0,) * 6)
    safe = SafeRobot(robot, lim, assume_yes=True)
    with pytest.raises(SafetyViolation, match="joint 2 target"):
        safe.move_joints(q + [0, 1.5, 0, 0, 0, 0], 0.2, 0.5)
    with pytest.raises(SafetyViolation, match="joint speed"):
        safe.move_joints(q + 0.1, 2.0, 0.5)
    assert _moves(hses_emu) == 0
    safe.move_joints(q + 0.05, 0.5, 1.0, timeout_s=10)
    assert np.allclose(robot.joints(), q + 0.05, atol=2e-3)


def test_missing_heartbeat_stops_a_nonblocking_move(robot, hses_emu):
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True, heartbeat_s=0.15, monitor_period_s=0.02)
    safe.move_linear(_target(robot, dx=0.1), 0.05, 0.5, wait=False)  # 2 s move, nobody kicks
    with pytest.raises(SafetyViolation, match="no heartbeat"):
        safe.wait_idle(5)
    assert hses_emu.hold_on and not hses_emu.moving


def test_kicked_nonblocking_move_completes(robot, hses_emu, pose_close):
    # the move (1.5 s) outlasts the heartbeat (1 s), so it completes only because of the kicks; the
    # kicks come every <= 0.05 s, 20 times inside the heartbeat, so a loaded machine does not starve it
    # (test_missing_heartbeat_stops_a_nonblocking_move shows the same move without kicks is stopped)
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True, heartbeat_s=1.0, monitor_period_s=0.02)
    T = _target(robot, dx=0.03)
    safe.move_linear(T, 0.02, 0.5, wait=False)  # 1.5 s
    mon = safe._monitor
    assert mon is not None
    while mon.thread.is_alive():
        safe.kick()
        mon.thread.join(0.05)
    safe.wait_idle(5)
    assert safe.fault is None and pose_close(robot.T_flange2base(), T)


def test_path_from_a_start_outside_the_workspace_is_refused(robot, hses_emu):
    # the robot starts inside; a box that excludes its current position makes any further move unsafe
    safe = SafeRobot(robot, SafetyLimits(workspace=Box((0.6, -0.3, 0.1), (0.9, 0.3, 0.7))), assume_yes=True)
    with pytest.raises(SafetyViolation, match="path to the target leaves the workspace"):
        safe.move_linear(_target(robot, dx=0.15), 0.1, 0.5)
    assert _moves(hses_emu) == 0


LOW = Box((0.3, -0.3, 0.1), (0.8, 0.3, 0.45), "low bench")  # home z 0.4 m; monitor margin 0.01 m


def test_reported_position_outside_workspace_stops(robot, hses_emu):
    """SafeRobot._check_reported: a joint move the layer cannot check in Cartesian space (no forward
    kinematics given) ends with the flange outside the box; the reported position stops the robot.
    The emulator's kinematics: +0.1 m of z per joint-3 radian, so 0.7 rad ends at z = 0.47 m,
    beyond the box top 0.45 m plus the 0.01 m monitor margin."""
    lim = SafetyLimits(workspace=LOW, joint_lower=(-5.0,) * 6, joint_upper=(5.0,) * 6)
    safe = SafeRobot(robot, lim, assume_yes=True)
    with pytest.raises(SafetyViolation, match=r"reported flange position .* is outside the workspace"):
        safe.move_joints([0, 0, 0.7, 0, 0, 0], 0.5, 1.0, timeout_s=20)
    assert _moves(hses_emu) == 1  # the move was sent (joint limits pass); the report caught it
    assert safe.fault is not None and "outside the workspace" in safe.fault
    assert hses_emu.hold_on  # stopped
    assert hses_emu.cartesian[2] > (LOW.hi[2] + 0.01) * 1e6  # it really is outside (µm on the wire)


def test_reported_position_inside_the_margin_passes(robot, hses_emu):
    lim = SafetyLimits(workspace=LOW, joint_lower=(-5.0,) * 6, joint_upper=(5.0,) * 6)
    safe = SafeRobot(robot, lim, assume_yes=True)
    safe.move_joints([0, 0, 0.55, 0, 0, 0], 0.5, 1.0, timeout_s=20)  # z = 0.455 m: over the top, inside the margin
    assert safe.fault is None and not hses_emu.hold_on


def test_deadline_watchdog_stops_a_move_call_that_hangs(hses_emu):
    from sinref_app.drivers import registry

    # a slow link: each reply may take up to 2 s, but the safety deadline is 0.2 s (+1 s grace)
    slow = registry.open_robot(hses_emu.url + "&timeout=2&retries=0")
    try:
        slow.set_servo(True)
        safe = SafeRobot(slow, SafetyLimits(workspace=WS), assume_yes=True, move_timeout_s=0.2)
        T = slow.T_flange2base()
        T[0, 3] += 0.02
        hses_emu.silent_for = {hp.CMD_MOVE_CARTESIAN}  # the move request is never answered
        n0 = len(hses_emu.commands())
        with pytest.raises(DeviceTimeoutError):
            safe.move_linear(T, 0.1, 0.5)
        assert any("deadline watchdog" in e for e in safe.events)
        holds = [c for c in hses_emu.commands()[n0:] if c[0] == hp.CMD_HOLD_SERVO and c[1] == hp.INST_HOLD]
        assert holds, "the watchdog must send HOLD while the move call is still blocked"
        assert hses_emu.hold_on  # answered on the separate stop channel
    finally:
        hses_emu.silent_for = set()
        slow.disconnect()


@pytest.mark.skipif(importlib.util.find_spec("sinref_app.drivers.sim") is None, reason="drivers/sim not present")
def test_safety_layer_wraps_the_simulated_robot(pose_close):
    from sinref_app.drivers import registry

    robot = registry.open_robot("sim://")
    try:
        robot.set_servo(True)
        p = robot.T_flange2base()[:3, 3]
        box = Box(tuple(p - 0.1), tuple(p + 0.1), "around home")
        safe = SafeRobot(robot, SafetyLimits(workspace=box), assume_yes=True, heartbeat_s=0.1, monitor_period_s=0.02)
        T = robot.T_flange2base()
        T[2, 3] += 0.05
        safe.move_linear(T, 0.2, 1.0, timeout_s=20)
        assert pose_close(robot.T_flange2base(), T, 3e-3, np.deg2rad(1.0))
        far = T.copy()
        far[2, 3] += 0.2
        with pytest.raises(SafetyViolation, match="leaves the workspace"):
            safe.move_linear(far, 0.2, 1.0)
        back = T.copy()
        back[2, 3] -= 0.1
        # 50 s of motion at 2 mm/s, and nobody kicks the watchdog. The sim runs faster than real time
        # on an idle machine, so the move must be long in simulated time too for the 0.1 s heartbeat
        # to fire before it ends (at 20 mm/s it sometimes finished first).
        safe.move_linear(back, 0.002, 1.0, wait=False)
        with pytest.raises(SafetyViolation, match="no heartbeat"):
            safe.wait_idle(10)
        deadline = time.monotonic() + 3.0
        while robot.status().moving:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert not pose_close(robot.T_flange2base(), back, 3e-3, np.deg2rad(1.0))
    finally:
        registry.disconnect(robot)


def test_new_move_while_moving_is_refused_and_supervision_continues(robot, hses_emu):
    safe = SafeRobot(robot, SafetyLimits(workspace=WS), assume_yes=True, heartbeat_s=0.2, monitor_period_s=0.02)
    safe.move_linear(_target(robot, dx=0.1), 0.05, 0.5, wait=False)
    assert hses_emu.move_started.wait(2)
    with pytest.raises(SafetyViolation, match="still moving"):
        safe.move_linear(_target(robot, dy=0.05), 0.1, 0.5)
    assert _moves(hses_emu) == 1
    with pytest.raises(SafetyViolation, match="no heartbeat"):  # the first move is still supervised
        safe.wait_idle(5)


def test_joint_target_checked_through_forward_kinematics(robot, hses_emu):
    # the emulator's kinematics: flange position = home + 0.1 m per joint-1/2/3 radian
    home = robot.T_flange2base()

    def fk(q):
        T = home.copy()
        T[:3, 3] = home[:3, 3] + 0.1 * np.asarray(q)[:3]
        return T

    lim = SafetyLimits(workspace=WS, joint_lower=(-5.0,) * 6, joint_upper=(5.0,) * 6)
    safe = SafeRobot(robot, lim, assume_yes=True, forward_kinematics=fk)
    with pytest.raises(SafetyViolation, match="forward kinematics"):
        safe.move_joints([0, 0, 4.0, 0, 0, 0], 0.5, 1.0)  # z = 0.4 + 0.4 m: above the box
    assert _moves(hses_emu) == 0
    safe.move_joints([0, 0, 0.2, 0, 0, 0], 0.5, 1.0, timeout_s=10)
    assert np.allclose(robot.T_flange2base()[:3, 3], fk([0, 0, 0.2])[:3, 3], atol=1e-4)
