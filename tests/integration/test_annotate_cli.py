"""``sinref annotate`` on image files: headless save, and bad input as one line + exit 2 with the
work in progress kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sinref_app.cli.main import main
from sinref_app.io.atomic import atomic_write_image
from sinref_app.io.reference import load_reference

URL = "sim://annot-cli?objects=ycb:008_pudding_box&scale=0.5"
NAME = "008_pudding_box"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from sinref_app.drivers.sim import staging
    from sinref_app.drivers.sim.cell import close_cell, get_cell

    cell = get_cell(URL)
    try:
        snap, _ = staging.staged_view(cell, NAME, yaw=0.3)
        other = staging.snapshot(cell, staging.board_camera_pose(cell, azim_deg=165.0), noise_seed=4)
    finally:
        close_cell(URL)
    d = tmp_path_factory.mktemp("frame")
    i = snap.intrinsics
    (d / "camera.json").write_text(json.dumps({"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy, "depth_scale_m": 0.00025}))
    for tag, s in (("", snap), ("other_", other)):
        atomic_write_image(d / f"{tag}rgb.png", s.rgb)
        atomic_write_image(d / f"{tag}depth.png", np.round(s.depth_m / 0.00025).astype(np.uint16))
    atomic_write_image(d / "zero_depth.png", np.zeros(snap.depth_m.shape, np.uint16))
    atomic_write_image(d / "blank_rgb.png", np.full_like(snap.rgb, 100))
    return d


def _args(d, out, rgb="rgb.png", depth="depth.png", *extra):
    return ["annotate", "--rgb", str(d / rgb), "--depth", str(d / depth), "--camera", str(d / "camera.json"),
            "--board", "opencv_tutorial_5x7", "--out", str(out), *extra]


def test_headless_saves_the_proposal(files, tmp_path, capsys):
    out = tmp_path / "pudding"
    assert main(_args(files, out, "rgb.png", "depth.png", "--accept-proposal")) == 0
    rec = load_reference(out)
    assert rec.name == "pudding" and rec.mask.any()
    assert json.loads(capsys.readouterr().out)["presses"] == 0


@pytest.mark.parametrize("rgb,depth,match", [
    ("blank_rgb.png", "depth.png", "no ChArUco board"),
    ("rgb.png", "zero_depth.png", "depth"),
    ("rgb.png", "missing.png", "not found"),
])
def test_bad_input_is_one_line_and_exit_2(files, tmp_path, capsys, rgb, depth, match):
    assert main(_args(files, tmp_path / "x", rgb, depth, "--headless")) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err and err.startswith("sinref annotate: error:")


def test_unwritable_output_and_another_frames_autosave(files, tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(_args(files, tmp_path / "f" / "ref", "rgb.png", "depth.png", "--headless")) == 2
    assert "cannot write" in capsys.readouterr().err
    # an unfinished annotation of one frame, then the annotator started on another frame
    from sinref_app.annotation.store import open_session, read_autosave
    from sinref_app.geometry.camera import CameraIntrinsics, depth_to_metres
    from sinref_app.io.images import read_depth_raw, read_rgb

    cam = json.loads((files / "camera.json").read_text())
    rgb = read_rgb(files / "rgb.png")
    K = CameraIntrinsics(cam["fx"], cam["fy"], cam["cx"], cam["cy"], rgb.shape[1], rgb.shape[0])
    out = tmp_path / "pudding"
    s, _ = open_session(rgb, depth_to_metres(read_depth_raw(files / "depth.png"), 0.00025), K,
                        "opencv_tutorial_5x7", name="pudding", out=out)
    from sinref_app.annotation.nudges import Action

    s.apply(Action("move", 0, 1))
    assert main(_args(files, out, "other_rgb.png", "other_depth.png", "--headless")) == 2
    assert "another frame" in capsys.readouterr().err
    assert read_autosave(out)["presses"] == 1
    assert main(_args(files, out, "rgb.png", "depth.png", "--headless")) == 0  # the same frame: reopened, saved
    cap = capsys.readouterr()
    assert "reopened" in cap.err and json.loads(cap.out)["presses"] == 1  # stdout stays JSON
    assert json.loads((out / "annotation.json").read_text())["presses"] == 1
