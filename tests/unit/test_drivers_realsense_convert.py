"""RealSense frame conversion on a recorded aligned RGB-D pair (the real LM-O frame, 640x480).

The recorded frame stands in for what ``rs.align(rs.stream.color)`` returns: bgr8 colour, z16
depth aligned to colour, colour intrinsics and a depth scale (1 mm units here; 0.25 mm on an L515).
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from sinref_app.drivers import realsense
from sinref_app.errors import IntrinsicsError, MissingExtraError, ProtocolError


@pytest.fixture
def recorded(shared_data):
    d = shared_data / "real" / "lmo_scene2_im3"
    bgr = cv2.imread(str(d / "rgb" / "000003.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(d / "depth" / "000003.png"), cv2.IMREAD_UNCHANGED)
    cam = json.loads((d / "scene_camera.json").read_text())
    K = np.asarray(next(iter(cam.values()))["cam_K"], float).reshape(3, 3)
    intr = SimpleNamespace(fx=K[0, 0], fy=K[1, 1], ppx=K[0, 2], ppy=K[1, 2], width=bgr.shape[1], height=bgr.shape[0],
                           coeffs=[0.0] * 5, model="brown_conrady")
    return bgr, depth, K, intr


def test_intrinsics_from_rs(recorded):
    _, _, K, intr = recorded
    ci = realsense.intrinsics_from_rs(intr)
    assert np.allclose(ci.K, K) and (ci.width, ci.height) == (640, 480)


def test_frame_from_aligned_arrays(recorded):
    bgr, depth, _, intr = recorded
    f = realsense.frame_from_arrays(bgr, depth, 0.001, realsense.intrinsics_from_rs(intr), 12345.5, "f0000000",
                                    color_format="bgr8")
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert np.array_equal(f.rgb, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    assert f.timestamp == pytest.approx(12.3455) and f.serial == "f0000000"
    valid = depth > 0
    assert valid.mean() > 0.5
    assert np.allclose(f.depth_m[valid], depth[valid] / 1000.0)
    assert 0.3 < np.median(f.depth_m[valid]) < 2.0  # a table-top scene in metres


def test_unaligned_depth_is_refused(recorded):
    bgr, depth, _, intr = recorded
    with pytest.raises(ProtocolError, match="aligned"):
        realsense.frame_from_arrays(bgr, depth[::2, ::2], 0.001, realsense.intrinsics_from_rs(intr), 0.0, "x")
    with pytest.raises(ProtocolError, match="uint16"):
        realsense.frame_from_arrays(bgr, depth.astype(np.float32), 0.001, realsense.intrinsics_from_rs(intr), 0.0, "x")


def test_intrinsics_for_another_resolution_are_refused(recorded):
    bgr, depth, _, intr = recorded
    big = SimpleNamespace(**{**vars(intr), "width": 1280, "height": 720, "ppx": 640.0, "ppy": 360.0})
    with pytest.raises(IntrinsicsError):
        realsense.frame_from_arrays(bgr, depth, 0.001, realsense.intrinsics_from_rs(big), 0.0, "x")


def test_missing_pyrealsense2_names_the_extra():
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(MissingExtraError, match=r"sinref-studio\[realsense\]"):
            realsense.RealSenseCamera()
    else:
        pytest.skip("pyrealsense2 is installed here; the missing-extra path cannot be exercised")


@pytest.mark.hardware
def test_live_l515_frame():
    cam = realsense.RealSenseCamera()
    try:
        f = cam.get_frame(5.0)
        assert f.rgb.shape[:2] == f.depth_raw.shape == (cam.intrinsics.height, cam.intrinsics.width)
        assert 0 < f.depth_scale_m < 0.01 and f.serial == cam.serial
    finally:
        cam.stop()
