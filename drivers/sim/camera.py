"""Simulated eye-in-hand RGB-D camera (``RGBDCamera`` protocol).

Each frame renders the cell from ``T_cam2world = T_flange2base @ T_CAM2FLANGE`` at the moment of
the call (so robot motion moves the view), with L515-like intrinsics and the L515 depth model.
Depth is delivered as uint16 in the L515's unit of 0.25 mm (``depth_scale_m = 0.00025``).
The noiseless render of the last frame stays available as :attr:`SimCamera.last_truth`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.drivers.interfaces import RGBDFrame
from sinref_app.drivers.sim.cell import SimCell
from sinref_app.errors import DeviceConnectionError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.sim.depth_noise import DepthNoiseModel
from sinref_app.sim.render import L515_COLOR_640x480, Light, render

DEPTH_UNIT_M = 0.00025


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of a simulated frame: noiseless depth (m), body-id segmentation, camera pose."""

    depth_m: np.ndarray
    seg: np.ndarray
    T_cam2world: np.ndarray


class SimCamera:
    """RGBDCamera protocol on a :class:`SimCell`."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        s = cell.config.image_scale
        self._intr = L515_COLOR_640x480 if s == 1.0 else L515_COLOR_640x480.scaled(s)
        self._started = False
        self._count = 0
        self._noise = DepthNoiseModel() if cell.config.depth_noise else None
        self.last_truth: FrameTruth | None = None

    @property
    def serial(self) -> str:
        return f"SIM-L515-{self.cell.config.name}"

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intr

    def start(self) -> None:
        self._started = True

    def stop(self) -> None:
        self._started = False

    def get_frame(self, timeout_s: float = 2.0) -> RGBDFrame:
        if not self._started:
            raise DeviceConnectionError(f"camera {self.serial} is not started; call start() first")
        cell = self.cell
        with cell.lock:
            T_c2w = cell.T_cam2world()
            res = render(cell.client, self._intr, T_c2w, light=Light(shadow=False))
            t = cell.sim_time
        self._count += 1
        depth = res.depth_m
        if self._noise is not None:
            rng = np.random.default_rng([cell.config.seed, 5, self._count])
            depth = self._noise.apply(depth, res.rgb, self._intr, rng)
        raw = np.clip(np.round(depth / DEPTH_UNIT_M), 0, 65535).astype(np.uint16)
        self.last_truth = FrameTruth(res.depth_m, res.seg, T_c2w)
        return RGBDFrame(res.rgb, raw, DEPTH_UNIT_M, self._intr, t, self.serial)
