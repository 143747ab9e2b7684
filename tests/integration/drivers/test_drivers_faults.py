"""Fault tests: peer not listening, silent mid-move, malformed / truncated replies, object dropped,
HSES alarm during a move — each raises the right typed error, and the safety layer stops the robot."""

from __future__ import annotations

import threading
import uuid

import numpy as np
import pytest

from sinref_app.drivers import hses_protocol as hp
from sinref_app.drivers import registry
from sinref_app.drivers.interfaces import GripState, RobotMode, require_object
from sinref_app.drivers.safety import Box, SafeRobot, SafetyLimits
from sinref_app.errors import (
    DeviceConnectionError,
    DeviceFaultError,
    DeviceTimeoutError,
    ProtocolError,
    SafetyViolation,
)

WORKSPACE = Box((0.2, -0.5, 0.1), (0.9, 0.5, 0.8), "bench")


def _safe(robot, **kw):
    return SafeRobot(robot, SafetyLimits(workspace=WORKSPACE), assume_yes=True, **kw)


def _holds_after(emu, n_before: int) -> list:
    return [c for c in emu.commands()[n_before:] if c[0] == hp.CMD_HOLD_SERVO and c[1] == hp.INST_HOLD
            and c[2] == hp.pack_ints(hp.ON)]


# ---------------------------------------------------------------------------- peer not listening
def test_hses_peer_not_listening(free_udp_port):
    robot = registry.open_robot(f"hses://127.0.0.1:{free_udp_port}?timeout=0.1&retries=0")
    with pytest.raises(DeviceConnectionError, match="nothing listens"):
        robot.status()


def test_modbus_tcp_peer_not_listening(free_tcp_port):
    with pytest.raises(DeviceConnectionError, match="cannot open"):
        registry.open_gripper(f"dh-modbus-tcp://127.0.0.1:{free_tcp_port}?timeout=0.2")


def test_modbus_serial_port_missing():
    with pytest.raises(DeviceConnectionError):
        registry.open_gripper("dh-modbus:///dev/ttyDOES_NOT_EXIST?baud=115200&id=1")


def test_can_no_peer_on_the_bus():
    g = registry.open_gripper(f"dh-can://nobody-{uuid.uuid4().hex[:6]}?interface=virtual&timeout=0.05")
    try:
        with pytest.raises(DeviceTimeoutError, match="no reply"):
            g.status()
    finally:
        g.disconnect()


def test_ur_controller_not_reachable(free_tcp_port):
    with pytest.raises(DeviceConnectionError, match="UR controller"):
        registry.open_robot(f"ur://127.0.0.1:{free_tcp_port}")


# ---------------------------------------------------------------------------- silent mid-move
def test_hses_silent_mid_move_times_out_and_safety_tries_to_hold(hses_emu, hses_robot):
    hses_robot.set_servo(True)
    safe = _safe(hses_robot)
    T = hses_robot.T_flange2base()
    T[1, 3] += 0.1

    def go_silent():
        hses_emu.move_started.wait(5)
        hses_emu.silent = True

    threading.Thread(target=go_silent, daemon=True).start()
    n0 = len(hses_emu.commands())
    with pytest.raises(DeviceTimeoutError, match="did not answer"):
        safe.move_linear(T, 0.05, 0.5, timeout_s=10)
    assert safe.fault is not None
    assert _holds_after(hses_emu, n0), "the safety layer must send HOLD after losing the robot"
    assert any("stop FAILED" in e for e in safe.events)  # the HOLD went unanswered: reported as such
    with pytest.raises(SafetyViolation, match="latched"):
        safe.move_linear(T, 0.05, 0.5)
    hses_emu.silent = False  # the controller comes back: UDP needs no reconnect
    assert hses_robot.status().servo_on


@pytest.mark.parametrize("kind", ["modbus", "can"])
def test_gripper_silent_mid_move_times_out_then_recovers(kind, modbus_emu, can_emu):
    emu = modbus_emu if kind == "modbus" else can_emu
    url = (modbus_emu.url + "&timeout=0.2") if kind == "modbus" else (can_emu.url + "&timeout=0.1")
    emu.full_stroke_s = 2.0
    g = registry.open_gripper(url)
    try:
        g.initialize(timeout_s=5)
        emu.motion_started.clear()

        def go_silent():
            emu.motion_started.wait(5)
            emu.silent = True

        threading.Thread(target=go_silent, daemon=True).start()
        with pytest.raises(DeviceTimeoutError):
            g.close(0.5, 1.0, timeout_s=5)
        emu.silent = False
        assert g.status().state is GripState.MOVING  # reconnects / answers again
    finally:
        g.disconnect()


# ---------------------------------------------------------------------------- malformed replies
@pytest.mark.parametrize("mode", ["truncated", "bad_magic", "bad_length"])
def test_hses_malformed_reply(hses_emu, hses_robot, mode):
    hses_emu.corrupt = mode
    with pytest.raises(ProtocolError):
        hses_robot.status()
    hses_emu.corrupt = None
    hses_robot.status()


@pytest.mark.parametrize("mode", ["truncated", "bad_crc"])
def test_modbus_malformed_reply(modbus_emu, mode):
    g = registry.open_gripper(modbus_emu.url + "&timeout=0.2")
    try:
        modbus_emu.corrupt = mode
        with pytest.raises(ProtocolError, match="malformed or truncated"):
            g.status()
        modbus_emu.corrupt = None
        assert g.status().initialized is False
    finally:
        g.disconnect()


@pytest.mark.parametrize("mode", ["short", "wrong_register"])
def test_can_malformed_reply(can_emu, mode):
    g = registry.open_gripper(can_emu.url + "&timeout=0.1")
    try:
        can_emu.corrupt = mode
        with pytest.raises(ProtocolError):
            g.status()
    finally:
        g.disconnect()


def test_hses_malformed_reply_during_move_stops_robot(hses_emu, hses_robot):
    hses_robot.set_servo(True)
    safe = _safe(hses_robot)
    T = hses_robot.T_flange2base()
    T[0, 3] += 0.1

    def corrupt():
        hses_emu.move_started.wait(5)
        hses_emu.corrupt = "truncated"

    threading.Thread(target=corrupt, daemon=True).start()
    n0 = len(hses_emu.commands())
    with pytest.raises(ProtocolError):
        safe.move_linear(T, 0.05, 0.5, timeout_s=10)
    assert _holds_after(hses_emu, n0)
    assert hses_emu.hold_on  # the HOLD was processed even though its reply was garbled
    assert not hses_emu.moving


# ---------------------------------------------------------------------------- object dropped
@pytest.mark.parametrize("kind", ["modbus", "can"])
def test_object_dropped_after_catch(kind, modbus_emu, can_emu):
    emu = modbus_emu if kind == "modbus" else can_emu
    url = (modbus_emu.url + "&timeout=0.3") if kind == "modbus" else (can_emu.url + "&timeout=0.2")
    g = registry.open_gripper(url)
    try:
        g.initialize(timeout_s=5)
        emu.place_object(0.45)
        assert g.close(0.5, 1.0).state is GripState.OBJECT_CAUGHT
        assert require_object(g).state is GripState.OBJECT_CAUGHT
        emu.drop_object()
        assert g.status().state is GripState.OBJECT_DROPPED
        with pytest.raises(DeviceFaultError, match="object dropped"):
            require_object(g)
    finally:
        g.disconnect()


@pytest.mark.parametrize("kind", ["modbus", "can"])
def test_object_slips_during_close(kind, modbus_emu, can_emu):
    emu = modbus_emu if kind == "modbus" else can_emu
    url = (modbus_emu.url + "&timeout=0.3") if kind == "modbus" else (can_emu.url + "&timeout=0.2")
    g = registry.open_gripper(url)
    try:
        g.initialize(timeout_s=5)
        emu.place_object(0.5)
        emu.slip = True
        with pytest.raises(DeviceFaultError, match="object dropped"):
            g.close(0.5, 1.0)
    finally:
        g.disconnect()


# ---------------------------------------------------------------------------- HSES alarm
def test_hses_alarm_during_move(hses_emu, hses_robot, pose_close):
    hses_robot.set_servo(True)
    events: list[str] = []
    safe = _safe(hses_robot, on_event=events.append)
    T0 = hses_robot.T_flange2base()
    T1 = T0.copy()
    T1[0, 3] += 0.08
    hses_emu.alarm_during_next_move(0.4, code=4107, name="OUT OF RANGE (TEST)")
    n0 = len(hses_emu.commands())
    with pytest.raises(DeviceFaultError, match="4107"):
        safe.move_linear(T1, 0.1, 0.5, timeout_s=10)
    assert _holds_after(hses_emu, n0)
    assert any("robot stopped" in e for e in events)
    st = hses_robot.status()
    assert st.alarms and "4107" in st.alarms[0]
    assert not st.servo_on and not pose_close(st.T_flange2base, T1)
    travelled = np.linalg.norm(st.T_flange2base[:3, 3] - T0[:3, 3])
    assert 0.01 < travelled < 0.06  # stopped about 40 % of the way
    # latched until the operator resets; then servo on and the move completes
    with pytest.raises(SafetyViolation):
        safe.move_linear(T1, 0.1, 0.5)
    safe.reset_alarms()
    assert not hses_robot.status().alarms
    safe.set_servo(True)
    safe.move_linear(T1, 0.2, 0.5, timeout_s=10)
    assert pose_close(hses_robot.T_flange2base(), T1)


def test_hses_alarm_during_nonblocking_move_is_caught_by_the_monitor(hses_emu, hses_robot):
    hses_robot.set_servo(True)
    safe = _safe(hses_robot, heartbeat_s=5.0, monitor_period_s=0.02)
    T1 = hses_robot.T_flange2base()
    T1[0, 3] += 0.08
    hses_emu.alarm_during_next_move(0.3)
    safe.move_linear(T1, 0.1, 0.5, wait=False)
    with pytest.raises(SafetyViolation, match="alarm"):
        safe.wait_idle(10)
    assert hses_emu.hold_on


def test_controller_preconditions_are_enforced(hses_emu, hses_robot):
    T = hses_robot.T_flange2base()
    with pytest.raises(DeviceFaultError, match="servo power is off"):
        hses_robot.move_linear(T, 0.05, 0.5)
    hses_emu.remote = False
    with pytest.raises(DeviceFaultError, match="command remote"):
        hses_robot.set_servo(True)
    hses_emu.remote, hses_emu.play = True, False
    with pytest.raises(DeviceFaultError, match="incorrect mode"):
        hses_robot.set_servo(True)
    hses_emu.play = True
    hses_robot.set_servo(True)
    hses_emu.play = False  # pendant switched to TEACH while servo stays on
    with pytest.raises(DeviceFaultError, match="incorrect mode"):
        hses_robot.move_linear(T, 0.05, 0.5)
    assert hses_robot.status().mode is RobotMode.TEACH
    assert not hses_emu.moving


def test_hses_move_timeout_holds_the_robot(hses_emu, hses_robot):
    hses_robot.set_servo(True)
    T = hses_robot.T_flange2base()
    T[0, 3] += 0.1  # 2 s at 50 mm/s
    with pytest.raises(DeviceTimeoutError, match="was held"):
        hses_robot.move_linear(T, 0.05, 0.5, timeout_s=0.2)
    assert hses_emu.hold_on and not hses_emu.moving


def test_modbus_reconnects_after_the_link_drops():
    from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator

    emu = DhModbusEmulator(init_s=0.02).start()
    port = emu.port
    g = registry.open_gripper(emu.url + "&timeout=0.2")
    try:
        g.initialize(timeout_s=2)
        emu.close()  # the serial server goes away (power cycle, cable)
        with pytest.raises((DeviceConnectionError, DeviceTimeoutError)):
            g.status()
        emu = DhModbusEmulator(port=port).start()  # back on the same address
        assert g.status().initialized is False  # a fresh device answers: the client reconnected
    finally:
        g.disconnect()
        emu.close()


def test_hses_late_reply_to_an_earlier_request_is_ignored(hses_emu, hses_robot):
    hses_emu.corrupt = "stale_first"
    hses_robot.set_servo(True)
    st = hses_robot.status()
    assert st.servo_on and not st.alarms


def test_hses_collision_alarm_is_a_typed_collision(hses_emu, hses_robot):
    """The controller's collision-detection alarm (4315) during a move raises CollisionError, which
    the grasp flow classifies by type as a collision (no message text read); another alarm stays
    a plain fault."""
    from sinref_app.app.pick import classify_error
    from sinref_app.errors import CollisionError

    hses_robot.set_servo(True)
    safe = _safe(hses_robot)
    T1 = hses_robot.T_flange2base()
    T1[0, 3] += 0.08
    hses_emu.alarm_during_next_move(0.4, code=4315, name="COLLISION DETECT (TEST)")
    with pytest.raises(CollisionError, match="4315") as info:
        safe.move_linear(T1, 0.1, 0.5, timeout_s=10)
    assert classify_error(info.value) == "collision"
    safe.reset_alarms()
    safe.set_servo(True)
    T2 = hses_robot.T_flange2base()
    T2[0, 3] -= 0.05
    hses_emu.alarm_during_next_move(0.4, code=4107, name="OUT OF RANGE (TEST)")
    with pytest.raises(DeviceFaultError) as info2:
        safe.move_linear(T2, 0.1, 0.5, timeout_s=10)
    assert not isinstance(info2.value, CollisionError)
    assert classify_error(info2.value) == "error"
