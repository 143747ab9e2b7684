"""``sinref-app``: the operator window; with no configuration it opens on ``sim://`` for all devices.

``sinref-app [--project DIR | --new-project DIR] [--settings FILE] [--no-connect]`` opens the
window, connects the devices of the settings (default: the simulated cell) and opens the last (or
given) project. ``--project`` opens an existing project only: a mistyped path is refused (exit 2)
instead of silently becoming a new, empty project; ``--new-project`` creates one.
``sinref-app --screenshot out.png [--section NAME] [--settle S]`` opens it, waits until the app is
idle (no job running, connected unless ``--no-connect``, the robot's status read and not moving, the
gripper's read, a first camera image on the Devices section), saves the window as an image and
exits; if it is not idle within ``S`` seconds it saves nothing and exits 2 saying what it waited
for. Works under ``QT_QPA_PLATFORM=offscreen``. Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sinref_app.errors import SinrefError

SECTION_NAMES = ("devices", "calibration", "objects", "live", "grasp")
#: the idle condition must hold on this many checks in a row (queued signals flushed between them)
IDLE_CHECKS = 3


class NotSettledError(SinrefError):
    """The window did not become idle in time (``--screenshot``)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sinref-app", description=__doc__.splitlines()[0])
    proj = p.add_mutually_exclusive_group()
    proj.add_argument("--project", type=Path, help="an existing project folder (default: the last one)")
    proj.add_argument("--new-project", type=Path, metavar="DIR", help="create a project in DIR (new or empty folder) and "
                                                                     "open it")
    p.add_argument("--settings", type=Path, help="settings file (default $SINREF_APP_SETTINGS or "
                                                 "~/.config/sinref/app.json)")
    p.add_argument("--no-connect", action="store_true", help="do not connect the devices at start")
    p.add_argument("--screenshot", type=Path, help="save the window to this image once settled, then exit")
    p.add_argument("--section", choices=SECTION_NAMES, default="devices", help="section to show first")
    p.add_argument("--settle", type=float, default=60.0, help="longest wait (s) for the window to be idle before "
                                                               "the screenshot (exit 2 after it)")
    return p


def create_window(args: argparse.Namespace):
    """The :class:`QApplication` (created if needed) and the main window, shown."""
    from PySide6.QtWidgets import QApplication

    from sinref_app.ui.main_window import MainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("SinRef Studio")
    win = MainWindow(settings_path=args.settings)
    folder = getattr(args, "new_project", None) or args.project
    if folder is not None:
        try:
            win.ctl.open_project(folder, create=getattr(args, "new_project", None) is not None)
        except SinrefError as e:
            win.ctl.error(f"project {folder}: {e}")
    else:
        win.ctl.open_last_project()
    win.show_section(args.section)
    win.show()
    if not args.no_connect:
        win.sections["devices"].connect_devices()
    return app, win


def not_idle(win, want_connected: bool) -> str | None:
    """What the window still waits for before it is idle (None: idle). Raises
    :class:`NotSettledError` when it can never become idle (the connect failed)."""
    dev = win.sections["devices"]
    if win.ctl.runner.busy:
        return f"the job {win.ctl.runner.name!r} is running"
    if win.ctl.session is None:
        if not want_connected:
            return None
        status = dev.conn_label.text()
        if status.startswith("not connected:"):
            raise NotSettledError(f"the devices did not connect ({status[len('not connected:'):].strip()})")
        return "the devices are not connected yet"
    if dev._polling:
        return "a device status read is in flight"
    st = dev.last_status
    if "robot" not in st:
        return "no robot status yet" + (f" ({st['robot_error']})" if "robot_error" in st else "")
    if st["robot"].moving:
        return "the robot is moving"
    if "gripper" not in st and "gripper_error" not in st:
        return "no gripper status yet"
    if win.tabs.currentWidget() is dev and dev.live_check.isChecked() and dev.image.image is None:
        return "no camera image yet"
    return None


def settle_and_grab(app, win, path: Path, timeout_s: float, *, want_connected: bool = True) -> None:
    """Process events until :func:`not_idle` says idle on :data:`IDLE_CHECKS` checks in a row, then
    save the window to ``path``; :class:`NotSettledError` (nothing saved) after ``timeout_s``."""
    from PySide6.QtCore import QEventLoop

    t0 = time.monotonic()
    dev = win.sections["devices"]
    ok, waiting = 0, "nothing yet"
    while ok < IDLE_CHECKS:
        app.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 50)
        reason = not_idle(win, want_connected)
        ok = ok + 1 if reason is None else 0
        waiting = reason or waiting
        if ok:
            continue
        if time.monotonic() - t0 > timeout_s:
            raise NotSettledError(f"the window was not idle within {timeout_s:g} s (waiting for: {waiting}); "
                                  "no screenshot saved")
        if win.ctl.session is not None and not dev._polling and reason != "the robot is moving":
            dev.poll()  # do not wait for the poll timer
        time.sleep(0.01)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not win.grab().save(str(path)):
        raise NotSettledError(f"could not write {path}")


def check_project_args(args: argparse.Namespace) -> None:
    """Refuse, before any window opens, a ``--project`` that is not a project (a typo would
    otherwise become a new, empty project) and a project path under a file."""
    from sinref_app.app.project import check_project_folder, is_project
    from sinref_app.errors import MissingFileError

    if args.new_project is not None:
        check_project_folder(args.new_project)
    if args.project is not None:
        check_project_folder(args.project)
        if not is_project(args.project):
            what = "does not exist" if not args.project.exists() else "is not a SinRef project (no project.json)"
            raise MissingFileError(f"--project {args.project} {what}; check the path, or pass --new-project "
                                   f"{args.project} to create a project there")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_project_args(args)
        if args.settle <= 0:
            from sinref_app.errors import InvalidOptionError

            raise InvalidOptionError(f"--settle must be positive, got {args.settle:g}")
    except SinrefError as e:
        print(f"sinref-app: {e}", file=sys.stderr)
        return 2
    app, win = create_window(args)
    if args.screenshot is not None:
        try:
            settle_and_grab(app, win, args.screenshot, args.settle, want_connected=not args.no_connect)
        except SinrefError as e:
            print(f"sinref-app: {e}", file=sys.stderr)
            return 2
        finally:
            win.close()
        print(f"saved {args.screenshot}")
        return 0
    return app.exec()


if __name__ == "__main__":
    sys.exit(main())
