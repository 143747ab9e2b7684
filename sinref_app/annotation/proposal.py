"""The proposed box from the depth: points above the board plane, the cluster nearest the board
centre, its extents along the board axes (yaw from the footprint's minimum-area rectangle).

Everything is in the ``up`` frame (see :mod:`sinref_app.annotation`), metres. The object may
overhang the board: candidates are taken up to :data:`NEAR_M` outside the board's edges, but the
chosen cluster must touch the board (with :data:`ON_BOARD_MARGIN_M`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sinref_app.annotation.box import T_UP2BOARD, Box, Rz, points_in_box
from sinref_app.calibration.boards import BoardSpec
from sinref_app.errors import InvalidDepthError, ObjectNotFoundError
from sinref_app.estimation.support_plane import ransac_plane
from sinref_app.geometry.camera import CameraIntrinsics, check_depth_valid
from sinref_app.geometry.transforms import apply_T, invert_T

#: points this high above the fitted plane belong to objects (the sim L515's depth noise is ~1-2 mm
#: on the board at 0.4 m; 6 mm keeps the board's own noise out)
MIN_HEIGHT_M = 0.006
MAX_HEIGHT_M = 0.5
#: candidates are looked for this far beyond the board's edges (objects may overhang)
NEAR_M = 0.15
#: the chosen cluster must reach within this of the board's rectangle
ON_BOARD_MARGIN_M = 0.02
#: neighbouring pixels whose depth differs more than this are not connected (object vs background)
DEPTH_EDGE_M = 0.015
#: smallest cluster, as a fraction of the image's pixels
MIN_CLUSTER_FRACTION = 3e-4
#: clusters smaller than this share of the largest one on the board are not chosen (only merged)
MIN_SHARE_OF_LARGEST = 0.25
#: percentiles of the extents (robust to flying pixels at silhouettes)
EXTENT_PERCENTILES = (0.5, 99.5)
#: points within this of the board plane are used to refine it
PLANE_BAND_M = 0.012
PLANE_MAX_POINTS = 4000


@dataclass(frozen=True)
class Plane:
    """Support plane ``n . p + d = 0`` in the up frame (``n`` unit, pointing up)."""

    n: tuple[float, float, float]
    d: float
    inliers: int

    def height(self, P: np.ndarray) -> np.ndarray:
        return np.asarray(P, float) @ np.array(self.n) + self.d

    def z_at(self, x: float, y: float) -> float:
        n = self.n
        return float(-(self.d + n[0] * x + n[1] * y) / n[2])

    def to_dict(self) -> dict:
        return {"n": list(self.n), "d": self.d, "inliers": self.inliers}


@dataclass
class FrameGeometry:
    """Per-frame arrays the proposal and the mask share: up-frame xyz per pixel and validity."""

    xyz_up: np.ndarray  # (H, W, 3) float32 metres, up frame
    valid: np.ndarray  # (H, W) bool, depth present
    height: np.ndarray  # (H, W) float32 metres above the plane (0 where invalid)
    plane: Plane


@dataclass(frozen=True)
class Proposal:
    box: Box
    plane: Plane
    cluster_pixels: int
    stats: dict


def board_rectangle_up(board: BoardSpec) -> tuple[np.ndarray, np.ndarray]:
    """(min xy, max xy) of the chessboard in the up frame (board y is flipped)."""
    w, h = board.size_m
    return np.array([0.0, -h]), np.array([w, 0.0])


def board_centre_up(board: BoardSpec) -> np.ndarray:
    w, h = board.size_m
    return np.array([w / 2, -h / 2])


def _rect_distance(xy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of (N, 2) points to an axis-aligned rectangle (0 inside)."""
    d = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
    return np.linalg.norm(d, axis=-1)


def _in_rect(P: np.ndarray, lo: np.ndarray, hi: np.ndarray, grow: float = 0.0) -> np.ndarray:
    """Points (..., >=2) whose x, y lie in the rectangle grown by ``grow`` on every side."""
    x, y = P[..., 0], P[..., 1]
    return (x >= lo[0] - grow) & (x <= hi[0] + grow) & (y >= lo[1] - grow) & (y <= hi[1] + grow)


def fit_plane(xyz_up: np.ndarray, valid: np.ndarray, board: BoardSpec, rng_seed: int = 0) -> Plane:
    """Refine the board plane (z = 0 in the up frame) from the depth
    (:func:`sinref_app.estimation.support_plane.ransac_plane`).

    Uses the points within :data:`PLANE_BAND_M` of z = 0 over the board's rectangle; falls back to
    the board pose's plane where too few are visible (board mostly hidden)."""
    lo, hi = board_rectangle_up(board)
    step = 2  # every other row and column: plenty of board points, a quarter of the work
    P = xyz_up[::step, ::step][valid[::step, ::step]]
    sel = (np.abs(P[:, 2]) < PLANE_BAND_M) & _in_rect(P, lo, hi)
    P = P[sel].astype(np.float64)
    if len(P) < 100:
        return Plane((0.0, 0.0, 1.0), 0.0, 0)
    if len(P) > PLANE_MAX_POINTS:  # a fixed stride keeps it deterministic and fast
        P = P[:: int(np.ceil(len(P) / PLANE_MAX_POINTS))]
    # the project's deterministic RANSAC (seeded, refit by SVD on its inliers): the same frame gives
    # the same plane, hence the same proposal, on every run
    n, offset, _ = ransac_plane(P, 0.003, np.random.default_rng(rng_seed), n_hypotheses=200)
    if n[2] < 0:
        n, offset = -n, -offset
    d = -offset
    if n[2] < np.cos(np.radians(10)):  # the depth disagrees with the board by >10 deg: trust the board
        return Plane((0.0, 0.0, 1.0), 0.0, 0)
    inl = np.flatnonzero(np.abs(P @ n + d) < 0.003)
    return Plane(tuple(float(v) for v in n), float(d), int(len(inl)))


def frame_geometry(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_board2cam: np.ndarray,
                   board: BoardSpec) -> FrameGeometry:
    """Back-project the depth into the up frame and fit the support plane.

    Raises
    ------
    InvalidDepthError
        depth missing / all zero / wrong shape.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise InvalidDepthError(f"depth must be a single-channel (H, W) image, got shape {d.shape}")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    check_depth_valid(d, "annotated frame's depth")
    intrinsics.check_image(d, "annotated depth")
    valid = d > 0
    T_cam2up = T_UP2BOARD @ invert_T(T_board2cam)
    # float32 back-projection straight into the up frame: millimetre-exact and half the memory traffic
    h, w = d.shape
    z = d.astype(np.float32)
    u = (np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    R = T_cam2up[:3, :3].astype(np.float32)
    t = T_cam2up[:3, 3].astype(np.float32)
    xyz_up = np.empty((h, w, 3), np.float32)
    for i in range(3):  # p_up = R (z (u, v, 1)) + t, separable in rows and columns
        xyz_up[..., i] = z * (R[i, 0] * u[None, :] + R[i, 1] * v[:, None] + R[i, 2]) + t[i]
    plane = fit_plane(xyz_up, valid, board)
    n = np.asarray(plane.n, np.float32)
    height = xyz_up[..., 0] * n[0] + xyz_up[..., 1] * n[1] + xyz_up[..., 2] * n[2] + np.float32(plane.d)
    height[~valid] = 0.0
    return FrameGeometry(xyz_up, valid, height, plane)


def _depth_edges(depth_m: np.ndarray) -> np.ndarray:
    """Pixels next to a depth jump larger than :data:`DEPTH_EDGE_M` between two VALID pixels
    (4-neighbourhood; a dropout next to a measurement is no edge)."""
    d = depth_m
    ok = d > 0
    e = np.zeros(d.shape, bool)
    dx = (np.abs(np.diff(d, axis=1)) > DEPTH_EDGE_M) & ok[:, 1:] & ok[:, :-1]
    dy = (np.abs(np.diff(d, axis=0)) > DEPTH_EDGE_M) & ok[1:, :] & ok[:-1, :]
    e[:, 1:] |= dx
    e[1:, :] |= dy
    return e


def object_candidates(geo: FrameGeometry, board: BoardSpec) -> np.ndarray:
    """(H, W) bool: valid pixels above the plane, within :data:`NEAR_M` of the board."""
    lo, hi = board_rectangle_up(board)
    near = _in_rect(geo.xyz_up, lo, hi, NEAR_M)
    return geo.valid & (geo.height > MIN_HEIGHT_M) & (geo.height < MAX_HEIGHT_M) & near


def yaw_from_footprint(xy: np.ndarray) -> float:
    """Yaw (rad, in [-pi/4, pi/4)) of the minimum-area rectangle around (N, 2) points."""
    (_, _), (_, _), ang = cv2.minAreaRect(np.asarray(xy, np.float32).reshape(-1, 1, 2))
    a = np.radians(ang)
    return float((a + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def box_from_points(P_up: np.ndarray, plane: Plane, yaw: float) -> Box:
    """Box at ``yaw`` around up-frame points: x/y extents (robust percentiles), bottom on the plane."""
    R = Rz(yaw)
    Q = P_up[:, :2] @ R[:2, :2]  # rotated into the box axes (R^T p, written for row vectors)
    lo = np.percentile(Q, EXTENT_PERCENTILES[0], axis=0)
    hi = np.percentile(Q, EXTENT_PERCENTILES[1], axis=0)
    c_xy = R[:2, :2] @ ((lo + hi) / 2)
    top = float(np.percentile(plane.height(P_up), EXTENT_PERCENTILES[1]))
    bottom = plane.z_at(c_xy[0], c_xy[1])
    size = (float(hi[0] - lo[0]), float(hi[1] - lo[1]), top)
    return Box((float(c_xy[0]), float(c_xy[1]), bottom + top / 2), size, yaw)


#: clusters (split by depth jumps or dropouts inside one object: a handle, a dark part) whose
#: footprint comes closer than this (horizontally) to the chosen one's are merged into it; one object
#: stands on the board, so what stands next to it on the board belongs to it
MERGE_GAP_M = 0.02


def _grow_cluster(P: np.ndarray, others: list[np.ndarray]) -> np.ndarray:
    """``P`` plus every cluster of ``others`` whose footprint is within :data:`MERGE_GAP_M` of its
    footprint (up-frame x, y; transitively)."""
    from scipy.spatial import cKDTree

    others = list(others)
    merged = [P]
    changed = True
    while changed and others:
        changed = False
        tree = cKDTree(np.concatenate(merged)[::2, :2])
        for i, Q in enumerate(others):
            d, _ = tree.query(Q[:: max(1, len(Q) // 500), :2], k=1, distance_upper_bound=MERGE_GAP_M)
            if np.isfinite(d).any():
                merged.append(Q)
                others.pop(i)
                changed = True
                break
    return np.concatenate(merged)


def propose_box(geo: FrameGeometry, depth_m: np.ndarray, board: BoardSpec) -> Proposal:
    """The proposed box of the cluster nearest the board centre (see the module docstring).

    Raises
    ------
    ObjectNotFoundError
        nothing above the board, or the nearest cluster does not touch the board.
    """
    cand = object_candidates(geo, board) & ~_depth_edges(np.asarray(depth_m, float))
    h, w = cand.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
    min_px = max(30, int(MIN_CLUSTER_FRACTION * h * w))
    lo, hi = board_rectangle_up(board)
    centre = board_centre_up(board)
    clusters = []
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < min_px:
            continue
        P = geo.xyz_up[labels == k].astype(np.float64)
        gap = float(_rect_distance(P[:, :2], lo, hi).min())
        dist = float(np.linalg.norm(np.median(P[:, :2], axis=0) - centre))
        clusters.append((dist, gap, k, P))
    on_board = [c for c in clusters if c[1] <= ON_BOARD_MARGIN_M]
    if not on_board:
        if clusters:
            near_miss = min(c[1] for c in clusters)
            raise ObjectNotFoundError(
                f"an object is near the board but not on it (nearest {near_miss * 1000:.0f} mm from its edge);"
                " stand the object on the board")
        raise ObjectNotFoundError("no object stands on or near the board (nothing above the board plane in the depth)")
    # the nearest to the board centre among the substantial ones: a small piece split off the
    # object (a spout above the board) must not win over its body
    big = max(len(c[3]) for c in on_board)
    best = min((c for c in on_board if len(c[3]) >= MIN_SHARE_OF_LARGEST * big), key=lambda c: c[0])
    P = _grow_cluster(best[3], [c[3] for c in clusters if c is not best])
    yaw = yaw_from_footprint(P[:, :2])
    box = box_from_points(P, geo.plane, yaw)
    return Proposal(box, geo.plane, int(len(P)), {"clusters": int(n - 1), "centre_offset_m": best[0]})


def object_mask(geo: FrameGeometry, box: Box, margin_m: float = 0.003) -> np.ndarray:
    """(H, W) bool: the object's pixels = points above the plane inside the box, holes closed.

    Pixels without depth inside the object's silhouette are filled (morphological close, then
    every hole not connected to the image border)."""
    inside = np.zeros(geo.valid.shape, bool)
    idx = np.flatnonzero(geo.valid & (geo.height > MIN_HEIGHT_M / 2))
    P = geo.xyz_up.reshape(-1, 3)[idx]
    inside.flat[idx[points_in_box(P, box, margin_m)]] = True
    m = inside.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    # fill holes: flood the background from the border of a 1-pixel padded copy
    pad = np.pad(m, 1)
    ff = pad.copy()
    cv2.floodFill(ff, np.zeros((pad.shape[0] + 2, pad.shape[1] + 2), np.uint8), (0, 0), 1)
    holes = ff[1:-1, 1:-1] == 0
    return (m > 0) | holes


def box_points_cam(box: Box, T_board2cam: np.ndarray) -> np.ndarray:
    """(8, 3) box corners in the camera frame."""
    return apply_T(box.T_obj2cam(T_board2cam), box.corners_obj())
