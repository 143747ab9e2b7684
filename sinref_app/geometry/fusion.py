"""See around things: fuse the wrist camera's depth from several views into one scene model.

:class:`SceneFusion` back-projects posed depth frames (``T_cam2base`` = ``T_flange2base ·
T_cam2flange``) into the robot base frame and keeps their union on a voxel grid (point-cloud
fusion; Open3D 0.20's ``ScalableTSDFVolume`` extracted no surface from these frames here, so the
fusion is done directly). Each new view also **carves free space**: a fused point that the new
view sees through (its measured depth lies clearly behind the point) is dropped, so a part that
moved away between views does not linger. The fused surface:

- gives the grasp planner's collision checks what one view hides (the back of a block, a
  neighbour behind a part): :meth:`SceneFusion.points_base`;
- proposes parts no single view showed whole: :func:`fused_parts` clusters the fused surface
  above the table, and :func:`visible_fraction` says how much of a part a given view saw (a part
  hidden behind a block in the find view reads near 0 there), so the flow can look from where it
  is seen (:func:`best_view_of`).

A scene that changed (a part picked) starts a new fusion. Units: metres; frames: ``T_a2b`` maps
frame-a points into frame b; the camera frame is OpenCV's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import invert_T, look_at

#: fusion voxel (m): one point kept per voxel
VOXEL_M = 0.004
#: a fused point is carved away when a later view measures this much (m) behind it
CARVE_M = 0.02
#: depth beyond this (m) is not fused (the far floor adds nothing to a tabletop scene)
DEPTH_TRUNC_M = 1.5


def backproject(depth_m: np.ndarray, K: CameraIntrinsics, T_cam2base: np.ndarray, stride: int = 1) -> np.ndarray:
    """(N, 3) base-frame points (m) of the valid depth pixels (every ``stride``-th)."""
    d = np.asarray(depth_m, float)[::stride, ::stride]
    v, u = np.nonzero(np.isfinite(d) & (d > 0) & (d < DEPTH_TRUNC_M))
    z = d[v, u]
    u, v = u * stride, v * stride
    P = np.stack([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z], axis=1)
    T = np.asarray(T_cam2base, float)
    return P @ T[:3, :3].T + T[:3, 3]


def _project(P: np.ndarray, K: CameraIntrinsics, T_cam2base: np.ndarray):
    """Pixel (u, v), camera depth z and an in-image mask of base-frame points."""
    T = invert_T(np.asarray(T_cam2base, float))
    Pc = P @ T[:3, :3].T + T[:3, 3]
    z = Pc[:, 2]
    front = z > 1e-3
    u = np.full(len(P), -1, int)
    v = np.full(len(P), -1, int)
    u[front] = np.round(K.fx * Pc[front, 0] / z[front] + K.cx).astype(int)
    v[front] = np.round(K.fy * Pc[front, 1] / z[front] + K.cy).astype(int)
    inside = front & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    return u, v, z, inside


class SceneFusion:
    """The fused points of the views integrated so far (base frame). ``frames``: how many."""

    def __init__(self, voxel_m: float = VOXEL_M, carve_m: float = CARVE_M) -> None:
        self.voxel_m = float(voxel_m)
        self.carve_m = float(carve_m)
        self.frames = 0
        self._points = np.zeros((0, 3))

    def integrate(self, rgb: np.ndarray, depth_m: np.ndarray, K: CameraIntrinsics, T_cam2base: np.ndarray,
                  stride: int = 1) -> None:
        """Add one frame: ``rgb`` (H, W, 3) (its size is checked; colour is not fused), ``depth_m``
        (H, W) metres (0 or NaN = no reading), taken by a camera at ``T_cam2base``."""
        depth = np.asarray(depth_m, float)
        if depth.shape != np.asarray(rgb).shape[:2]:
            raise ValueError(f"depth {depth.shape} and colour {np.asarray(rgb).shape[:2]} differ in size")
        if depth.shape != (K.height, K.width):
            raise ValueError(f"depth {depth.shape} does not match the intrinsics' {K.width}x{K.height}")
        old = self._points
        if len(old):  # carve: what this view sees through is free space now
            u, v, z, inside = _project(old, K, T_cam2base)
            d = np.zeros(len(old))
            d[inside] = depth[v[inside], u[inside]]
            through = inside & np.isfinite(d) & (d > 0) & (d > z + self.carve_m)
            old = old[~through]
        new = backproject(depth, K, T_cam2base, stride)
        self._points = voxel_unique(np.concatenate([old, new]), self.voxel_m)
        self.frames += 1

    def points_base(self) -> np.ndarray:
        """(N, 3) fused points, base frame (m), one per voxel."""
        return self._points


def voxel_unique(P: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (the first one in ``P``'s order)."""
    if not len(P):
        return P
    keys = np.floor(P / voxel_m).astype(np.int64)
    _, idx = np.unique(keys, axis=0, return_index=True)
    return P[np.sort(idx)]


@dataclass
class FusedPart:
    """One cluster of the fused surface above the table: its points (base frame, m), centroid and
    axis-aligned extent (m)."""

    points_base: np.ndarray
    centroid: np.ndarray
    extent: np.ndarray


def fused_parts(points_base: np.ndarray, *, table_z: float = 0.0, above_m: float = 0.006, eps_m: float = 0.012,
                min_points: int = 30) -> list[FusedPart]:
    """Clusters (DBSCAN, ``eps_m``) of the fused points more than ``above_m`` above the table;
    the largest first. Parts that touch are one cluster; what matters here is where something
    is that no view explained."""
    import open3d as o3d

    P = np.asarray(points_base, float)
    P = P[P[:, 2] > table_z + above_m]
    if len(P) < min_points:
        return []
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    labels = np.asarray(pc.cluster_dbscan(eps=float(eps_m), min_points=8, print_progress=False))
    parts = []
    for k in range(int(labels.max()) + 1 if labels.size else 0):
        Q = P[labels == k]
        if len(Q) >= min_points:
            parts.append(FusedPart(Q, Q.mean(axis=0), Q.max(axis=0) - Q.min(axis=0)))
    parts.sort(key=lambda p: -len(p.points_base))
    return parts


def visible_fraction(points_base: np.ndarray, depth_m: np.ndarray, K: CameraIntrinsics, T_cam2base: np.ndarray,
                     tol_m: float = 0.012) -> float:
    """The fraction of ``points_base`` a view saw: points inside the image whose measured depth is
    within ``tol_m`` of theirs (a point behind what the view measured was hidden from it; one
    outside the image or behind the camera was not seen either)."""
    P = np.asarray(points_base, float)
    if not len(P):
        return 0.0
    u, v, z, inside = _project(P, K, T_cam2base)
    seen = np.zeros(len(P), bool)
    d = np.asarray(depth_m, float)[v[inside], u[inside]]
    seen[inside] = np.isfinite(d) & (d > 0) & (np.abs(d - z[inside]) <= tol_m)
    return float(seen.mean())


def best_view_of(part: FusedPart, occluders_base: np.ndarray, acceptable: Callable[[np.ndarray], bool], *,
                 distance_m: float = 0.42, elevations_deg: Sequence[float] = (60.0, 45.0, 75.0),
                 azimuths: int = 12, K: CameraIntrinsics | None = None) -> np.ndarray | None:
    """A camera pose (``T_cam2base``) looking at ``part`` from where the fused scene hides it least:
    candidates on a ring of azimuths at each elevation, ``distance_m`` from its centroid; each
    scored by the fraction of the part's points not hidden behind ``occluders_base`` (a z-buffer of
    the fused points as that camera would see them); the best ``acceptable`` one (the caller's
    reach and clearance check) or None."""
    K = K or CameraIntrinsics(300.0, 300.0, 160.0, 120.0, 320, 240)
    cands = []
    for el in elevations_deg:
        for k in range(int(azimuths)):
            az = 2.0 * np.pi * k / azimuths
            d = np.array([np.cos(np.radians(el)) * np.cos(az), np.cos(np.radians(el)) * np.sin(az), np.sin(np.radians(el))])
            T = look_at(part.centroid + distance_m * d, part.centroid, up=(0.0, 0.0, 1.0))
            depth = _zbuffer(occluders_base, K, T)
            cands.append((visible_fraction(part.points_base, depth, K, T, tol_m=0.015), -abs(el - 60.0), T))
    cands.sort(key=lambda c: (-round(c[0], 2), -c[1]))
    for frac, _, T in cands:
        if frac <= 0.05:
            break
        if acceptable(T):
            return T
    return None


def _zbuffer(points_base: np.ndarray, K: CameraIntrinsics, T_cam2base: np.ndarray) -> np.ndarray:
    """The nearest depth (m) of ``points_base`` per pixel of a camera at ``T_cam2base`` (0: none);
    each point splats 3x3 pixels so a sparse cloud still reads as a surface."""
    depth = np.full((K.height, K.width), np.inf)
    P = np.asarray(points_base, float)
    if len(P):
        T = invert_T(np.asarray(T_cam2base, float))
        Pc = P @ T[:3, :3].T + T[:3, 3]
        Pc = Pc[Pc[:, 2] > 1e-3]
        u = np.round(K.fx * Pc[:, 0] / Pc[:, 2] + K.cx).astype(int)
        v = np.round(K.fy * Pc[:, 1] / Pc[:, 2] + K.cy).astype(int)
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                uu, vv = u + du, v + dv
                ok = (uu >= 0) & (uu < K.width) & (vv >= 0) & (vv < K.height)
                np.minimum.at(depth, (vv[ok], uu[ok]), Pc[ok, 2])
    depth[~np.isfinite(depth)] = 0.0
    return depth


__all__ = ["FusedPart", "SceneFusion", "backproject", "best_view_of", "fused_parts", "visible_fraction", "voxel_unique"]
