"""Fuzzing the command line's arguments: every case exits 0/1 with its output, or 2 with one line
on stderr (argparse usage errors: its usage line plus one error line) — never a traceback or a hang."""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
import tempfile
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fuzzlib import FUZZ, PROFILE, TALLY, time_limit

W, H = 80, 60


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    """Valid inputs (so that some cases get far into a command) and junk ones."""
    import cv2

    from sinref_app.geometry import CameraIntrinsics, make_T
    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.io.reference import ReferenceRecord, save_reference

    d = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(0)
    mask = np.zeros((H, W), np.uint8)
    mask[15:45, 20:60] = 255
    depth = np.where(mask > 0, 500 + rng.integers(0, 5, (H, W)), 0).astype(np.uint16)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    for name, img in (("rgb.png", rgb), ("depth.png", depth), ("mask.png", mask), ("depth8.png", np.full((H, W), 100, np.uint8))):
        cv2.imwrite(str(d / name), img)
    K = CameraIntrinsics(200.0, 200.0, 40.0, 30.0, W, H)
    atomic_write_json(d / "camera.json", {"cam_K": K.K.ravel().tolist(), "depth_scale": 1.0})
    atomic_write_json(d / "camera_nan.json", {"cam_K": K.K.ravel().tolist(), "depth_scale": "NaN"})
    save_reference(ReferenceRecord("box", rgb, depth / 1000.0, mask > 0, K, make_T(np.eye(3), [0, 0, 0.5]),
                                   np.array([0.1, 0.1, 0.1])), d / "ref")
    (d / "junk.bin").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00garbage")
    (d / "empty.json").write_bytes(b"")
    (d / "list.json").write_text("[1, 2, 3]")
    nonutf8 = os.fsdecode(b"\xff\xfe-name.png")
    shutil.copy(d / "rgb.png", d / nonutf8)
    (d / "dataset").mkdir()
    (d / "dataset" / "models").mkdir()
    (d / "dataset" / "models" / "models_info.json").write_text('{"1": {"diameter": NaN}}')
    return {"dir": d, "nonutf8": str(d / nonutf8)}


def _path(files, *valid):
    d = files["dir"]
    junk = [str(d / "missing.png"), str(d / "junk.bin"), str(d / "empty.json"), str(d / "list.json"), str(d),
            files["nonutf8"], os.fsdecode(b"/nonexistent/\xff.json"), "", "-", "\x00bad"]
    return st.sampled_from([str(d / v) for v in valid] + junk)


NUMBERS = st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e308", "1e999", "abc", "", "3", "0.5", "1e-300", "99999999999999999999"])


def _argv(files):
    d = files["dir"]
    estimate = st.tuples(
        st.just("estimate"), st.just("--reference"), _path(files, "ref"), st.just("--rgb"), _path(files, "rgb.png"),
        st.just("--depth"), _path(files, "depth.png", "depth8.png"), st.just("--camera"), _path(files, "camera.json", "camera_nan.json"),
        st.just("--mask"), _path(files, "mask.png"), st.just("--estimator"), st.sampled_from(["centroid", "magic", ""]),
    ).map(list)
    im_id = st.tuples(st.just("--im-id"), NUMBERS).map(list)
    handeye = st.tuples(st.just("calib"), st.just("handeye"), st.just("--pairs"), _path(files, "list.json"),
                        st.just("--setup"), st.sampled_from(["eye-in-hand", "eye-to-hand", "hand-in-eye"])).map(list)
    urls = st.builds(lambda scheme, num: f"{scheme}timeout={num}", st.sampled_from(
        ["dh-modbus-tcp://127.0.0.1:1?", "hses://127.0.0.1:1?retries=0&", "dh-modbus:///dev/nonexistent?", "nope://x?",
         "dh-modbus-tcp://127.0.0.1:1?framing=mbap&", "dh-can://?"]), NUMBERS)
    probe = st.tuples(st.just("device"), st.just("probe"), urls).map(list)
    evaluate = st.tuples(st.just("evaluate"), st.just("--dataset"), _path(files, "dataset"), st.just("--results"),
                         _path(files, "list.json"), st.just("--min-visib"), NUMBERS).map(list)
    predict = st.tuples(st.just("predict"), st.just("--dataset"), _path(files, "dataset"), st.just("--out"),
                        st.just(str(d / "out.csv")), st.just("--limit"), NUMBERS).map(list)
    synth = st.tuples(st.just("synth"), st.just("--objects"), _path(files, "junk.bin"), st.just("--out"),
                      st.just(str(d / "synth")), st.just("--scenes"), NUMBERS, st.just("--image-scale"), NUMBERS).map(list)
    base = st.one_of(estimate, st.tuples(estimate, im_id).map(lambda t: t[0] + t[1]), handeye, probe, evaluate, predict, synth)
    # sometimes an argument dropped or a stray one added
    return st.tuples(base, st.sampled_from(["keep", "keep", "drop", "extra"]), st.integers(0, 30), NUMBERS).map(
        lambda t: t[0] if t[1] == "keep" else (t[0][: t[2] % len(t[0])] + t[0][t[2] % len(t[0]) + 1:] if t[1] == "drop"
                                              else t[0] + ["--no-such-flag", t[3]]))


def _run(argv):
    """Run the CLI in this process the way a terminal would: stderr errors='backslashreplace', stdout strict."""
    from sinref_app.cli.main import main

    out, err = io.BytesIO(), io.BytesIO()
    o = io.TextIOWrapper(out, encoding="utf-8", errors="strict")
    e = io.TextIOWrapper(err, encoding="utf-8", errors="backslashreplace")
    with redirect_stdout(o), redirect_stderr(e):
        try:
            rc = main(argv)
        except SystemExit as ex:  # argparse: usage errors and --help
            rc = ex.code if isinstance(ex.code, int) else 2
        o.flush()
        e.flush()
    return rc, out.getvalue().decode(), err.getvalue().decode("utf-8", "replace")


_cli = settings(FUZZ, max_examples=FUZZ.max_examples * 2 if PROFILE.endswith("fast") else FUZZ.max_examples)


def test_cli_arguments(files):
    import logging

    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)

    @_cli
    @given(argv=_argv(files))
    def run(argv):
        TALLY["command line"]["cases"] += 1
        with time_limit():
            rc, out, err = _run(argv)
        assert rc in (0, 1, 2), (argv, rc, err)
        assert "Traceback" not in err, (argv, err)
        lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("synth:", "libpng"))]
        if rc == 2:
            TALLY["command line"]["typed_error"] += 1
            if lines and lines[0].startswith("usage:"):  # argparse: usage (may wrap) + one error line
                assert lines[-1].startswith("sinref") and "error:" in lines[-1], (argv, err)
            else:
                assert len(lines) == 1 and ": error: " in lines[0], (argv, err)
        else:
            TALLY["command line"]["accepted"] += 1
            if argv[0] == "estimate":
                json.loads(out)  # a result is complete JSON

    run()
