"""Every expected failure of the command line is one line on stderr and exit code 2 (never a traceback)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sinref_app.io.atomic import atomic_write_image, atomic_write_json
from sinref_app.io.reference import save_reference
from sinref_app.geometry import CameraIntrinsics, make_T
from sinref_app.io.reference import ReferenceRecord

W, H = 160, 120


def run_cli(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "sinref_app", *map(str, args)], capture_output=True, text=True, timeout=timeout)


def assert_clean_failure(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture()
def frame(tmp_path):
    """A small valid query frame + reference on disk; tests break one piece at a time."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.zeros((H, W), np.uint16)
    mask = np.zeros((H, W), np.uint8)
    mask[30:90, 40:120] = 255
    depth[mask > 0] = 500
    K = CameraIntrinsics(200.0, 200.0, 80.0, 60.0, W, H)
    paths = {k: tmp_path / f"{k}.png" for k in ("rgb", "depth", "mask")}
    atomic_write_image(paths["rgb"], rgb)
    atomic_write_image(paths["depth"], depth)
    atomic_write_image(paths["mask"], mask)
    paths["camera"] = tmp_path / "camera.json"
    atomic_write_json(paths["camera"], {"cam_K": K.K.ravel().tolist(), "depth_scale": 1.0})
    ref = ReferenceRecord("box", rgb, depth.astype(float) / 1000, mask > 0, K, make_T(np.eye(3), [0, 0, 0.5]), np.array([0.1, 0.1, 0.1]))
    paths["reference"] = save_reference(ref, tmp_path / "ref")
    return paths


def estimate(paths, **over):
    p = {**paths, **over}
    return run_cli("estimate", "--reference", p["reference"], "--rgb", p["rgb"], "--depth", p["depth"],
                   "--camera", p["camera"], "--mask", p["mask"], *over.get("extra", ()))


def test_missing_file(frame, tmp_path):
    assert_clean_failure(estimate(frame, rgb=tmp_path / "nope.png"), "file not found", "nope.png")


def test_corrupt_image(frame, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG garbage")
    assert_clean_failure(estimate(frame, depth=bad), "cannot decode")


def test_all_zero_depth(frame, tmp_path):
    z = tmp_path / "zero.png"
    atomic_write_image(z, np.zeros((H, W), np.uint16))
    assert_clean_failure(estimate(frame, depth=z), "no valid pixel")


def test_nan_depth(frame, tmp_path):
    z = tmp_path / "nan.npy"
    np.save(z, np.full((H, W), np.nan))
    assert_clean_failure(estimate(frame, depth=z), "no valid pixel")


def test_empty_mask(frame, tmp_path):
    m = tmp_path / "empty.png"
    atomic_write_image(m, np.zeros((H, W), np.uint8))
    assert_clean_failure(estimate(frame, mask=m), "empty")


def test_too_few_points_gives_no_estimate(frame, tmp_path):
    m = tmp_path / "tiny.png"
    tiny = np.zeros((H, W), np.uint8)
    tiny[50:53, 50:53] = 255
    atomic_write_image(m, tiny)
    proc = estimate(frame, mask=m)
    assert proc.returncode == 1, proc.stderr  # a well-formed input without a pose: "no estimate", not a pose
    out = json.loads(proc.stdout)
    assert out["ok"] is False and out["T_obj2cam"] is None and "points" in out["reason"]


def test_intrinsics_that_do_not_fit(frame, tmp_path):
    cam = tmp_path / "cam720.json"
    atomic_write_json(cam, {"cam_K": [900, 0, 640, 0, 900, 360, 0, 0, 1], "depth_scale": 1.0})
    assert_clean_failure(estimate(frame, camera=cam), "outside", "160x120")


def test_unknown_estimator(frame):
    assert_clean_failure(estimate(frame, extra=("--estimator", "magic")), "unknown estimator", "magic")


def test_malformed_refs_json(tmp_path):
    from sinref_app.io.bop import ModelInfo, write_models_info

    write_models_info(tmp_path, {1: ModelInfo(1, 0.1)})
    (tmp_path / "test").mkdir()
    (tmp_path / "refs.json").write_text(json.dumps({"1": {"scene": 0}}))
    assert_clean_failure(run_cli("predict", "--dataset", tmp_path, "--out", tmp_path / "r.csv"), "refs.json", "scene_id")
    (tmp_path / "refs.json").write_text("[1, 2")
    assert_clean_failure(run_cli("predict", "--dataset", tmp_path, "--out", tmp_path / "r.csv"), "not valid JSON")


def test_missing_dataset(tmp_path):
    assert_clean_failure(run_cli("evaluate", "--dataset", tmp_path / "none", "--results", tmp_path / "r.csv"), "not found")
