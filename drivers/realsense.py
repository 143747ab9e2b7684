"""Intel RealSense L515 via pyrealsense2 2.54.x (optional extra ``sinref-studio[realsense]``).

Depth is aligned to colour with ``rs.align(rs.stream.color)``, so the frame's intrinsics are the
colour stream's; the depth scale (metres per unit, 0.00025 on an L515) comes from the depth
sensor. The conversion from librealsense objects to :class:`RGBDFrame` is split into pure
functions (:func:`intrinsics_from_rs`, :func:`frame_from_arrays`) tested on recorded arrays.
"""

from __future__ import annotations

import numpy as np

from sinref_app.drivers.interfaces import RGBDFrame
from sinref_app.errors import DeviceConnectionError, DeviceTimeoutError, MissingExtraError, ProtocolError
from sinref_app.geometry.camera import CameraIntrinsics


def _import_rs():
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise MissingExtraError(
            "RealSense support needs pyrealsense2 2.54.x (the last line supporting the L515):"
            " pip install sinref-studio[realsense]"
        ) from e
    return rs


def intrinsics_from_rs(intr) -> CameraIntrinsics:
    """:class:`CameraIntrinsics` from an ``rs.intrinsics`` (or any object with the same fields).

    librealsense's ``ppx``/``ppy`` use the same pixel-centre convention as OpenCV.
    """
    return CameraIntrinsics(float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy),
                            int(intr.width), int(intr.height))


def frame_from_arrays(color: np.ndarray, depth: np.ndarray, depth_scale_m: float, intrinsics: CameraIntrinsics,
                      timestamp_ms: float, serial: str, *, color_format: str = "rgb8") -> RGBDFrame:
    """Build an :class:`RGBDFrame` from an aligned colour + depth pair as librealsense returns them.

    ``color``: (H, W, 3) uint8 in ``color_format`` ("rgb8" or "bgr8"); ``depth``: (H, W) uint16 z16
    aligned to colour; ``timestamp_ms``: librealsense frame timestamp (milliseconds).
    """
    color = np.asarray(color)
    depth = np.asarray(depth)
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ProtocolError(f"colour frame must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
    if depth.dtype != np.uint16 or depth.shape != color.shape[:2]:
        raise ProtocolError(
            f"aligned depth must be (H, W) uint16 matching colour {color.shape[:2]}, got {depth.shape} {depth.dtype};"
            " was the depth aligned to colour?"
        )
    if not (0 < depth_scale_m < 0.1):
        raise ProtocolError(f"implausible depth scale {depth_scale_m} m/unit")
    intrinsics.check_image(color, "colour frame")
    if color_format == "bgr8":
        color = color[..., ::-1]
    elif color_format != "rgb8":
        raise ValueError(f"unsupported colour format {color_format!r}")
    return RGBDFrame(rgb=np.ascontiguousarray(color), depth_raw=depth.copy(), depth_scale_m=float(depth_scale_m),
                     intrinsics=intrinsics, timestamp=float(timestamp_ms) / 1000.0, serial=serial)


class RealSenseCamera:
    """An L515 (or another RealSense) streaming colour + depth aligned to colour."""

    def __init__(self, serial: str = "", *, width: int = 1280, height: int = 720, fps: int = 30,
                 depth_width: int = 1024, depth_height: int = 768) -> None:
        self._rs = rs = _import_rs()
        ctx = rs.context()
        serials = [d.get_info(rs.camera_info.serial_number) for d in ctx.devices]
        if not serials:
            raise DeviceConnectionError("no RealSense camera found; check the USB-C cable (USB 3) and power")
        if serial and serial not in serials:
            raise DeviceConnectionError(f"RealSense {serial} not found; connected: {', '.join(serials)}")
        self._serial = serial or serials[0]
        self._cfg = rs.config()
        self._cfg.enable_device(self._serial)
        self._cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        self._cfg.enable_stream(rs.stream.depth, depth_width, depth_height, rs.format.z16, fps)
        self._pipe = rs.pipeline()
        self._align = rs.align(rs.stream.color)
        self._profile = None
        self._intr: CameraIntrinsics | None = None
        self._scale = 0.0
        self.distortion: tuple[float, ...] = ()

    @property
    def serial(self) -> str:
        return self._serial

    @property
    def intrinsics(self) -> CameraIntrinsics:
        if self._intr is None:
            self.start()
        assert self._intr is not None
        return self._intr

    def start(self) -> None:
        if self._profile is not None:
            return
        rs = self._rs
        try:
            self._profile = self._pipe.start(self._cfg)
        except RuntimeError as e:
            raise DeviceConnectionError(f"cannot start RealSense {self._serial}: {e}") from e
        self._scale = float(self._profile.get_device().first_depth_sensor().get_depth_scale())
        vsp = self._profile.get_stream(rs.stream.color).as_video_stream_profile()
        intr = vsp.get_intrinsics()
        self._intr = intrinsics_from_rs(intr)
        self.distortion = tuple(float(c) for c in intr.coeffs)

    def get_frame(self, timeout_s: float = 2.0) -> RGBDFrame:
        self.start()
        try:
            frames = self._pipe.wait_for_frames(int(timeout_s * 1000))
        except RuntimeError as e:
            raise DeviceTimeoutError(f"RealSense {self._serial} delivered no frame within {timeout_s} s: {e}") from e
        aligned = self._align.process(frames)
        c, d = aligned.get_color_frame(), aligned.get_depth_frame()
        if not c or not d:
            raise DeviceTimeoutError("RealSense frame set lacks colour or depth; retry")
        return frame_from_arrays(np.asanyarray(c.get_data()), np.asanyarray(d.get_data()), self._scale,
                                 self.intrinsics, c.get_timestamp(), self._serial)

    def stop(self) -> None:
        if self._profile is not None:
            self._pipe.stop()
            self._profile = None
