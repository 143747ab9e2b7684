"""``sinref device`` against the emulators: JSON output, bench actions, exit code 2 with one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sinref_app.cli.main import main
from sinref_app.drivers import hses_protocol as hp

WS = ["--workspace", "0.3", "-0.3", "0.1", "0.8", "0.3", "0.7"]


def test_probe_robot_json(hses_emu, capsys):
    assert main(["device", "probe", hses_emu.url]) == 0
    out = json.loads(capsys.readouterr().out)
    T = np.asarray(out["robot"]["T_flange2base"])
    assert np.allclose(T[:3, 3], [0.5, 0.0, 0.4])
    assert out["robot"]["servo_on"] is False and out["robot"]["alarms"] == [] and out["robot"]["mode"] == "remote"


def test_probe_gripper_and_bench_actions(modbus_emu, capsys):
    assert main(["device", "probe", modbus_emu.url]) == 0
    assert json.loads(capsys.readouterr().out)["gripper"] == {"initialized": False, "position": 1.0,
                                                              "position_mm": 80.0, "state": "arrived"}
    assert main(["device", "gripper", modbus_emu.url, "init"]) == 0
    assert json.loads(capsys.readouterr().out)["initialized"] is True
    modbus_emu.place_object(0.3)
    assert main(["device", "gripper", modbus_emu.url, "close", "--force", "0.6", "--speed", "1.0"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["state"] == "object_caught" and st["position"] == pytest.approx(0.3, abs=0.01)
    assert (0x0101, 60) in modbus_emu.writes


def test_robot_move_with_confirm(hses_emu, capsys):
    assert main(["device", "robot", hses_emu.url, "servo-on"]) == 0
    capsys.readouterr()
    assert main(["device", "robot", hses_emu.url, "move", "--delta", "0", "0", "0.01", "--speed", "0.1", *WS,
                 "--confirm"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert np.allclose(np.asarray(out["T_flange2base"])[:3, 3], [0.5, 0.0, 0.41], atol=1e-3)


def test_robot_move_without_confirm_is_refused(hses_emu, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin.isatty", lambda: False, raising=False)
    main(["device", "robot", hses_emu.url, "servo-on"])
    capsys.readouterr()
    rc = main(["device", "robot", hses_emu.url, "move", "--delta", "0", "0", "0.01", *WS])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "operator declined" in err[0]
    assert not hses_emu.commands(hp.CMD_MOVE_CARTESIAN)


def test_robot_move_outside_workspace_exit_2(hses_emu, capsys):
    main(["device", "robot", hses_emu.url, "servo-on"])
    capsys.readouterr()
    rc = main(["device", "robot", hses_emu.url, "move", "--delta", "0", "0", "0.5", *WS, "--confirm"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "leaves the workspace" in err[-1]
    assert not hses_emu.commands(hp.CMD_MOVE_CARTESIAN)


@pytest.mark.parametrize("url_fmt", ["hses://127.0.0.1:{udp}?timeout=0.1&retries=0",
                                     "dh-modbus-tcp://127.0.0.1:{tcp}?timeout=0.2"])
def test_unreachable_device_exits_2_with_one_line(url_fmt, free_udp_port, free_tcp_port, capsys):
    rc = main(["device", "probe", url_fmt.format(udp=free_udp_port, tcp=free_tcp_port)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("sinref device: error:")


def test_emulator_in_another_process_is_probed_over_the_network():
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "sinref_app", "device", "emulate", "hses"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()  # printed once the socket is bound: the readiness signal
        assert url.startswith("hses://127.0.0.1:")
        out = subprocess.run([sys.executable, "-m", "sinref_app", "device", "probe", url], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["robot"]["mode"] == "remote"
    finally:
        proc.terminate()
        proc.wait(10)
