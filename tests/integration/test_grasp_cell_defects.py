"""Fixed defects of the cell the grasp flows drive: the simulated gripper's status is a pure read,
a STOP that arrives while a move's path is being solved halts that move, a refused or failed
``CellSession.open`` leaves no device connected, auto-confirmed motions are not logged as warnings.

Real parts: the pybullet cell's gripper and robot, the HSES and DH Modbus protocol emulators, the
safety layer.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from sinref_app.drivers import sim
from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator
from sinref_app.drivers.emulators.hses_emulator import HsesEmulator
from sinref_app.drivers.interfaces import GripState
from sinref_app.errors import SafetyViolation, SinrefError
from sinref_app.geometry.transforms import invert_T, make_T

URL = "sim://pytest-defects?objects=none&scale=0.5&seed=5"
DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])


@pytest.fixture(scope="module")
def cell():
    c = sim.get_cell(URL)
    yield c
    sim.close_cell(URL)


def _grip_box(cell, robot, grip, name):
    """Fingers open around a 40 mm box standing on the table, TCP at its centre."""
    cell.add_box(name, (0.04, 0.04, 0.06), make_T(np.eye(3), [0.5, 0.12, 0.03]), mass_kg=0.2)
    cell.step(60)
    T_fl = make_T(DOWN, cell.object_pose(name)[:3, 3]) @ invert_T(cell.T_tcp2flange)
    above = T_fl.copy()
    above[2, 3] += 0.12
    robot.move_linear(above, 0.3, 1.0)
    grip.open()
    robot.move_linear(T_fl, 0.1, 1.0)
    return above


def _remove(cell, name):
    import pybullet as p

    with cell.lock:
        p.removeBody(cell.objects.pop(name), physicsClientId=cell.client)


def test_gripper_status_reads_without_changing_the_catch_latch(cell):
    robot, grip = sim.open_robot(URL), sim.open_gripper(URL)
    grip.initialize()
    above = _grip_box(cell, robot, grip, "latch-box")
    try:
        # a close that does not wait: reading the status while the part sits in the fingers
        # must not latch a catch (it used to: a later slip then read "dropped" or not,
        # depending on whether someone had polled)
        grip.close(force=0.5, wait=False)
        cell.step(240)
        before = dict(grip.__dict__)
        states = [grip.status().state for _ in range(3)]
        assert states[0] is GripState.OBJECT_CAUGHT and len(set(states)) == 1
        assert dict(grip.__dict__) == before
        # a waited close latches its own result: the part taken away, the fingers travel on, "dropped"
        grip.open()
        assert grip.close(force=0.5).state is GripState.OBJECT_CAUGHT
        _remove(cell, "latch-box")
        cell.step(240)
        assert grip.status().state is GripState.OBJECT_DROPPED
        assert grip.status().state is GripState.OBJECT_DROPPED  # reading again changes nothing
    finally:
        grip.open()
        robot.move_linear(above, 0.3, 1.0)
        if "latch-box" in cell.objects:
            _remove(cell, "latch-box")


def test_a_stop_while_the_path_is_solved_halts_the_move(cell):
    robot = sim.open_robot(URL)
    T0 = robot.T_flange2base()
    goal = T0.copy()
    goal[0, 3] += 0.08
    solve = robot._ik.solve
    calls = [0]

    def solve_then_stop(T, seed):  # the operator's STOP arrives while the waypoints are being solved
        calls[0] += 1
        if calls[0] == 3:
            robot.stop()
        return solve(T, seed)

    robot._ik.solve = solve_then_stop
    try:
        robot.move_linear(goal, 0.2, 1.0)
    finally:
        robot._ik.solve = solve
    assert calls[0] > 3  # the whole path was solved, then the move ended before moving the arm
    assert np.linalg.norm(robot.T_flange2base()[:3, 3] - T0[:3, 3]) < 0.002
    assert not robot.status().moving
    # the next move is not affected by the old stop
    robot.move_linear(goal, 0.2, 1.0)
    assert np.linalg.norm(robot.T_flange2base()[:3, 3] - goal[:3, 3]) < 0.002
    robot.move_linear(T0, 0.2, 1.0)


def test_a_refused_cell_opens_no_device_and_a_failed_open_releases_them(tmp_path):
    from sinref_app.app.cell import CellSession
    from sinref_app.drivers.safety import Box, SafetyLimits

    limits = SafetyLimits(workspace=Box((0.1, -0.5, 0.0), (0.9, 0.5, 0.8), "cell"))
    cam_url = "sim://pytest-defects-cam?objects=none&scale=0.25&seed=1"
    try:
        with HsesEmulator() as robot_emu, DhModbusEmulator(full_stroke_s=0.3, init_s=0.05) as grip_emu:
            # no hand-eye file at a real cell: refused before anything is opened (the robot never hears from us)
            with pytest.raises(SafetyViolation, match="hand-eye"):
                CellSession.open(cam_url, robot_emu.url, grip_emu.url, limits=limits, assume_yes=True)
            assert robot_emu.log == [] and grip_emu.rx_frames == []
            # the devices open, then the gripper does not answer its initialisation: everything
            # opened so far is released again
            hand_eye, tcp = _calibration_files(tmp_path)
            grip_emu.silent = True
            with pytest.raises(SinrefError) as exc:
                CellSession.open(cam_url, robot_emu.url + "&timeout=0.1&retries=0", grip_emu.url + "&timeout=0.1",
                                 limits=limits, assume_yes=True, handeye=hand_eye, tcp=tcp)
            opened = [d for d in (_local(exc.value, n) for n in ("camera", "raw_robot", "gripper")) if d is not None]
            kinds = {type(d).__name__ for d in opened}
            assert "HsesRobot" in kinds
            for dev in opened:
                if type(dev).__name__ == "HsesRobot":
                    assert dev._sock is None  # disconnected
                if hasattr(dev, "_started"):
                    assert dev._started is False  # camera stopped
    finally:
        sim.close_cell(cam_url)


def test_auto_confirmed_moves_are_events_not_warnings(cell, caplog):
    from sinref_app.drivers.safety import Box, SafeRobot, SafetyLimits

    robot = sim.open_robot(URL)
    safe = SafeRobot(robot, SafetyLimits(workspace=Box((0.1, -0.6, 0.0), (0.9, 0.6, 0.9), "cell")), assume_yes=True)
    T = robot.T_flange2base()
    T[2, 3] -= 0.02
    with caplog.at_level(logging.INFO, logger="sinref_app.drivers.safety"):
        safe.move_linear(T, 0.2, 1.0)
    assert any(e.startswith("auto-confirmed") for e in safe.events)
    auto = [r for r in caplog.records if "auto-confirmed" in r.getMessage()]
    assert auto and all(r.levelno == logging.INFO for r in auto)


# ---------------------------------------------------------------------------------------------- helpers

def _local(exc: BaseException, name: str):
    """A local variable of CellSession.open's frame when ``exc`` left it."""
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_name == "open" and name in tb.tb_frame.f_locals:
            return tb.tb_frame.f_locals[name]
        tb = tb.tb_next
    raise AssertionError(f"no frame of CellSession.open with {name!r}")


def _calibration_files(d):
    from sinref_app.calibration.store import make_record, save_calibration

    T = np.eye(4).tolist()
    he = make_record("hand_eye", {"setup": "eye-in-hand", "T_cam2flange": T, "T_board2base": T}, {}, {})
    tcp = make_record("tcp", {"T_flange2tool": T}, {}, {})
    save_calibration(d / "he.json", he)
    save_calibration(d / "tcp.json", tcp)
    return d / "he.json", d / "tcp.json"
