"""``sinref-app`` command-line errors and the idle-waiting screenshot (issue 37): a mistyped
``--project`` is refused, not created; a project under a file is a clear message; ``--screenshot``
waits for idle and exits 2 when the window never settles."""

from __future__ import annotations

import threading

import pytest

from sinref_app.app.project import Project
from sinref_app.errors import InputError


@pytest.fixture
def settings(tmp_path, monkeypatch):
    p = tmp_path / "app.json"
    monkeypatch.setenv("SINREF_APP_SETTINGS", str(p))
    return p


def test_a_mistyped_project_is_refused_and_not_created(tmp_path, settings, capsys):
    from sinref_app.ui.main import main

    typo = tmp_path / "projcet"
    assert main(["--project", str(typo), "--screenshot", str(tmp_path / "s.png"), "--no-connect"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0] and "--new-project" in err[0]
    assert not typo.exists() and not (tmp_path / "s.png").exists()
    assert not settings.exists() or "projcet" not in settings.read_text()  # not remembered either


def test_a_project_under_a_file_is_a_clear_message(tmp_path, settings, capsys):
    from sinref_app.ui.main import main

    f = tmp_path / "notes.txt"
    f.write_text("x")
    for flag in ("--project", "--new-project"):
        assert main([flag, str(f / "proj"), "--no-connect", "--screenshot", str(tmp_path / "s.png")]) == 2
        err = capsys.readouterr().err
        assert "is a file" in err and "Errno" not in err and "Traceback" not in err
    with pytest.raises(InputError, match="is a file"):
        Project.open(f / "proj")
    with pytest.raises(InputError, match="is a file"):
        Project.open(f)


def test_new_project_creates_and_the_screenshot_waits_for_idle(tmp_path, settings, capsys):
    from sinref_app.ui.main import main

    new = tmp_path / "cell_a"
    out = tmp_path / "shot.png"
    assert main(["--new-project", str(new), "--no-connect", "--screenshot", str(out), "--settle", "30"]) == 0
    assert (new / "project.json").is_file() and out.is_file()
    assert f"saved {out}" in capsys.readouterr().out
    # now it exists, --project opens it
    assert main(["--project", str(new), "--no-connect", "--screenshot", str(out)]) == 0


def test_project_and_new_project_together_are_refused(tmp_path, settings):
    from sinref_app.ui.main import main

    with pytest.raises(SystemExit) as e:
        main(["--project", str(tmp_path), "--new-project", str(tmp_path / "b")])
    assert e.value.code == 2


def test_the_screenshot_fails_with_exit_2_when_a_job_never_ends(qtbot, make_window, tmp_path):
    from PySide6.QtWidgets import QApplication

    from sinref_app.ui.main import NotSettledError, settle_and_grab

    win = make_window()
    release = threading.Event()
    win.ctl.run_job("never ends", lambda state: release.wait(30))
    out = tmp_path / "x.png"
    try:
        with pytest.raises(NotSettledError, match="never ends"):
            settle_and_grab(QApplication.instance(), win, out, 0.2, want_connected=False)
        assert not out.exists()
    finally:
        release.set()
        qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=10_000)
    settle_and_grab(QApplication.instance(), win, out, 10.0, want_connected=False)  # idle now: saved
    assert out.is_file()


def test_the_screenshot_waits_for_the_devices(qtbot, make_window):
    """Connected but no robot status yet is not idle; a moving robot is not idle."""
    from types import SimpleNamespace as NS

    from sinref_app.ui.main import not_idle

    win = make_window()
    assert not_idle(win, want_connected=False) is None
    assert "not connected" in not_idle(win, want_connected=True)
    dev = win.sections["devices"]
    dev.timer.stop()
    win.ctl.session = NS(robot=NS(fault=None), stopped=threading.Event())
    try:
        dev.last_status = {}
        assert "robot status" in not_idle(win, True)
        dev.last_status = {"robot": NS(moving=True)}
        assert "moving" in not_idle(win, True)
        dev.last_status = {"robot": NS(moving=False), "gripper": object()}
        win.show_section("objects")
        assert not_idle(win, True) is None
        win.show_section("devices")
        assert "camera image" in not_idle(win, True)
    finally:
        win.ctl.session = None


def test_the_window_asks_before_making_a_folder_a_new_project(qtbot, make_window, tmp_path):
    win = make_window(project=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    asked = []
    win.ctl.asker = lambda title, text: asked.append(title) or False  # the operator says no
    win.choose_project(str(empty))
    assert asked == ["New project"] and win.ctl.project is None and not (empty / "project.json").exists()
    win.ctl.asker = lambda title, text: True
    win.choose_project(str(empty))
    assert win.ctl.project is not None and (empty / "project.json").exists()
    asked.clear()
    win.ctl.asker = lambda title, text: asked.append(title) or True
    win.choose_project(str(empty))  # an existing project opens without a question
    assert asked == []
