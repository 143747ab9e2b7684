"""Fixtures: protocol emulators on 127.0.0.1 port 0 / python-can virtual channels, and backends.

Every server is started by its ``start()``, which returns only once it listens (readiness
event), so no test sleeps waiting for a server.
"""

from __future__ import annotations

import importlib.util
import os
import socket
import uuid

import numpy as np
import pytest

from sinref_app.drivers import registry
from sinref_app.drivers.emulators.dh_can_emulator import DhCanEmulator
from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator
from sinref_app.drivers.emulators.hses_emulator import HsesEmulator

SIM_PRESENT = importlib.util.find_spec("sinref_app.drivers.sim") is not None
SIM_REASON = "drivers/sim (the simulated cell, written in parallel) is not in this tree yet"


@pytest.fixture
def hses_emu():
    with HsesEmulator() as emu:
        yield emu


@pytest.fixture
def hses_robot(hses_emu):
    robot = registry.open_robot(hses_emu.url + "&timeout=0.1&retries=1")
    yield robot
    robot.disconnect()


@pytest.fixture
def modbus_emu():
    with DhModbusEmulator(full_stroke_s=0.3, init_s=0.05) as emu:
        yield emu


@pytest.fixture
def can_emu():
    with DhCanEmulator(f"sinref-{uuid.uuid4().hex[:8]}", full_stroke_s=0.3, init_s=0.05) as emu:
        yield emu


@pytest.fixture
def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


GRIPPER_BACKENDS = ["dh-modbus-tcp", "dh-modbus-tcp-mbap", "dh-modbus-serial-url", "dh-can",
                    pytest.param("sim", marks=pytest.mark.skipif(not SIM_PRESENT, reason=SIM_REASON)),
                    pytest.param("hardware", marks=pytest.mark.hardware)]


def _hardware_url(var: str, example: str) -> str:
    url = os.environ.get(var)
    if not url:
        pytest.skip(f"--hardware given but {var} is not set (e.g. {var}={example})")
    return url


@pytest.fixture(params=GRIPPER_BACKENDS)
def gripper_and_emu(request):
    """(gripper, emulator or None) for each backend."""
    kind = request.param
    if kind in ("sim", "hardware"):
        g = registry.open_gripper("sim://" if kind == "sim" else _hardware_url("SINREF_TEST_GRIPPER_URL", "dh-modbus:///dev/ttyUSB0?id=1"))
        yield g, None
        registry.disconnect(g)
        return
    if kind == "dh-can":
        emu = DhCanEmulator(f"sinref-{uuid.uuid4().hex[:8]}", full_stroke_s=0.3, init_s=0.05).start()
        url = emu.url + "&timeout=0.2"
    else:  # dh-modbus-tcp: RTU over raw TCP; -mbap: Modbus TCP framing (a gateway)
        emu = DhModbusEmulator(full_stroke_s=0.3, init_s=0.05, framing="tcp" if kind.endswith("mbap") else "rtu").start()
        url = (emu.url if kind.startswith("dh-modbus-tcp") else emu.serial_url) + "&timeout=0.3"
    g = registry.open_gripper(url)
    try:
        yield g, emu
    finally:
        registry.disconnect(g)
        emu.close()


@pytest.fixture(params=["hses", pytest.param("sim", marks=pytest.mark.skipif(not SIM_PRESENT, reason=SIM_REASON)),
                        pytest.param("hardware", marks=pytest.mark.hardware)])
def robot_backend(request):
    """(robot, emulator or None). On real hardware the robot runs inside the safety layer, boxed to
    +-5 cm around where it starts and +-0.3 rad per joint (SINREF_TEST_ROBOT_URL, e.g. hses://IP?...)."""
    if request.param == "hardware":
        from sinref_app.drivers.safety import Box, SafeRobot, SafetyLimits

        r = registry.open_robot(_hardware_url("SINREF_TEST_ROBOT_URL", "hses://192.168.255.1?pulses_per_rad=..."))
        p = r.T_flange2base()[:3, 3]
        q = r.joints()
        lim = SafetyLimits(workspace=Box(tuple(p - 0.05), tuple(p + 0.05), "test box"),
                           joint_lower=tuple(q - 0.3), joint_upper=tuple(q + 0.3))
        yield SafeRobot(r, lim, assume_yes=True, move_timeout_s=20), None
        registry.disconnect(r)
        return
    if request.param == "sim":
        r = registry.open_robot("sim://")
        yield r, None
        registry.disconnect(r)
        return
    with HsesEmulator() as emu:
        r = registry.open_robot(emu.url + "&timeout=0.2")
        yield r, emu
        r.disconnect()


def _pose_close(T_a, T_b, tol_m=1.5e-3, tol_rad=np.deg2rad(0.5)) -> bool:
    dR = np.asarray(T_a)[:3, :3].T @ np.asarray(T_b)[:3, :3]
    ang = np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))
    return bool(np.linalg.norm(np.asarray(T_a)[:3, 3] - np.asarray(T_b)[:3, 3]) <= tol_m and ang <= tol_rad)


@pytest.fixture
def pose_close():
    """``pose_close(T_a, T_b, tol_m, tol_rad)``: both poses agree within tolerance."""
    return _pose_close
