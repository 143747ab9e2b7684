"""Plausibility gates: depth that cannot be metric is refused (exit 2), implausible poses are "no estimate"."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from sinref_app.errors import InvalidDepthError
from sinref_app.estimation.interface import PoseEstimate
from sinref_app.estimation.plausibility import check_metric_depth, gate_estimate, gate_estimator
from sinref_app.app.estimators import CLASSICAL, make_estimator
from sinref_app.geometry import CameraIntrinsics, make_T
from sinref_app.io.atomic import atomic_write_image, atomic_write_json
from sinref_app.io.images import read_depth_raw
from sinref_app.io.reference import ReferenceRecord, save_reference

W, H = 160, 120
K = CameraIntrinsics(200.0, 200.0, 80.0, 60.0, W, H)


def _reference(depth_m, mask):
    rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    return ReferenceRecord("box", rgb, depth_m, mask, K, make_T(np.eye(3), [0, 0, 0.5]), np.array([0.1, 0.1, 0.1]))


@pytest.fixture()
def frame(tmp_path):
    mask = np.zeros((H, W), np.uint8)
    mask[30:90, 40:120] = 255
    depth = np.zeros((H, W), np.uint16)
    depth[mask > 0] = 500 + np.random.default_rng(1).integers(0, 5, int((mask > 0).sum()))
    paths = {k: tmp_path / f"{k}.png" for k in ("rgb", "depth", "mask")}
    ref = _reference(depth.astype(float) / 1000, mask > 0)
    atomic_write_image(paths["rgb"], ref.rgb)
    atomic_write_image(paths["depth"], depth)
    atomic_write_image(paths["mask"], mask)
    paths["camera"] = tmp_path / "camera.json"
    atomic_write_json(paths["camera"], {"cam_K": K.K.ravel().tolist(), "depth_scale": 1.0})
    paths["reference"] = save_reference(ref, tmp_path / "ref")
    return paths


def _estimate(p, **over):
    p = {**p, **over}
    return subprocess.run([sys.executable, "-m", "sinref_app", "estimate", "--reference", str(p["reference"]),
                           "--rgb", str(p["rgb"]), "--depth", str(p["depth"]), "--camera", str(p["camera"]),
                           "--mask", str(p["mask"]), "--estimator", "centroid"], capture_output=True, text=True, timeout=180)


def _refused(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_an_8_bit_depth_visualisation_is_refused(frame, tmp_path):
    """The issue's case: a depth visualisation saved as 8-bit PNG, every pixel 100."""
    cv2.imwrite(str(tmp_path / "vis.png"), np.full((H, W), 100, np.uint8))
    _refused(_estimate(frame, depth=tmp_path / "vis.png"), "8-bit", "16-bit PNG")


def test_one_value_everywhere_is_refused(frame, tmp_path):
    cv2.imwrite(str(tmp_path / "flat.png"), np.full((H, W), 100, np.uint16))
    _refused(_estimate(frame, depth=tmp_path / "flat.png"), "one value", "at all 19200 valid pixels")


def test_a_depth_scale_no_sensor_gives_is_refused(frame, tmp_path):
    cam = tmp_path / "cam_m.json"  # depth_scale is mm per unit: 1000 turns 500 units into 500 m
    atomic_write_json(cam, {"cam_K": K.K.ravel().tolist(), "depth_scale": 1000.0})
    _refused(_estimate(frame, camera=cam), "median depth of 50", "depth scale is likely wrong")


def test_a_plausible_frame_still_gets_its_estimate(frame):
    proc = _estimate(frame)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["ok"] and out["T_obj2cam"][2][3] > 0.4


def test_read_depth_raw_refuses_8_bit_and_non_numeric(tmp_path):
    cv2.imwrite(str(tmp_path / "d8.png"), np.full((4, 4), 7, np.uint8))
    with pytest.raises(InvalidDepthError, match="8-bit"):
        read_depth_raw(tmp_path / "d8.png")
    np.save(tmp_path / "b.npy", np.ones((4, 4), bool))
    with pytest.raises(InvalidDepthError):
        read_depth_raw(tmp_path / "b.npy")
    np.save(tmp_path / "f.npy", np.full((4, 4), 0.5, np.float32))
    assert read_depth_raw(tmp_path / "f.npy").dtype == np.float32  # float metres stay welcome


def test_check_metric_depth_accepts_real_sensor_depth(shared_data):
    raw = read_depth_raw(shared_data / "real" / "lmo_scene2_im3" / "depth" / "000003.png")
    check_metric_depth(raw / 1000.0)  # LM-O: uint16 millimetres, depth_scale 1.0
    with pytest.raises(InvalidDepthError, match="median depth"):
        check_metric_depth(raw.astype(np.float64))  # the same millimetres taken as metres


# --- the pose gates -----------------------------------------------------------------------------------


def _query():
    d = np.zeros((H, W))
    m = np.zeros((H, W), bool)
    m[40:80, 60:100] = True
    d[m] = 0.6 + 0.001 * np.arange(int(m.sum())) / m.sum()  # 0.600-0.601 m
    return d, m


def _gated(t, score=0.5, R=np.eye(3)):
    d, m = _query()
    return gate_estimate(PoseEstimate(make_T(R, t), score, {"total": 1.0}), _reference(d, m), d, m)


def test_a_pose_behind_the_camera_is_no_estimate():
    est = _gated([0, 0, -0.006], score=0.0)  # the case: 6 mm behind the camera, score 0
    assert not est.ok and "behind the camera" in est.reason and est.timings == {"total": 1.0}
    assert est.details["rejected"]["score"] == 0.0


def test_a_pose_away_from_the_query_points_is_no_estimate():
    # the box is 0.1 m a side (half-diagonal 0.087 m) + 0.05 m slack around 0.600-0.601 m
    assert _gated([0, 0, 0.60]).ok and _gated([0, 0, 0.73]).ok
    far = _gated([0, 0, 0.75])
    assert not far.ok and "outside the depth range" in far.reason
    assert not _gated([0, 0, 0.45]).ok


def test_a_zero_score_or_a_broken_pose_is_no_estimate():
    assert "scores 0" in _gated([0, 0, 0.6], score=0.0).reason
    assert "not a finite" in _gated([np.nan, 0, 0.6]).reason
    assert "not a rotation" in _gated([0, 0, 0.6], R=2 * np.eye(3)).reason


def test_no_estimate_passes_through_untouched():
    d, m = _query()
    none = PoseEstimate.none("too few points")
    assert gate_estimate(none, _reference(d, m), d, m) is none


@pytest.mark.parametrize("name", CLASSICAL)
def test_every_estimator_from_the_registry_is_gated(name):
    est = make_estimator(name)
    assert est.plausibility_gated and gate_estimator(est) is est  # applied once, class and name kept
    assert type(est).__name__ != "function" and est.name == name


def test_the_score_gate_is_opt_in():
    d, m = _query()
    zero = PoseEstimate(make_T(np.eye(3), [0, 0, 0.6]), 0.0)

    class Zero:
        name = "zero"

        def estimate(self, *args):
            return zero

    rgb = np.zeros((H, W, 3), np.uint8)
    assert gate_estimator(Zero()).estimate(_reference(d, m), rgb, d, K, m) is zero
    assert "scores 0" in gate_estimator(Zero(), score_gate=True).estimate(_reference(d, m), rgb, d, K, m).reason


def test_the_gate_runs_before_and_after_the_estimator():
    calls = []

    class Behind:
        name = "behind"

        def estimate(self, reference, rgb, depth_m, intrinsics, mask):
            calls.append(1)
            return PoseEstimate(make_T(np.eye(3), [0, 0, -0.006]), 0.0)

    est = gate_estimator(Behind(), score_gate=True)
    d, m = _query()
    rgb = np.zeros((H, W, 3), np.uint8)
    out = est.estimate(_reference(d, m), rgb, d, K, m)
    assert not out.ok and "behind the camera" in out.reason and calls == [1]
    with pytest.raises(InvalidDepthError, match="one value"):
        est.estimate(_reference(d, m), rgb, np.full((H, W), 0.1), K, m)
    assert calls == [1]  # refused before the estimator ran


def test_an_unscored_baseline_keeps_its_poses_but_not_impossible_ones():
    d, m = _query()
    ref = _reference(d, m)
    unscored = PoseEstimate(make_T(np.eye(3), [0, 0, 0.6]), 0.0)
    assert gate_estimate(unscored, ref, d, m, score_gate=False) is unscored
    assert not gate_estimate(PoseEstimate(make_T(np.eye(3), [0, 0, -0.1]), 0.0), ref, d, m, score_gate=False).ok
