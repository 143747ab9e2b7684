"""STOP (Esc) during a move halts the simulated arm through the safety layer; the app stays usable."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt


def test_escape_during_a_move_stops_the_arm_and_the_app_stays_usable(qtbot, make_window, connect):
    url = "sim://ui-stop?objects=none&scale=0.5&realtime=1"  # the arm moves in real time: STOP catches it mid-move
    win = make_window(url)
    session = connect(win)
    cal = win.sections["calibration"]
    win.show_section("calibration")
    start = session.T_flange2base()[:3, 3].copy()
    asked = []
    win.ctl.asker = lambda title, text: asked.append(text) or True
    cal.camera_over_board()  # a ~0.4 m move, confirmed through the (patched) dialog
    # STOP once the arm is on its way (moving and 5 mm from where it started)
    qtbot.waitUntil(lambda: session.robot.status().moving
                    and np.linalg.norm(session.T_flange2base()[:3, 3] - start) > 0.005, timeout=30_000)
    qtbot.keyClick(win, Qt.Key.Key_Escape)
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=30_000)
    assert win.ctl.stop_times, "Esc did not reach STOP"
    # the confirmation was in operator terms: what for, the target TCP in mm / deg, length, speed
    assert asked and "What for: put the wrist camera over the calibration board" in asked[0], asked
    assert "Target TCP: x " in asked[0] and " mm; roll " in asked[0] and "Length: " in asked[0]
    assert "Speed: " in asked[0]
    assert session.stopped.is_set() and session.robot.fault
    assert not session.robot.status().moving
    halted = session.T_flange2base()[:3, 3].copy()
    assert np.linalg.norm(halted - start) > 0.002  # it was moving ...
    target = cal.board_x.value(), cal.board_y.value()
    assert np.linalg.norm(halted[:2] - np.array(target)) > 0.02  # ... and did not arrive
    from sinref_app.drivers.registry import scene_for

    scene_for(session.requested_urls).settle(240)  # one more simulated second: the arm holds where it stopped
    assert np.linalg.norm(session.T_flange2base()[:3, 3] - halted) < 0.003
    assert any(level == "safety" and "STOP" in t for level, t in win.log_lines)
    assert win.banner.state.state == "stopped" and "Acknowledge" in win.banner.text()
    # refused while the fault is latched, usable again after Acknowledge
    win.ctl.asker = lambda title, text: True
    cal.camera_over_board()
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=30_000)
    assert np.linalg.norm(session.T_flange2base()[:3, 3] - halted) < 0.003
    refused = [t for level, t in win.log_lines if level == "error"][-1]
    assert "press Acknowledge" in refused.splitlines()[0], refused  # the refusal says what to do
    win.banner.refresh()
    assert win.banner.state.state == "stopped"  # no event overwrote it
    qtbot.keyClick(win, Qt.Key.Key_A, Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier)
    assert not session.stopped.is_set() and session.robot.fault is None
    assert win.banner.state.state == "connected"
    cal.camera_over_board()
    qtbot.waitUntil(lambda: cal.board_view is not None or not win.ctl.runner.busy, timeout=60_000)
    assert cal.board_view is not None or win.ctl.runner.busy, win.log_lines[-6:]
    qtbot.waitUntil(lambda: cal.board_view is not None, timeout=60_000)  # moved, then detected the board
    assert cal.board_view is not None, win.log_lines[-6:]
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=30_000)
    assert cal.board_view.n_corners > 0
