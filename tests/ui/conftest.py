"""Fixtures for the operator window's tests: a window on its own settings file and project folder."""

from __future__ import annotations

import pytest


@pytest.fixture
def make_window(qtbot, tmp_path):
    """``make_window(url=None)``: a shown MainWindow whose settings point at ``url`` for all devices;
    the window is closed and the simulated cell dropped at teardown."""
    made = []

    def make(url: str | None = None, project: bool = True):
        from sinref_app.app.settings import AppSettings, save_settings
        from sinref_app.ui.main_window import MainWindow

        settings = tmp_path / "app.json"
        if url is not None:
            save_settings(AppSettings(camera_url=url, robot_url=url, gripper_url=url, live_period_s=0.2), settings)
        win = MainWindow(settings_path=settings)
        win.ctl.asker = lambda title, text: True  # the operator says yes (a test may replace this)
        qtbot.addWidget(win)
        win.show()
        with qtbot.waitActive(win, timeout=5000):
            win.activateWindow()
        if project:
            win.ctl.open_project(tmp_path / "project")
        made.append((win, url))
        return win

    yield make
    from sinref_app.drivers.sim.process import close_cell_process as close_cell

    for win, url in made:
        if win.ctl.session is not None and win.ctl.runner.busy:
            win.ctl.stop("test teardown")
        qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=60_000)
        win.close()
        if url is not None and url.startswith("sim://"):
            close_cell(url)


@pytest.fixture
def connect(qtbot):
    """``connect(win)``: press Connect and wait for the session (the sim cell takes seconds to build)."""

    def do(win, timeout_ms: int = 60_000):
        win.sections["devices"].connect_devices()
        qtbot.waitUntil(lambda: win.ctl.session is not None, timeout=timeout_ms)
        qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=timeout_ms)
        return win.ctl.session

    return do
