"""A camera that replays recorded RGB-D frames from a BOP scene folder (``replay:///path/to/scene``).

Useful for bench demos and for running camera consumers on real recordings without a device; the
frames go through the same :func:`sinref_app.drivers.realsense.frame_from_arrays` conversion as a
live RealSense. Frames are served in image-id order and repeat from the start when exhausted
(``loop=False`` raises :class:`DeviceTimeoutError` instead, as a stalled camera would).
"""

from __future__ import annotations

import time
from pathlib import Path

from sinref_app.drivers.interfaces import RGBDFrame
from sinref_app.drivers.realsense import frame_from_arrays
from sinref_app.errors import DeviceConnectionError, DeviceTimeoutError
from sinref_app.geometry.camera import CameraIntrinsics


class ReplayCamera:
    def __init__(self, folder: str | Path, *, loop: bool = True) -> None:
        from sinref_app.errors import SinrefError
        from sinref_app.io.bop import BopScene

        self.folder = Path(folder)
        try:
            self._scene = BopScene(self.folder, scene_id=0)
            self._ids = self._scene.image_ids()
        except SinrefError as e:
            raise DeviceConnectionError(f"cannot open recording {self.folder}: {e}") from e
        if not self._ids:
            raise DeviceConnectionError(f"recording {self.folder} has no frames (scene_camera.json is empty)")
        self.loop = loop
        self._next = 0
        self._started = False
        self._serial = f"replay:{self.folder.name}"

    @property
    def serial(self) -> str:
        return self._serial

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._scene.camera(self._ids[0]).intrinsics

    def start(self) -> None:
        self._started = True

    def stop(self) -> None:
        self._started = False

    def get_frame(self, timeout_s: float = 2.0) -> RGBDFrame:
        if not self._started:
            raise DeviceConnectionError(f"camera {self._serial} is not started; call start() first")
        if self._next >= len(self._ids):
            if not self.loop:
                raise DeviceTimeoutError(f"recording {self.folder} has no more frames")
            self._next = 0
        im_id = self._ids[self._next]
        self._next += 1
        from sinref_app.io.images import read_depth_raw

        cam = self._scene.camera(im_id)
        depth = read_depth_raw(self._scene.depth_path(im_id))
        return frame_from_arrays(self._scene.load_rgb(im_id), depth, cam.depth_scale_m, cam.intrinsics,
                                 time.time() * 1000.0, self._serial)
