"""Mouse drags on the annotation box in the image: pure hit-testing and box updates (no Qt).

Handles (what a press picks, nearest within ``radius_px`` of its projection):

* a side face (object x or y, either sign): dragging moves that face along its normal, the
  opposite face stays (size and centre change, by the drag's component along the normal);
* the top handle, a point :data:`TOP_OFFSET_M` above the top face's centre (above it, so that a
  press in the middle of the box moves the box): dragging moves the top up or down (the bottom
  stays on the board);
* the rotation handle, a point beyond the object's +x face: dragging turns the box about the up
  axis through its centre (yaw);
* anywhere else inside the box's outline: the box moves on the board (centre x, y).

Geometry: a pixel is turned into a ray from the camera (OpenCV pinhole, pixel centres at integer
coordinates, no distortion), in the board's ``up`` frame (:mod:`sinref_app.annotation.box`: z up
from the board, metres). Horizontal drags are the rays' intersections with the horizontal plane
through the handle; the top face's are with the vertical plane through it that faces the camera.
A ray parallel to its plane leaves the box as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sinref_app.annotation.box import T_UP2BOARD, Box, Rz, wrap_angle
from sinref_app.geometry.transforms import apply_T, invert_T

#: a press within this many pixels of a handle's projection picks it
HANDLE_RADIUS_PX = 12.0
#: the rotation handle sits this far (m) beyond the +x face, the top handle this far above the top
ROTATE_OFFSET_M = 0.03
TOP_OFFSET_M = 0.025
#: no side shrinks below this (m)
MIN_SIZE_M = 0.004


@dataclass(frozen=True)
class Handle:
    """``kind``: "centre", "face" or "rotate"; a face's object ``axis`` (0 x, 1 y, 2 top) and ``sign``."""

    kind: str
    axis: int = -1
    sign: int = 0


def _T_up2cam(T_board2cam: np.ndarray) -> np.ndarray:
    return np.asarray(T_board2cam, float) @ T_UP2BOARD


def handle_points_up(box: Box) -> list[tuple[Handle, np.ndarray]]:
    """Every handle with its point in the up frame (m)."""
    R = Rz(box.yaw_rad)
    c, h = box.centre, box.size / 2
    out = []
    for axis in (0, 1):
        for sign in (1, -1):
            off = np.zeros(3)
            off[axis] = sign * h[axis]
            out.append((Handle("face", axis, sign), c + R @ off))
    out.append((Handle("face", 2, 1), c + np.array([0.0, 0.0, h[2] + TOP_OFFSET_M])))
    out.append((Handle("rotate"), c + R @ np.array([h[0] + ROTATE_OFFSET_M, 0.0, h[2]])))
    return out


def project_up(points_up: np.ndarray, T_board2cam: np.ndarray, intrinsics) -> np.ndarray:
    """(N, 2) pixels of up-frame points (NaN behind the camera)."""
    P = apply_T(_T_up2cam(T_board2cam), np.atleast_2d(np.asarray(points_up, float)))
    z = P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * P[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * P[:, 1] / z + intrinsics.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 1e-9] = np.nan
    return uv


def pick_handle(box: Box, T_board2cam: np.ndarray, intrinsics, uv, radius_px: float = HANDLE_RADIUS_PX) -> Handle | None:
    """The handle a press at pixel ``uv`` picks (see the module docstring); None outside the box.
    The box's centre and its top face's centre compete as "centre" points: on a thin box the side
    faces' handles are close to the middle, and a press there means "move"."""
    top = box.centre + np.array([0.0, 0.0, box.size[2] / 2])
    hs = handle_points_up(box) + [(Handle("centre"), box.centre), (Handle("centre"), top)]
    uvs = project_up(np.array([p for _, p in hs]), T_board2cam, intrinsics)
    d = np.linalg.norm(uvs - np.asarray(uv, float)[None], axis=1)
    d[~np.isfinite(d)] = np.inf
    k = int(np.argmin(d))
    if d[k] <= radius_px:
        return hs[k][0]
    corners = apply_T(box.T_obj2up(), box.corners_obj())
    poly = project_up(corners, T_board2cam, intrinsics)
    if not np.all(np.isfinite(poly)):
        return None
    import cv2

    hull = cv2.convexHull(poly.astype(np.float32))
    return Handle("centre") if cv2.pointPolygonTest(hull, (float(uv[0]), float(uv[1])), False) >= 0 else None


def pixel_ray_up(T_board2cam: np.ndarray, intrinsics, uv) -> tuple[np.ndarray, np.ndarray]:
    """(origin, unit direction) in the up frame of the camera ray through pixel ``uv``."""
    T_cam2up = invert_T(_T_up2cam(T_board2cam))
    d_cam = np.array([(uv[0] - intrinsics.cx) / intrinsics.fx, (uv[1] - intrinsics.cy) / intrinsics.fy, 1.0])
    d = T_cam2up[:3, :3] @ d_cam
    return T_cam2up[:3, 3].copy(), d / np.linalg.norm(d)


def _hit_plane(o, d, p0, n) -> np.ndarray | None:
    den = float(np.dot(d, n))
    if abs(den) < 1e-9:
        return None
    t = float(np.dot(np.asarray(p0) - o, n)) / den
    return None if t <= 0 else o + t * d


def drag_box(box: Box, T_board2cam: np.ndarray, intrinsics, handle: Handle, uv0, uv1) -> Box:
    """The box after dragging ``handle`` from pixel ``uv0`` to ``uv1`` (see the module docstring)."""
    o0, d0 = pixel_ray_up(T_board2cam, intrinsics, uv0)
    o1, d1 = pixel_ray_up(T_board2cam, intrinsics, uv1)
    R = Rz(box.yaw_rad)
    up = np.array([0.0, 0.0, 1.0])
    if handle.kind == "face" and handle.axis == 2:
        p = box.centre + np.array([0.0, 0.0, box.size[2] / 2 + TOP_OFFSET_M])
        n = o0 - p
        n[2] = 0.0  # vertical plane through the top face's centre, facing the camera
        if np.linalg.norm(n) < 1e-9:
            return box
        n /= np.linalg.norm(n)
        a, b = _hit_plane(o0, d0, p, n), _hit_plane(o1, d1, p, n)
        if a is None or b is None:
            return box
        new_h = max(MIN_SIZE_M, box.size[2] + float(b[2] - a[2]))
        size = box.size.copy()
        centre = box.centre.copy()
        centre[2] += (new_h - size[2]) / 2  # the bottom stays on the board
        size[2] = new_h
        return replace(box, centre_m=tuple(centre), size_m=tuple(size))
    z = box.centre[2] if handle.kind != "rotate" else box.centre[2] + box.size[2] / 2
    p = np.array([0.0, 0.0, z])
    a, b = _hit_plane(o0, d0, p, up), _hit_plane(o1, d1, p, up)
    if a is None or b is None:
        return box
    delta = b - a
    delta[2] = 0.0
    if handle.kind == "centre":
        return replace(box, centre_m=tuple(box.centre + delta))
    if handle.kind == "rotate":
        c = box.centre
        ang = np.arctan2(b[1] - c[1], b[0] - c[0]) - np.arctan2(a[1] - c[1], a[0] - c[0])
        return replace(box, yaw_rad=wrap_angle(box.yaw_rad + float(ang)))
    n = R @ np.eye(3)[handle.axis] * handle.sign  # outward face normal (up frame)
    s = float(np.dot(delta, n))
    size = box.size.copy()
    new = max(MIN_SIZE_M, size[handle.axis] + s)
    centre = box.centre + n * (new - size[handle.axis]) / 2  # the opposite face stays
    size[handle.axis] = new
    return replace(box, centre_m=tuple(centre), size_m=tuple(size))


HANDLE_COLOURS = {"face": (0, 200, 255), "rotate": (255, 0, 200)}


def draw_handles(img: np.ndarray, box: Box, T_board2cam: np.ndarray, intrinsics) -> np.ndarray:
    """``img`` (RGB, drawn in place and returned) with a dot at every handle (faces cyan, rotation
    magenta, a line from the top's centre to the rotation handle)."""
    import cv2

    hs = handle_points_up(box)
    uvs = project_up(np.array([p for _, p in hs]), T_board2cam, intrinsics)
    r = max(3, int(round(img.shape[1] / 160)))
    for (h, _p), uv in zip(hs, uvs):
        if np.all(np.isfinite(uv)):
            cv2.circle(img, (int(round(uv[0])), int(round(uv[1]))), r, HANDLE_COLOURS[h.kind], -1, cv2.LINE_AA)
            cv2.circle(img, (int(round(uv[0])), int(round(uv[1]))), r, (20, 20, 20), 1, cv2.LINE_AA)
    return img


__all__ = ["draw_handles", "HANDLE_RADIUS_PX", "Handle", "drag_box", "handle_points_up", "pick_handle", "pixel_ray_up", "project_up"]
