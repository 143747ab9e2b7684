"""The simulated cell as its own process, behind the real protocols.

Real parts everywhere: the sim-cell process (pybullet), the HSES driver over UDP, the DH gripper
driver over Modbus TCP, the RGB-D stream camera, the control channel. Nothing is mocked.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sinref_app.errors import UnreachableError

URL = "sim://proc-test?objects=ycb:010&board=1&scale=0.5&seed=3"


@pytest.fixture(scope="module")
def proc():
    from sinref_app.drivers.sim.process import close_cell_process, cell_process

    p = cell_process(URL)
    yield p
    close_cell_process(URL)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purpose
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_the_cell_serves_its_devices_over_hses_modbus_and_the_frame_stream(proc):
    from sinref_app.drivers import registry
    from sinref_app.drivers.dh_modbus import DhModbusGripper
    from sinref_app.drivers.hses import HsesRobot
    from sinref_app.drivers.rgbd_stream import StreamCamera

    assert proc.alive() and proc.pid != os.getpid()
    cam = registry.open_camera(proc.urls["camera"])
    robot = registry.open_robot(proc.urls["robot"])
    grip = registry.open_gripper(proc.urls["gripper"])
    try:
        assert isinstance(cam, StreamCamera) and isinstance(robot, HsesRobot) and isinstance(grip, DhModbusGripper)
        cam.start()
        f = cam.get_frame()
        assert f.rgb.shape == (240, 320, 3) and f.depth_raw.dtype == np.uint16
        assert 0.2 < np.median(f.depth_m[f.depth_m > 0]) < 1.0
        st = robot.status()
        assert st.servo_on and len(st.joints_rad) == 7 and np.all(np.isfinite(st.joints_rad))
        # the flange pose on the wire is the simulated arm's (through the control channel's FK)
        T_fk = proc.scene.fk(st.joints_rad)
        assert np.linalg.norm(T_fk[:3, 3] - st.T_flange2base[:3, 3]) < 0.002
        grip.initialize()
        assert grip.status().initialized
    finally:
        for d in (cam, robot, grip):
            registry.disconnect(d)


def test_an_unreachable_target_is_refused_before_motion_as_out_of_range(proc):
    from sinref_app.drivers import registry

    robot = registry.open_robot(proc.urls["robot"])
    try:
        T = robot.T_flange2base()
        far = T.copy()
        far[:3, 3] = [1.6, 0.0, 0.3]
        with pytest.raises(UnreachableError, match="out of range"):
            robot.move_linear(far, 0.2, 1.0)
        assert np.linalg.norm(robot.T_flange2base()[:3, 3] - T[:3, 3]) < 1e-3  # nothing moved
        assert not robot.status().alarms
    finally:
        registry.disconnect(robot)


def test_the_hses_driver_drives_the_simulated_arm_through_a_pick(proc):
    """Top-down over a part, down, close over Modbus ("object caught"), lift: the part rises with
    the hand; open: it falls back. Every command goes through the real drivers' protocols."""
    from sinref_app.drivers import registry
    from sinref_app.drivers.interfaces import GripState
    from sinref_app.geometry.transforms import invert_T, make_T

    scene = proc.scene
    scene.clear_objects()
    scene.park_robot()
    scene.add_box("box", (0.04, 0.04, 0.06), make_T(np.eye(3), [0.5, 0.1, 0.03]), mass_kg=0.2)
    robot = registry.open_robot(proc.urls["robot"])
    grip = registry.open_gripper(proc.urls["gripper"])
    try:
        grip.initialize()
        T_obj = scene.object_pose("box")
        T_fl = make_T(np.diag([1.0, -1.0, -1.0]), T_obj[:3, 3]) @ invert_T(scene.facts()["T_tcp2flange"])
        above = T_fl.copy()
        above[2, 3] += 0.12
        robot.move_linear(above, 0.3, 1.0)
        robot.move_linear(T_fl, 0.1, 1.0)
        assert grip.close(force=0.5).state is GripState.OBJECT_CAUGHT
        robot.move_linear(above, 0.1, 1.0)
        assert grip.status().state is GripState.OBJECT_CAUGHT
        assert scene.object_pose("box")[2, 3] > T_obj[2, 3] + 0.10  # carried up by friction alone
        grip.open()
        assert abs(scene.object_pose("box")[2, 3] - T_obj[2, 3]) < 0.01  # released: it fell back
    finally:
        scene.park_robot()
        registry.disconnect(robot)
        registry.disconnect(grip)


def test_the_cell_process_dies_with_its_parent_even_on_sigkill(tmp_path):
    """A parent that is SIGKILLed cannot clean up: the cell notices (it polls its parent) and exits."""
    code = (
        "import json, sys\n"
        "from sinref_app.drivers.sim.process import cell_process\n"
        "p = cell_process('sim://orphan?objects=none&board=0&scale=0.25')\n"
        "print(json.dumps({'pid': p.pid}), flush=True)\n"
        "import time; time.sleep(600)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        line = parent.stdout.readline()
        child = json.loads(line)["pid"]
        assert _alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 15
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child), "the sim-cell process outlived its SIGKILLed parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_a_bad_sim_url_is_refused_before_a_process_starts():
    from sinref_app.drivers.sim.process import start_cell_process
    from sinref_app.errors import SimulationError

    with pytest.raises(SimulationError, match="bad option"):
        start_cell_process("sim://x?scale=big")


def test_teaching_staging_puts_other_objects_off_the_board_and_back():
    """An object stood on the board for teaching stands there alone: a neighbour on the board is
    put aside (its box would merge into the proposal) and back where it stood on restore."""
    from sinref_app.drivers.sim.process import cell_process, close_cell_process

    url = "sim://aside-test?objects=ycb:003,ycb:009&board=1&scale=0.5&seed=2"
    scene = cell_process(url).scene
    try:
        first, second = scene.object_names()[:2]
        centre = np.asarray(scene.board_centre(), float)
        scene.stage_on_board(second)  # the neighbour stands on the board now
        T_before = np.asarray(scene.object_pose(second), float)
        assert np.linalg.norm(T_before[:2, 3] - centre[:2]) < 0.1
        token = scene.stage_on_board(first)
        assert np.linalg.norm(np.asarray(scene.object_pose(first), float)[:2, 3] - centre[:2]) < 0.1
        assert np.linalg.norm(np.asarray(scene.object_pose(second), float)[:2, 3] - centre[:2]) > 1.0  # aside
        scene.restore(token)
        T_after = np.asarray(scene.object_pose(second), float)
        assert np.linalg.norm(T_after[:3, 3] - T_before[:3, 3]) < 0.02  # back where it stood
    finally:
        close_cell_process(url)
