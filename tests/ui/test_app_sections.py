"""Every section of the operator window constructed offscreen, and its main controls without devices
(or with the simulated cell where a control needs one)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from PySide6.QtCore import Qt

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord, save_reference


def _record(name="box"):
    K = CameraIntrinsics(fx=300.0, fy=300.0, cx=40.0, cy=30.0, width=80, height=60)
    mask = np.zeros((60, 80), bool)
    mask[20:40, 30:50] = True
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[mask] = (200, 50, 20)
    T = np.eye(4)
    T[2, 3] = 0.5
    return ReferenceRecord(name=name, rgb=rgb, depth_m=np.full((60, 80), 0.5), mask=mask, intrinsics=K,
                           T_obj2cam=T, box_size_m=np.array([0.05, 0.05, 0.02]))


def test_window_has_five_sections_stop_everywhere_and_shortcuts(qtbot, make_window):
    from sinref_app.ui.main_window import SECTIONS

    win = make_window()
    assert list(win.sections) == list(SECTIONS) and win.tabs.count() == 5
    for k, name in enumerate(SECTIONS):
        qtbot.keyClick(win, getattr(Qt.Key, f"Key_{k + 1}"), Qt.KeyboardModifier.ControlModifier)
        assert win.tabs.currentWidget() is win.sections[name]
        assert win.stop_btn.isVisible()  # always visible, whatever the section
    for keys in ("Esc", "Ctrl+D", "Ctrl+O", "Ctrl+B", "Ctrl+H", "Ctrl+T", "Ctrl+I", "Ctrl+F", "Ctrl+P", "Ctrl+G"):
        assert keys in win.shortcuts
    # STOP with nothing connected: logged, nothing breaks
    qtbot.keyClick(win, Qt.Key.Key_Escape)
    assert win.ctl.stop_times and any("STOP" in t for _, t in win.log_lines)


def test_actions_without_devices_say_what_is_missing(qtbot, make_window):
    win = make_window()
    win.sections["live"].find_now()
    win.sections["grasp"].grasp_all()
    win.sections["grasp"].preview()
    win.sections["calibration"].run_handeye()
    errors = [t for level, t in win.log_lines if level == "error"]
    assert len(errors) == 4 and all("connect the devices first" in e for e in errors)
    assert not win.ctl.runner.busy


def test_corrupt_settings_are_reported_in_the_log(qtbot, tmp_path):
    from sinref_app.ui.main_window import MainWindow

    bad = tmp_path / "app.json"
    bad.write_text("{broken")
    win = MainWindow(settings_path=bad)
    qtbot.addWidget(win)
    assert any(level == "warn" and "unusable" in t for level, t in win.log_lines)
    assert win.ctl.settings.robot_url == "sim://"
    assert list(tmp_path.glob("app.json.corrupt-*"))


def test_objects_import_rename_delete_with_thumbnails(qtbot, make_window, tmp_path):
    win = make_window()
    objs = win.sections["objects"]
    src = save_reference(_record("widget"), tmp_path / "elsewhere" / "widget")
    objs.import_record(str(src))
    assert objs.names() == ["widget"]
    assert not objs.list.item(0).icon().isNull()  # the thumbnail
    objs.list.setCurrentRow(0)
    objs.ask_name = lambda title, default: "gadget"
    qtbot.keyClick(win, Qt.Key.Key_F2)
    assert objs.names() == ["gadget"]
    objs.list.setCurrentRow(0)
    objs.delete()  # confirmed through the patched asker
    assert objs.names() == [] and win.ctl.project.object_names() == []
    objs.import_record(str(tmp_path / "missing"))
    assert any(level == "error" and "not found" in t for level, t in win.log_lines)


def test_job_runner_reports_progress_result_and_cancel(qtbot, make_window):
    win = make_window()
    seen = []
    release = threading.Event()

    def job(state, n):
        for k in range(n):
            state.progress((k + 1) / n, f"step {k + 1}")
        release.wait(10)
        return "cancelled" if state.cancelled else "done"

    got = []
    win.ctl.runner.progress.connect(lambda f, m: seen.append((f, m)))
    win.ctl.run_job("demo", job, 3, on_done=got.append)
    assert win.ctl.run_job("second", job, 1) is None  # one job at a time
    qtbot.waitUntil(lambda: len(seen) == 3, timeout=5000)
    win.ctl.runner.cancel()
    release.set()
    qtbot.waitUntil(lambda: got == ["cancelled"], timeout=5000)
    assert [m for _, m in seen] == ["step 1", "step 2", "step 3"] and not win.ctl.runner.busy
    assert win.job_bar.value() == 1000

    def broken(state):
        raise ValueError("a bug")

    win.ctl.run_job("broken", broken)
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=5000)
    assert any(level == "error" and "ValueError: a bug" in t for level, t in win.log_lines)


def test_tcp_wizard_solves_and_stores_in_the_project(qtbot, make_window):
    from sinref_app.geometry.transforms import make_T, rotvec_to_R

    win = make_window()
    cal = win.sections["calibration"]
    tip = np.array([0.0, 0.0, 0.12])  # tool point in the flange frame
    fixed = np.array([0.5, 0.0, 0.1])
    rng = np.random.default_rng(0)
    for _ in range(5):
        R = rotvec_to_R(rng.normal(0, 0.4, 3))
        cal.tcp.record_touch(make_T(R, fixed - R @ tip))
    cal.solve_tcp()
    assert "tcp" in cal.pending and cal.tcp_accept.isEnabled()
    cal.accept("tcp")
    rec = win.ctl.project.load_calibration("tcp")
    assert np.allclose(rec["result"]["tool_point_flange_m"], tip, atol=1e-6)
    cal.clear_tcp()
    cal.solve_tcp()  # too few poses: a message, nothing pending
    assert "tcp" not in cal.pending
    assert any(level == "error" and "touch poses" in t for level, t in win.log_lines)


def test_devices_section_shows_status_and_the_live_image(qtbot, make_window, connect):
    url = "sim://ui-devices?objects=none&scale=0.5"
    win = make_window(url)
    session = connect(win)
    dev = win.sections["devices"]
    assert not dev.connect_btn.isEnabled() and dev.disconnect_btn.isEnabled()
    qtbot.waitUntil(lambda: dev.image.image is not None, timeout=20_000)
    assert dev.image.image.shape == (240, 320, 3)
    assert "servo on" in dev.robot_label.text() and "arrived" in dev.gripper_label.text()
    win.ctl.stop("test")
    qtbot.waitUntil(lambda: dev.alarm_list.count() == 1, timeout=10_000)
    assert "fault latched" in dev.alarm_list.item(0).text() and dev.ack_btn.isEnabled()
    dev.ack_btn.click()
    assert session.robot.fault is None
    qtbot.waitUntil(lambda: dev.alarm_list.count() == 0, timeout=10_000)
    qtbot.keyClick(win, Qt.Key.Key_D, Qt.KeyboardModifier.ControlModifier)  # disconnect
    assert win.ctl.session is None and dev.connect_btn.isEnabled()


def test_handeye_wizard_through_the_window_recovers_the_mount(qtbot, make_window, connect):
    """Board detection, the sampled poses (each motion confirmed), solve, accept -> project file."""
    from sinref_app.drivers.sim.cell import T_CAM2FLANGE

    url = "sim://ui-calib?objects=none"
    win = make_window(url)
    connect(win)
    asked = []
    win.ctl.asker = lambda title, text: asked.append(title) or True
    cal = win.sections["calibration"]
    cal.n_poses.setValue(6)
    cal.camera_over_board()
    qtbot.waitUntil(lambda: cal.board_view is not None and not win.ctl.runner.busy, timeout=60_000)
    assert cal.board_view.T_board2cam is not None, cal.board_view.reason
    first = cal.board_view
    cal.live_detect.setChecked(True)  # live detection: a new view after each result
    qtbot.waitUntil(lambda: cal.board_view is not first, timeout=30_000)
    cal.live_detect.setChecked(False)
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=30_000)
    cal.run_handeye()
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=120_000)
    assert "hand_eye" in cal.pending, win.log_lines[-5:]
    assert asked.count("Confirm robot motion") >= 7  # over the board + 6 poses + the way back
    X = cal.handeye_run.result.X
    assert np.linalg.norm(X[:3, 3] - T_CAM2FLANGE[:3, 3]) < 0.005  # scoring against the sim mount
    cal.accept("hand_eye")
    assert win.ctl.project.T_cam2flange() is not None
    cal.solve_intrinsics()
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=60_000)
    assert "intrinsics" in cal.pending


@pytest.mark.parametrize("section", ["devices", "calibration", "objects", "live", "grasp"])
def test_screenshot_command_saves_each_section(tmp_path, section, monkeypatch):
    from sinref_app.ui.main import main

    monkeypatch.setenv("SINREF_APP_SETTINGS", str(tmp_path / "app.json"))
    out = tmp_path / f"{section}.png"
    assert main(["--screenshot", str(out), "--section", section, "--no-connect", "--settle", "1"]) == 0
    from PySide6.QtGui import QImage

    img = QImage(str(out))
    assert img.width() >= 800 and img.height() >= 500


def test_a_device_that_cannot_be_reached_is_reported_and_the_app_stays_usable(qtbot, make_window):
    """A real-robot URL without the project's calibrations: one clear line, nothing half-open."""
    win = make_window()
    dev = win.sections["devices"]
    dev.url_edits["robot"].setCurrentText("hses://127.0.0.1:9?timeout=0.1&retries=0")
    dev.connect_devices()
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=30_000)
    assert win.ctl.session is None and dev.connect_btn.isEnabled()
    assert dev.conn_label.text().startswith("not connected:")
    errors = [t for level, t in win.log_lines if level == "error"]
    assert len(errors) == 1 and errors[0].startswith("connect failed: "), errors
    assert win.ctl.settings.robot_url.startswith("hses://")  # what was tried is remembered
