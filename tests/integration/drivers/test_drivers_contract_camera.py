"""RGB-D camera contract: replay of a real recording, sim:// when present, a live RealSense with --hardware."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from sinref_app.drivers import registry
from sinref_app.drivers.interfaces import RGBDCamera, RGBDFrame
from sinref_app.errors import DeviceConnectionError, DeviceTimeoutError

_SIM = importlib.util.find_spec("sinref_app.drivers.sim") is not None


@pytest.fixture(params=[
    "replay",
    pytest.param("sim", marks=pytest.mark.skipif(not _SIM, reason="drivers/sim is not in this tree yet")),
    pytest.param("realsense", marks=pytest.mark.hardware),
])
def camera(request, shared_data):
    url = {"replay": f"replay://{shared_data / 'real' / 'lmo_scene2_im3'}", "sim": "sim://",
           "realsense": "realsense://"}[request.param]
    cam = registry.open_camera(url)
    cam.start()
    yield cam
    cam.stop()


def test_camera_satisfies_protocol(camera):
    assert isinstance(camera, RGBDCamera)
    assert isinstance(camera.serial, str) and camera.serial
    K = camera.intrinsics.K
    assert K[0, 0] > 0 and K[1, 1] > 0


def test_frames_are_aligned_and_consistent(camera):
    f1 = camera.get_frame(timeout_s=5.0)
    f2 = camera.get_frame(timeout_s=5.0)
    for f in (f1, f2):
        assert isinstance(f, RGBDFrame)
        h, w = camera.intrinsics.height, camera.intrinsics.width
        assert f.rgb.shape == (h, w, 3) and f.rgb.dtype == np.uint8
        assert f.depth_raw.shape == (h, w)
        assert f.intrinsics == camera.intrinsics and f.serial == camera.serial
        assert 0 < f.depth_scale_m < 0.01
        valid = f.depth_m[f.depth_m > 0]
        assert valid.size > 0.1 * h * w and 0.05 < np.median(valid) < 5.0  # metres, a table-top cell
    assert f2.timestamp >= f1.timestamp


def test_replay_end_and_missing_folder(shared_data, tmp_path):
    cam = registry.open_camera(f"replay://{shared_data / 'real' / 'lmo_scene2_im3'}?loop=0")
    cam.start()
    cam.get_frame()
    with pytest.raises(DeviceTimeoutError):
        cam.get_frame()
    with pytest.raises(DeviceConnectionError):
        registry.open_camera(f"replay://{tmp_path / 'nothing'}")
