"""STOP that always works and a banner that says so (issue 37): Esc stops from a modal dialog and
after a dialog closed; every dialog has a STOP; the banner stays STOPPED until Acknowledge."""

from __future__ import annotations

import threading
from types import SimpleNamespace as NS

from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import QApplication, QDialog, QMessageBox, QPushButton, QVBoxLayout


class FakeSession:
    """What the controller and the banner use of a CellSession: stop, acknowledge, a fault latch."""

    def __init__(self) -> None:
        self.stopped = threading.Event()
        self.stop_reason = ""
        self.robot = NS(fault=None)
        self.urls = {"robot": "fake://arm"}
        self.T_tcp2flange = None

    def stop(self, reason: str = "STOP") -> None:
        self.stop_reason = reason
        self.stopped.set()
        self.robot.fault = f"operator stop: {reason}"

    def acknowledge(self) -> None:
        self.stopped.clear()
        self.stop_reason = ""
        self.robot.fault = None

    def close(self) -> None:
        pass


def _window_with_fake_session(make_window, win=None):
    win = win or make_window()
    win.sections["devices"].timer.stop()  # no polling of the fake
    win.ctl.session = FakeSession()
    win.banner.refresh()
    return win


def test_banner_shows_stopped_until_acknowledge_and_no_event_overwrites_it(qtbot, make_window):
    win = make_window()
    assert win.banner.state.state == "disconnected" and "Connect" in win.banner.text()
    win = _window_with_fake_session(make_window, win)
    assert win.banner.state.state == "connected"
    qtbot.keyClick(win, Qt.Key.Key_Escape)
    assert win.banner.state.state == "stopped" and "Acknowledge" in win.banner.text()
    for k in range(5):  # log events of every level, and a job that comes and goes
        win.ctl.info(f"info {k}")
        win.ctl.error(f"error {k}")
        win.ctl._safety_event(f"safety {k}")
    done = []
    win.ctl.run_job("detect board", lambda state: None, on_done=done.append)
    qtbot.waitUntil(lambda: bool(done), timeout=5000)
    win.banner.refresh()
    assert win.banner.state.state == "stopped" and "Acknowledge" in win.banner.text()

    def refused(state):
        raise __import__("sinref_app.errors", fromlist=["SafetyViolation"]).SafetyViolation(
            "stopped by the operator: STOP pressed")

    win.ctl.run_job("camera over board", refused)
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=5000)
    err = [t for level, t in win.log_lines if level == "error"][-1]
    assert "camera over board failed" in err and "press Acknowledge" in err.splitlines()[0]
    qtbot.keyClick(win, Qt.Key.Key_A, Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier)
    assert win.banner.state.state == "connected"
    win.ctl.session = None


def test_a_latched_safety_fault_alone_also_shows_stopped(qtbot, make_window):
    win = _window_with_fake_session(make_window)
    win.ctl.session.robot.fault = "move did not return within 61 s (deadline watchdog)"
    win.ctl._safety_event("robot stopped: deadline watchdog")  # the safety event refreshes the banner
    qtbot.waitUntil(lambda: win.banner.state.state == "stopped", timeout=2000)
    assert "deadline watchdog" in win.banner.text()
    win.ctl.session = None


def test_escape_in_a_modal_dialog_stops_and_the_dialog_has_a_stop_button(qtbot, make_window):
    win = make_window()
    dlg = QDialog(win)
    QVBoxLayout(dlg).addWidget(QPushButton("something"))
    dlg.setModal(True)  # an application shortcut of the main window is blocked behind it
    dlg.show()
    qtbot.waitExposed(dlg)
    stop_btn = dlg.findChild(QPushButton, "dialog_stop")
    assert stop_btn is not None and stop_btn.isVisible()
    n = len(win.ctl.stop_times)
    qtbot.keyClick(dlg, Qt.Key.Key_Escape)
    assert len(win.ctl.stop_times) == n + 1  # once, not once per widget the key passes
    stop_btn.click()
    assert len(win.ctl.stop_times) == n + 2
    dlg.close()


def test_after_a_dialog_closed_the_main_window_is_active_and_escape_stops(qtbot, make_window):
    win = make_window()
    dlg = QDialog(win)
    dlg.show()
    dlg.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is dlg, timeout=5000)
    dlg.close()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is win, timeout=5000)
    n = len(win.ctl.stop_times)
    target = QApplication.focusWidget() or QApplication.activeWindow()
    qtbot.keyClick(target, Qt.Key.Key_Escape)
    assert len(win.ctl.stop_times) == n + 1


def test_the_confirmation_dialog_has_stop_and_stop_answers_no(qtbot, make_window):
    win = _window_with_fake_session(make_window)
    seen = []

    def press_stop():
        box = QApplication.activeModalWidget()
        seen.append(box)
        box.findChild(QPushButton, "dialog_stop").click()

    QTimer.singleShot(50, press_stop)
    answer = win.ctl._ask_dialog("Confirm robot motion", "What for: test\nMove the robot?")
    assert isinstance(seen[0], QMessageBox)
    assert answer is False and win.ctl.session.stopped.is_set()
    assert win.banner.state.state == "stopped"
    win.ctl.session = None


def test_qt_standard_dialogs_get_a_stop_button_that_stops(qtbot, make_window):
    from PySide6.QtWidgets import QFileDialog, QInputDialog

    win = make_window()
    seen = {}

    def probe(kind):
        dlg = QApplication.activeModalWidget()
        b = dlg.findChild(QPushButton, "dialog_stop")
        n = len(win.ctl.stop_times)
        b.click()
        seen[kind] = (b.isVisible(), len(win.ctl.stop_times) - n, dlg.isVisible())
        dlg.reject()

    QTimer.singleShot(50, lambda: probe("input"))
    QInputDialog.getText(win, "Teach an object", "Object name:")
    QTimer.singleShot(50, lambda: probe("file"))
    QFileDialog.getExistingDirectory(win, "Open", "", QFileDialog.Option.DontUseNativeDialog)
    assert seen == {"input": (True, 1, True), "file": (True, 1, True)}  # visible, one STOP, dialog still open
