"""``sinref-app``: the operator window; with no configuration it opens on ``sim://`` for all devices.

``sinref-app [--project DIR] [--settings FILE] [--no-connect]`` opens the window, connects the
devices of the settings (default: the simulated cell) and opens the last (or given) project.
``sinref-app --screenshot out.png [--section NAME] [--settle S]`` opens it, lets it settle (connected,
first status and camera image), saves the window as an image and exits; works under
``QT_QPA_PLATFORM=offscreen``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

SECTION_NAMES = ("devices", "calibration", "objects", "live", "grasp")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sinref-app", description=__doc__.splitlines()[0])
    p.add_argument("--project", type=Path, help="project folder (created if missing); default: the last one")
    p.add_argument("--settings", type=Path, help="settings file (default $SINREF_APP_SETTINGS or "
                                                 "~/.config/sinref/app.json)")
    p.add_argument("--no-connect", action="store_true", help="do not connect the devices at start")
    p.add_argument("--screenshot", type=Path, help="save the window to this image once settled, then exit")
    p.add_argument("--section", choices=SECTION_NAMES, default="devices", help="section to show first")
    p.add_argument("--settle", type=float, default=8.0, help="longest wait (s) for the window to settle before "
                                                              "the screenshot")
    return p


def create_window(args: argparse.Namespace):
    """The :class:`QApplication` (created if needed) and the main window, shown."""
    from PySide6.QtWidgets import QApplication

    from sinref_app.ui.main_window import MainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("SinRef Studio")
    win = MainWindow(settings_path=args.settings)
    if args.project is not None:
        try:
            win.ctl.open_project(args.project)
        except Exception as e:
            win.ctl.error(f"project {args.project}: {e}")
    else:
        win.ctl.open_last_project()
    win.show_section(args.section)
    win.show()
    if not args.no_connect:
        win.sections["devices"].connect_devices()
    return app, win


def settle_and_grab(app, win, path: Path, timeout_s: float) -> None:
    """Process events until connected + a first frame (or ``timeout_s``), then save the window."""
    from PySide6.QtCore import QEventLoop

    t0 = time.monotonic()
    dev = win.sections["devices"]

    def settled() -> bool:
        if win.ctl.runner.busy:
            return False
        if win.ctl.session is None:
            return args_no_connect(win)
        return "robot" in dev.last_status and (dev.image.image is not None or not dev.live_check.isChecked()
                                               or win.tabs.currentWidget() is not dev)

    while time.monotonic() - t0 < timeout_s and not settled():
        app.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 50)
        if win.ctl.session is not None and win.tabs.currentWidget() is dev and dev.image.image is None:
            dev.poll()
        time.sleep(0.01)
    for _ in range(5):
        app.processEvents()
    path.parent.mkdir(parents=True, exist_ok=True)
    if not win.grab().save(str(path)):
        raise SystemExit(f"sinref-app: could not write {path}")


def args_no_connect(win) -> bool:
    return getattr(win, "_no_connect", False)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    app, win = create_window(args)
    win._no_connect = args.no_connect
    if args.screenshot is not None:
        settle_and_grab(app, win, args.screenshot, args.settle)
        print(f"saved {args.screenshot}")
        win.close()
        return 0
    return app.exec()


if __name__ == "__main__":
    sys.exit(main())
