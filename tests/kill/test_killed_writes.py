"""Killed writes: real processes writing reference records, calibrations and results CSVs are
SIGKILLed at random moments; every file left is the previous complete version or the new one, and
the next start loads it.

Each round forks a writer process that saves versions v, v+1, ... of one artefact (announcing
"start v" and "done v" on a pipe), kills it with SIGKILL after a random delay, then checks, in
this process, what a fresh start would read: the artefact loads, and it is exactly version
``done`` or ``done + 1`` (every file of a record from the same version — no mix of two saves).
The random delay decides *when* the kill lands; no assertion depends on timing.

Rounds: ``SINREF_KILLS`` (default 6: the fast profile in the default test run); the long profile
is ``SINREF_KILLS=240``. ``SINREF_KILL_REPORT=path`` writes the counts as JSON.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

KILLS = int(os.environ.get("SINREF_KILLS", "6"))
MAX_VERSIONS_PER_WRITER = 12  # a writer that is not killed in time idles (bounded disk use)
W, H = 48, 36


def _record(v: int):
    from sinref_app.geometry import CameraIntrinsics, make_T
    from sinref_app.io.reference import ReferenceRecord

    mask = np.zeros((H, W), bool)
    mask[8:28, 10:38] = True
    rgb = np.full((H, W, 3), v % 256, np.uint8)
    depth = np.where(mask, 0.4 + 0.0001 * (v % 1000), 0.0)
    return ReferenceRecord("part", rgb, depth, mask, CameraIntrinsics(100.0, 100.0, 24.0, 18.0, W, H),
                           make_T(np.eye(3), [0.0, 0.0, 0.4]), np.array([0.05, 0.04, 0.03]), notes=f"v{v}")


def _calibration(v: int) -> dict:
    from sinref_app.calibration.store import make_record
    from sinref_app.geometry.transforms import make_T

    X = make_T(np.eye(3), [0.001 * v, 0.0, 0.1])
    return make_record("hand_eye", {"setup": "eye-in-hand", "method": "park", "T_cam2flange": X,
                                    "T_board2base": make_T(np.eye(3), [0.5, 0.0, 0.0])},
                       {"rotation_deg": {"median": 0.1}}, {"n_pairs": v}, [])


def _results(v: int):
    from sinref_app.geometry.transforms import make_T
    from sinref_app.io.results_csv import PoseResult

    return [PoseResult(1, i, 5, 0.5, make_T(np.eye(3), [0.0, 0.0, 0.5 + 0.001 * v]), float(v)) for i in range(40)]


def _save(kind: str, root, v: int) -> None:
    if kind == "reference":
        from sinref_app.io.reference import save_reference

        save_reference(_record(v), root / "part", keep_previous=(v % 2 == 0))
    elif kind == "calibration":
        from sinref_app.calibration.store import save_calibration

        save_calibration(root / "handeye.json", _calibration(v))
    else:
        from sinref_app.io.results_csv import write_results

        write_results(root / "results.csv", _results(v))


def _load_version(kind: str, root) -> int | None:
    """What the next start reads: the version number of the artefact (None: nothing saved yet).
    Raises if it does not load or mixes versions."""
    if kind == "reference":
        from sinref_app.errors import MissingFileError
        from sinref_app.io.reference import load_reference

        try:
            rec = load_reference(root / "part")
        except MissingFileError:  # no complete version anywhere: only right before the first save ends
            return None
        v = int(rec.notes[1:])
        assert np.all(rec.rgb == v % 256), "rgb.png from another version than record.json"
        m = rec.mask
        assert np.allclose(rec.depth_m[m], 0.4 + 0.0001 * (v % 1000), atol=1e-4), "depth.png from another version"
        return v
    if kind == "calibration":
        from sinref_app.calibration.store import load_calibration

        if not (root / "handeye.json").exists():
            return None
        rec = load_calibration(root / "handeye.json", kind="hand_eye")
        v = int(rec["inputs"]["n_pairs"])
        assert rec["result"]["T_cam2flange"][0, 3] == pytest.approx(0.001 * v)
        return v
    from sinref_app.io.results_csv import read_results

    if not (root / "results.csv").exists():
        return None
    rows = read_results(root / "results.csv")
    v = int(rows[0].time_s)
    assert len(rows) == 40 and all(int(r.time_s) == v for r in rows), "a results file mixing two versions"
    return v


def _writer(kind: str, root, start: int, fd: int) -> None:
    """The child: save versions start, start+1, ..., announcing each on the pipe."""
    try:
        for v in range(start, start + MAX_VERSIONS_PER_WRITER):
            os.write(fd, f"s {v}\n".encode())
            _save(kind, root, v)
            os.write(fd, f"d {v}\n".encode())
        os.write(fd, b"idle\n")
        while True:
            signal.pause()
    finally:
        os._exit(0)


def test_killed_writers_leave_a_complete_version(tmp_path):
    rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little") if os.environ.get("SINREF_KILLS") else 31)
    kinds = ("reference", "calibration", "results")
    counts = {k: {"kills": 0, "killed_mid_save": 0, "loaded_new": 0, "loaded_previous": 0} for k in kinds}
    version = {k: None for k in kinds}
    # how long one save takes here (fsyncs dominate): kills are spread over ~3 saves' time
    save_s = {}
    for k in kinds:
        warm = tmp_path / f"warm-{k}"
        warm.mkdir()
        t0 = time.perf_counter()
        for v in (1, 2):
            _save(k, warm, v)
        save_s[k] = (time.perf_counter() - t0) / 2
    for i in range(KILLS):
        kind = kinds[i % 3]
        root = tmp_path / kind
        root.mkdir(exist_ok=True)
        start = (version[kind] or 0) + 1
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # child
            os.close(r)
            _writer(kind, root, start, w)
        os.close(w)
        # the kill lands anywhere from the writer's first instructions to a few saves later
        time.sleep(float(rng.uniform(0.0, 3.0 * save_s[kind])))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        with os.fdopen(r) as f:
            log = f.read().split("\n")
        done = [int(x[2:]) for x in log if x.startswith("d ")]
        started = [int(x[2:]) for x in log if x.startswith("s ")]
        last_done = done[-1] if done else version[kind]
        counts[kind]["kills"] += 1
        if started and (not done or started[-1] > done[-1]):
            counts[kind]["killed_mid_save"] += 1
        # the next start: what is on disk loads, and it is the last completed or the interrupted version
        got = _load_version(kind, root)
        allowed = {last_done, (last_done or 0) + 1} if started else {last_done}
        assert got in allowed, f"{kind}: loaded version {got}, expected one of {allowed} (log {log[-4:]})"
        counts[kind]["loaded_new" if got != last_done else "loaded_previous"] += 1
        version[kind] = got
    report = os.environ.get("SINREF_KILL_REPORT")
    if report:
        with open(report, "w") as f:
            json.dump({"save_seconds": save_s, "counts": counts}, f, indent=1)
    assert sum(c["kills"] for c in counts.values()) == KILLS
