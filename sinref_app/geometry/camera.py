"""Pinhole camera intrinsics, depth back-projection and projection.

Convention
----------
OpenCV camera frame: x right, y down, z forward (metres). Pixel ``(u, v)`` = (column, row);
the centre of pixel (u, v) is at integer coordinates (u, v), as OpenCV and BOP's depth
back-projection use. A raw depth image holds the z coordinate (not the ray length) in raw
units; ``depth_m = raw * depth_scale_m``. BOP's ``depth_scale`` is in millimetres per unit, so
``depth_scale_m = bop_depth_scale / 1000``. A raw value of 0 (or NaN) means "no measurement".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.errors import IntrinsicsError, InvalidDepthError, InvalidMaskError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels plus the image size they belong to."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals):
            raise IntrinsicsError(f"intrinsics must be finite, got fx={self.fx} fy={self.fy} cx={self.cx} cy={self.cy}")
        if self.fx <= 0 or self.fy <= 0:
            raise IntrinsicsError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise IntrinsicsError(f"image size must be positive, got {self.width}x{self.height}")
        # A principal point outside the image is the typical symptom of intrinsics for another
        # resolution (e.g. 1280x720 intrinsics on a 640x480 image).
        if not (0 <= self.cx < self.width and 0 <= self.cy < self.height):
            raise IntrinsicsError(
                f"principal point ({self.cx:.1f}, {self.cy:.1f}) lies outside the {self.width}x{self.height} image;"
                " the intrinsics are probably for another resolution"
            )

    @property
    def K(self) -> NDArray[np.float64]:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    @classmethod
    def from_K(cls, K: ArrayLike, width: int, height: int) -> "CameraIntrinsics":
        """Build from a 3x3 (or 9-element row-major) camera matrix and the image size in pixels."""
        K = np.asarray(K, dtype=np.float64)
        if K.size != 9:
            raise IntrinsicsError(f"camera matrix must have 9 elements, got {K.size}")
        K = K.reshape(3, 3)
        if abs(K[0, 1]) > 1e-6 or np.any(np.abs(K[2] - [0, 0, 1]) > 1e-6) or abs(K[1, 0]) > 1e-6:
            raise IntrinsicsError(f"camera matrix is not a pinhole matrix: {K.tolist()}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    def check_image(self, image: np.ndarray, what: str = "image") -> None:
        """Raise :class:`IntrinsicsError` unless ``image`` has this camera's size (H, W[, C])."""
        h, w = image.shape[:2]
        if (w, h) != (self.width, self.height):
            raise IntrinsicsError(
                f"{what} is {w}x{h} pixels but the intrinsics are for {self.width}x{self.height}"
            )

    def scaled(self, factor: float) -> "CameraIntrinsics":
        """Intrinsics of the image resized by ``factor`` (pixel-centre convention kept)."""
        return CameraIntrinsics(
            self.fx * factor, self.fy * factor, self.cx * factor, self.cy * factor,
            int(round(self.width * factor)), int(round(self.height * factor)),
        )

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraIntrinsics":
        try:
            return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]), int(d["height"]))
        except (KeyError, TypeError, ValueError) as e:
            raise IntrinsicsError(f"intrinsics need fx, fy, cx, cy, width, height: {e}") from e


def depth_to_metres(depth_raw: ArrayLike, depth_scale_m: float) -> NDArray[np.float64]:
    """Raw depth image (H, W) -> metres; invalid (0, NaN, negative, inf) becomes 0."""
    if not (np.isfinite(depth_scale_m) and depth_scale_m > 0):
        raise InvalidDepthError(f"depth scale must be a positive number of metres per unit, got {depth_scale_m}")
    d = np.asarray(depth_raw, dtype=np.float64)
    if d.ndim != 2:
        raise InvalidDepthError(f"depth image must be single-channel (H, W), got shape {d.shape}")
    d = d * depth_scale_m
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def check_depth_valid(depth_m: np.ndarray, what: str = "depth image") -> None:
    """Raise :class:`InvalidDepthError` if no pixel holds a usable depth."""
    if not np.any(depth_m > 0):
        raise InvalidDepthError(f"{what} has no valid pixel (all zero or NaN); check the file and the depth scale")


def backproject_depth(depth_m: ArrayLike, intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Back-project a metric depth image to an (H, W, 3) xyz image in the camera frame (metres).

    Pixels without depth map to (0, 0, 0).
    """
    d = np.asarray(depth_m, dtype=np.float64)
    intrinsics.check_image(d, "depth image")
    v, u = np.indices(d.shape, dtype=np.float64)
    x = (u - intrinsics.cx) * d / intrinsics.fx
    y = (v - intrinsics.cy) * d / intrinsics.fy
    return np.stack([x, y, d], axis=-1)


def project_points(points_cam: ArrayLike, intrinsics: CameraIntrinsics | ArrayLike) -> NDArray[np.float64]:
    """Project (N, 3) camera-frame points (metres) to (N, 2) pixel coordinates (u, v).

    Points with z <= 0 get NaN coordinates.
    """
    K = intrinsics.K if isinstance(intrinsics, CameraIntrinsics) else np.asarray(intrinsics, float).reshape(3, 3)
    P = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * P[:, 0] / z + K[0, 2]
        v = K[1, 1] * P[:, 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv


def points_seen_in_frame(points_obj: np.ndarray, T_obj2cam: np.ndarray, depth_m: np.ndarray, mask: np.ndarray,
                         intrinsics: CameraIntrinsics, tol_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which object points (N, 3; object frame, metres) a frame sees under ``T_obj2cam``: in front
    of the camera, inside the image and the (bool) ``mask``, and within ``tol_m`` of the measured
    depth (metres, 0 = none). Returns ((N,) bool, (N,) u, (N,) v), the pixel columns and rows the
    points round to (clipped into the image, so they index it safely)."""
    P = points_obj @ T_obj2cam[:3, :3].T + T_obj2cam[:3, 3]
    uv = project_points(P, intrinsics)  # NaN behind the camera
    ahead = np.isfinite(uv[:, 0])
    u = np.round(np.where(ahead, uv[:, 0], -1.0)).astype(np.int64)
    v = np.round(np.where(ahead, uv[:, 1], -1.0)).astype(np.int64)
    K = intrinsics
    inside = ahead & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    uc, vc = np.clip(u, 0, K.width - 1), np.clip(v, 0, K.height - 1)
    z_obs = depth_m[vc, uc]
    seen = inside & (np.asarray(mask)[vc, uc] > 0) & (z_obs > 0) & (np.abs(z_obs - P[:, 2]) < tol_m)
    return seen, uc, vc


@dataclass(frozen=True)
class MaskedCloud:
    """Points of one object's mask: camera-frame xyz (N, 3) metres, colours (N, 3) in [0, 1],
    and the pixel coordinates (N, 2) as (u, v) integers they came from."""

    points: NDArray[np.float64]
    colors: NDArray[np.float64]
    pixels: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.points)


def masked_point_cloud(
    depth_m: ArrayLike,
    mask: ArrayLike,
    intrinsics: CameraIntrinsics,
    rgb: ArrayLike | None = None,
    *,
    min_points: int = 1,
    erode_px: int = 0,
) -> MaskedCloud:
    """Coloured point cloud of the pixels inside ``mask`` that have valid depth.

    Parameters
    ----------
    depth_m : (H, W) metric depth (0 = invalid).
    mask : (H, W) bool or uint8 (non-zero = object).
    rgb : optional (H, W, 3) uint8 RGB image; colours are returned in [0, 1] (zeros if absent).
    min_points : raise :class:`InvalidMaskError` if fewer valid points remain.
    erode_px : erode the mask by this many pixels first; depth at object edges is unreliable
        (mixed pixels), so estimators use a slightly eroded mask when it leaves enough points.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    m = np.asarray(mask)
    intrinsics.check_image(d, "depth image")
    intrinsics.check_image(m, "mask")
    if m.ndim == 3:
        m = m[..., 0]
    m = m > 0
    if not m.any():
        raise InvalidMaskError("mask is empty (no object pixel)")
    if erode_px > 0:
        import cv2

        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        m_er = cv2.erode(m.astype(np.uint8), k) > 0
        if np.count_nonzero(m_er & (d > 0)) >= max(min_points, 0.3 * np.count_nonzero(m & (d > 0))):
            m = m_er
    valid = m & (d > 0)
    n = int(np.count_nonzero(valid))
    if n < min_points:
        raise InvalidMaskError(f"mask has only {n} pixels with valid depth (need at least {min_points})")
    v, u = np.nonzero(valid)
    z = d[v, u]
    pts = np.stack([(u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z], axis=1)
    if rgb is not None:
        img = np.asarray(rgb)
        intrinsics.check_image(img, "rgb image")
        cols = img[v, u, :3].astype(np.float64) / 255.0
    else:
        cols = np.zeros_like(pts)
    return MaskedCloud(pts, cols, np.stack([u, v], axis=1).astype(np.int64))
