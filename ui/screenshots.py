"""Screenshots of every section from the running window on the simulated cell (for ``docs/``).

``python -m sinref_app.ui.screenshots OUT_DIR [--url URL]`` connects, detects the board, teaches
every object of the cell, finds them (Live), previews the plan and runs "Grasp all" (Grasp),
grabbing each section as ``OUT_DIR/app_<section>.png`` once its job is done. Offscreen by default.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sinref_app.ui.screenshots")
    p.add_argument("out", type=Path)
    p.add_argument("--url", default="sim://docs?objects=ycb:010,ycb:009")
    a = p.parse_args(argv)
    from PySide6.QtWidgets import QApplication

    from sinref_app.app.settings import AppSettings, save_settings
    from sinref_app.ui.main_window import MainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    tmp = Path(tempfile.mkdtemp(prefix="docs_app_"))
    save_settings(AppSettings(camera_url=a.url, robot_url=a.url, gripper_url=a.url), tmp / "app.json")
    win = MainWindow(settings_path=tmp / "app.json")
    win.ctl.asker = lambda title, text: True  # the screenshots' operator says yes to every dialog
    win.resize(1280, 860)
    win.show()
    win.ctl.open_project(tmp / "project")

    def wait(cond, timeout_s=300.0):
        t0 = time.monotonic()
        while not cond() and time.monotonic() - t0 < timeout_s:
            app.processEvents()
            time.sleep(0.005)

    def idle():
        wait(lambda: not win.ctl.runner.busy)

    def grab(section: str, name: str | None = None):
        win.show_section(section)
        for _ in range(20):
            app.processEvents()
            time.sleep(0.01)
        a.out.mkdir(parents=True, exist_ok=True)
        path = a.out / f"app_{name or section}.png"
        win.grab().save(str(path))
        print(f"saved {path}")

    a.out.mkdir(parents=True, exist_ok=True)
    win.sections["devices"].connect_devices()
    wait(lambda: win.ctl.session is not None)
    idle()
    dev = win.sections["devices"]
    win.show_section("devices")
    wait(lambda: dev.image.image is not None, 30)
    grab("devices")
    cal = win.sections["calibration"]
    win.show_section("calibration")
    cal.camera_over_board()
    wait(lambda: cal.board_view is not None)
    idle()
    grab("calibration")
    session = win.ctl.session
    objs = win.sections["objects"]
    objs.simulated_operator = True  # no person at these screenshots: the stand-in annotates (logged so)
    win.show_section("objects")
    from sinref_app.drivers.registry import scene_for

    for k, name in enumerate(scene_for(session.requested_urls).object_names()):
        if k == 0 and objs.annotate_btn.isEnabled():  # the first one through the annotator widget
            objs.annotate(name)
            wait(lambda: objs.annotator is not None or not win.ctl.runner.busy)
            if objs.annotator is not None:
                dlg = objs.annotator_dialog
                objs.annotator.render_preview_now()
                for _ in range(20):
                    app.processEvents()
                    time.sleep(0.01)
                dlg.grab().save(str(a.out / "app_annotate.png"))
                print(f"saved {a.out / 'app_annotate.png'}")
                objs.annotator.save()  # the proposal as it is
                idle()
                continue
        objs.teach(name)
        idle()
    grab("objects")
    live = win.sections["live"]
    live.find_now()
    idle()
    grab("live")
    grasp = win.sections["grasp"]
    grasp.preview()
    idle()
    grab("grasp", "grasp_plan")
    grasp.grasp_all()
    idle()
    grab("grasp")
    win.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
