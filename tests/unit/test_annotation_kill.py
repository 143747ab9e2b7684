"""``kill -9`` during a save leaves a complete record: the previous one, or (killed between the
two renames of the folder swap, where the new version is already complete) the new one, which
``load_reference`` puts back — never a mix (a real child process, SIGKILL).

The child saves a new version of the record and stops at a chosen point of the save (inside the
new record's file writes, or between the two renames of the folder swap), tells the parent so on
its stdout, and waits; the parent kills it with SIGKILL. No sleeps: the pipe is the synchronisation.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sinref_app.annotation.nudges import Action
from sinref_app.annotation.session import AnnotationSession
from sinref_app.annotation.store import save_annotation
from sinref_app.io.reference import load_reference

BOARD = "opencv_tutorial_5x7"
URL = "sim://annot-kill?objects=ycb:010_potted_meat_can&scale=0.5"
NAME = "010_potted_meat_can"

CHILD = textwrap.dedent("""
    import os, sys
    import numpy as np
    import sinref_app.io.atomic as atomic
    import sinref_app.annotation.store as store
    from sinref_app.annotation.session import AnnotationSession
    from sinref_app.annotation.nudges import Action
    from sinref_app.geometry.camera import CameraIntrinsics

    frame, out, where = sys.argv[1], sys.argv[2], sys.argv[3]
    z = np.load(frame)
    intr = CameraIntrinsics(*[float(v) for v in z["K"]], int(z["wh"][0]), int(z["wh"][1]))
    s = AnnotationSession.start(z["rgb"], z["depth"], intr, "opencv_tutorial_5x7", name="obj")
    for _ in range(4):
        s.apply(Action("grow", 2, 1, coarse=True))  # version B: 2 cm taller than version A

    def stop():
        sys.stdout.write("STOPPED\\n"); sys.stdout.flush()
        sys.stdin.read()  # wait here until killed

    if where == "files":
        real = atomic.atomic_write_bytes
        n = [0]
        def write(path, data):
            n[0] += 1
            r = real(path, data)
            if n[0] == 2:  # rgb.png and depth.png of the new record written, mask and json not
                stop()
            return r
        atomic.atomic_write_bytes = write
    else:
        real_rename = os.rename
        def rename(a, b):
            real_rename(a, b)
            if str(b).endswith(".bak"):  # the old folder moved aside, the new one not yet in place
                stop()
        store.os.rename = rename
    store.save_annotation(s, out)
    sys.stdout.write("SAVED\\n")
""")


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha1(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def snap():
    from sinref_app.drivers.sim import staging
    from sinref_app.drivers.sim.cell import close_cell, get_cell

    cell = get_cell(URL)
    try:
        s, _ = staging.staged_view(cell, NAME, yaw=0.2)
    finally:
        close_cell(URL)
    return s


@pytest.mark.parametrize("where", ["files", "renames"])
def test_kill_9_during_a_save_keeps_the_previous_record(snap, tmp_path, where):
    s = AnnotationSession.start(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name="obj")
    s.apply(Action("move", 0, 1))
    out = save_annotation(s, tmp_path / "ref")  # version A
    before = _digest(out)
    T_a = load_reference(out).T_obj2cam
    box_size_a = load_reference(out).box_size_m
    i = snap.intrinsics
    np.savez(tmp_path / "frame.npz", rgb=snap.rgb, depth=snap.depth_m, K=[i.fx, i.fy, i.cx, i.cy], wh=[i.width, i.height])
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path / "frame.npz"), str(out), where],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "STOPPED", (line, child.stderr.read() if child.poll() is not None else "")
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL
    if where == "files":  # killed inside the new version's writes: the previous record, untouched
        assert _digest(out) == before
        assert np.allclose(load_reference(out).T_obj2cam, T_a)
        return
    assert not out.exists()  # killed between the renames: the previous is the .bak, the new one complete
    rec = load_reference(out)  # puts the newest complete version back: B, whose writes had all finished
    assert (out / "annotation.json").is_file()
    assert _digest(out) != before
    # B is 4 coarse grow steps (5 mm each) taller than A; the proposal's own float rounding of the
    # box faces moves that by far less than 1 mm
    assert abs(float(rec.box_size_m[2]) - float(box_size_a[2]) - 0.02) < 1e-3
