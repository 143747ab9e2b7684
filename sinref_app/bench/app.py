"""Measurements of the operator window (run by ``sinref bench app`` in a child process).

Bench layer (above :mod:`sinref_app.ui`): it drives the window and times the simulated camera's
renders, which the window itself never imports.

``python -m sinref_app.bench.app launch``: builds and shows the window (no devices), lets the event
loop run once and prints ``{"usable_at": <epoch s>}``: the parent times launch -> usable window.

``python -m sinref_app.bench.app run --url URL``: in one window on the simulated cell,

- connects, teaches every object of the cell through the Objects section (the teach flow);
- **event-loop stall**: a 5 ms ``QTimer`` heartbeat runs during "Grasp all" (confirmed through the
  injectable answer); the longest gap between two beats is the longest stall (it includes the
  5 ms period, so it is an upper bound). The simulated camera's renders are timed too (pybullet's
  software renderer holds the GIL for a whole frame), and the longest stall outside them is
  reported beside the overall one;
- **STOP latency**: ``--stops N`` times a long move is started, STOP is clicked while the arm moves
  and the time until the robot reports it is no longer moving (the simulated arm holds its
  current joints) is taken; the arm is acknowledged and sent back between trials.

Prints one JSON object on stdout; progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def launch() -> None:
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from sinref_app.ui.main_window import MainWindow

    app = QApplication(sys.argv[:1])
    settings = os.path.join(tempfile.mkdtemp(prefix="bench_app_"), "app.json")
    win = MainWindow(settings_path=settings)
    win.show()

    def usable() -> None:  # first pass of the event loop after show(): painted, taking input
        print(json.dumps({"usable_at": time.time()}), flush=True)
        app.quit()

    QTimer.singleShot(0, usable)
    app.exec()


def _wait(app, cond, timeout_s: float) -> bool:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout_s:
            return False
        app.processEvents()
        time.sleep(0.002)
    return True


def _record_renders(intervals: list) -> None:
    """Bench instrumentation: note when the simulated camera's renderer runs. pybullet's software
    renderer is one C call that holds the GIL for the whole frame, so the GUI thread cannot run
    Python meanwhile; the bench reports the stalls with and without those intervals."""
    import functools

    import pybullet  # the bench layer may (the window may not): instrumentation only

    f = pybullet.getCameraImage

    @functools.wraps(f)
    def timed(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            intervals.append((t0, time.perf_counter()))

    pybullet.getCameraImage = timed


def _stalls(beats: list[float], renders: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    """(longest gap, 99th percentile, longest gap not overlapping a render, longest render) in ms."""
    import numpy as np

    b = np.asarray(beats)
    if b.size < 2:
        return 0.0, 0.0, 0.0, 0.0
    gaps = np.diff(b)
    clean = [g for a, e, g in zip(b[:-1], b[1:], gaps) if not any(r1 > a and r0 < e for r0, r1 in renders)]
    in_run = [r1 - r0 for r0, r1 in renders if r0 >= b[0] and r1 <= b[-1]]
    return (float(gaps.max() * 1000), float(np.percentile(gaps, 99) * 1000), float(max(clean, default=0.0) * 1000),
            float(max(in_run, default=0.0) * 1000))


def run(url: str, stops: int, planner: str) -> dict:
    import numpy as np
    from PySide6.QtCore import Qt, QTimer
    from PySide6.QtWidgets import QApplication

    from sinref_app.ui.main_window import MainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    renders: list[tuple[float, float]] = []
    _record_renders(renders)
    tmp = tempfile.mkdtemp(prefix="bench_app_")
    from sinref_app.app.settings import AppSettings, save_settings

    save_settings(AppSettings(camera_url=url, robot_url=url, gripper_url=url), os.path.join(tmp, "app.json"))
    win = MainWindow(settings_path=os.path.join(tmp, "app.json"))
    win.ctl.asker = lambda title, text: True
    win.show()
    win.ctl.open_project(os.path.join(tmp, "project"))
    out: dict = {"url": url}
    t0 = time.perf_counter()
    win.sections["devices"].connect_devices()
    if not _wait(app, lambda: win.ctl.session is not None and not win.ctl.runner.busy, 120):
        raise SystemExit("bench app: the devices did not connect")
    out["connect_s"] = time.perf_counter() - t0
    session = win.ctl.session
    objs = win.sections["objects"]
    objs.simulated_operator = True  # a benchmark has no person at the annotator: the named stand-in
    from sinref_app.drivers.registry import scene_for

    scene = scene_for(session.requested_urls)
    names = scene.object_names() if scene is not None else []
    for name in names:
        _say(f"teach {name}")
        objs.teach(name)
        _wait(app, lambda: not win.ctl.runner.busy, 300)
    out["taught"] = objs.names()

    # -- event-loop stall during grasp all ------------------------------------------------------
    beats: list[float] = []
    hb = QTimer()
    hb.setTimerType(Qt.TimerType.PreciseTimer)
    hb.timeout.connect(lambda: beats.append(time.perf_counter()))
    grasp = win.sections["grasp"]
    grasp.planner.setCurrentText(planner)
    win.show_section("grasp")
    _say("grasp all")
    hb.start(5)
    t0 = time.perf_counter()
    grasp.grasp_all()
    # the loop runs by itself (app.exec-like) so the heartbeat sees every stall of the GUI thread
    from PySide6.QtCore import QEventLoop

    loop = QEventLoop()
    win.ctl.runner.finished.connect(lambda n: loop.quit() if n == "grasp all" else None)
    if win.ctl.runner.busy:
        loop.exec()
    hb.stop()
    out["grasp_all_s"] = time.perf_counter() - t0
    out["heartbeat_period_ms"] = 5
    out["heartbeats"] = len(beats)
    (out["longest_stall_ms"], out["stall_p99_ms"], out["longest_stall_outside_renders_ms"],
     out["longest_render_ms"]) = _stalls(beats, renders)
    rep = grasp.last_report
    out["grasp_tally"] = grasp.tally.text()
    out["grasp_outcomes"] = {o.name: o.outcome for o in rep.objects} if rep is not None else {}

    # -- STOP latency ---------------------------------------------------------------------------
    cal = win.sections["calibration"]
    win.show_section("calibration")
    lat: list[float] = []
    rng = np.random.default_rng(0)
    home = session.T_flange2base()
    for k in range(stops):
        cal.camera_over_board()
        if not _wait(app, lambda: session.robot.status().moving, 30):
            _say(f"stop trial {k + 1}: the move did not start")
            _wait(app, lambda: not win.ctl.runner.busy, 60)
            continue
        t_end = time.monotonic() + float(rng.uniform(0.05, 0.3))  # STOP somewhere along the move
        _wait(app, lambda: time.monotonic() > t_end, 5)
        t0 = time.perf_counter()
        win.stop_btn.click()
        raw = session._raw_robot
        while raw.status().moving:
            time.sleep(0.0005)
        lat.append((time.perf_counter() - t0) * 1000)
        _wait(app, lambda: not win.ctl.runner.busy, 60)
        win.ctl.acknowledge()
        session.move(home)  # back for the next trial (the operator's job between trials)
        _say(f"stop trial {k + 1}: {lat[-1]:.1f} ms")
    out["stop_to_halt_ms"] = lat
    out["stop_to_halt_ms_max"] = max(lat) if lat else None
    out["stop_to_halt_ms_median"] = float(np.median(lat)) if lat else None
    win.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sinref_app.bench.app")
    sub = p.add_subparsers(dest="mode", required=True)
    sub.add_parser("launch")
    r = sub.add_parser("run")
    r.add_argument("--url", default="sim://bench-app?objects=ycb:010,ycb:009")
    r.add_argument("--stops", type=int, default=5)
    r.add_argument("--planner", default="pose")
    a = p.parse_args(argv)
    if a.mode == "launch":
        launch()
        return 0
    print(json.dumps(run(a.url, a.stops, a.planner)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
