"""The supporting plane (table) around an object, and pose hypotheses that keep the resting face.

In a robot cell objects usually rest on a table. If the reference shows the object resting on a
plane and the query shows it resting on a plane too, the object's "up" direction is known in both
views; only the rotation about the plane normal (yaw) and the position on the plane remain. These
hypotheses matter most when the query sees the object from a side the reference never saw, where
feature matching has nothing to match. Non-planar placements (tilted, stacked) simply produce
poor-scoring plane hypotheses and the others win.

An object turned onto another face than the reference's (on its side, upside down) is covered by
:func:`box_resting_hypotheses`: the annotated box resting on each of its six faces; a box that does
not rest on the table in view (stacked, leaning, no table) by :func:`box_face_hypotheses`: the box
behind the face the query sees most of (:func:`fit_visible_face`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import make_T, rotvec_to_R, rotvecs_to_R


@dataclass(frozen=True)
class Plane:
    """Plane ``n . p = offset`` in the camera frame; ``n`` a unit normal pointing to the side the
    object is on (for a table seen from above: towards the camera; for a box's seen face taken as
    what the box rests on, :func:`box_face_hypotheses`: away from it)."""

    normal: np.ndarray
    offset: float
    inlier_fraction: float

    def height(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of points above the plane (towards the camera side), metres."""
        return np.asarray(p) @ self.normal - self.offset


def fit_support_plane(depth_m: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics, object_size: float) -> Plane | None:
    """RANSAC plane through the depth in a ring around ``mask`` (the surface the object rests on).

    Returns None if the ring has too little depth or no plane explains most of it.
    """
    import cv2

    m = (np.asarray(mask) > 0).astype(np.uint8)
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return None
    size_px = max(xs.max() - xs.min(), ys.max() - ys.min(), 8)
    outer = cv2.dilate(m, np.ones((3, 3), np.uint8), iterations=int(max(6, 0.35 * size_px)))
    inner = cv2.dilate(m, np.ones((3, 3), np.uint8), iterations=3)
    ring = (outer > 0) & (inner == 0) & (depth_m > 0)
    v, u = np.nonzero(ring)
    if len(u) < 100:
        return None
    if len(u) > 4000:  # keep it fast
        sel = np.linspace(0, len(u) - 1, 4000).astype(int)
        u, v = u[sel], v[sel]
    z = depth_m[v, u]
    P = np.stack([(u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z], axis=1)
    n, offset, frac = ransac_plane(P, max(0.02 * object_size, 0.002), np.random.default_rng(0))
    if frac < 0.5:
        return None
    return _plane_towards_camera(n, offset, frac)  # the camera at the origin is "above" the table


def fit_visible_face(points_cam: np.ndarray, object_size: float, min_fraction: float = 0.25) -> Plane | None:
    """The dominant plane among the object's own query points (camera frame, metres): for a box,
    the face the camera sees most of. Normal towards the camera; None if fewer than 30 points or
    no plane holds ``min_fraction`` of them (inlier distance 0.02 ``object_size``, at least 2 mm).

    This is what places a box that does not rest on the table the query shows (stacked, leaning,
    or no table around it): its seen face fixes one box axis and, with the box, its depth.
    """
    P = np.asarray(points_cam, dtype=np.float64)
    if len(P) < 30:
        return None
    n, offset, frac = ransac_plane(P, max(0.02 * object_size, 0.002), np.random.default_rng(0))
    if frac < min_fraction:
        return None
    return _plane_towards_camera(n, offset, frac)


def _plane_towards_camera(n: np.ndarray, offset: float, inlier_fraction: float) -> Plane:
    """The plane ``n . p = offset`` (camera frame) with its normal turned towards the camera at the origin."""
    if offset > 0:
        n, offset = -n, -offset
    return Plane(n, float(offset), float(inlier_fraction))


def ransac_plane(P: np.ndarray, dist: float, rng: np.random.Generator, n_hypotheses: int = 300) -> tuple[np.ndarray, float, float]:
    """Deterministic plane RANSAC: (unit normal, offset with n.p = offset, inlier fraction), refit by SVD."""
    idx = rng.integers(0, len(P), size=(n_hypotheses, 3))
    A, B, C = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    N = np.cross(B - A, C - A)
    norm = np.linalg.norm(N, axis=1)
    ok = norm > 1e-12
    if not np.any(ok):  # every sample collinear (a line of points): no plane to speak of
        return np.array([0.0, 0.0, 1.0]), 0.0, 0.0
    N = N[ok] / norm[ok, None]
    off = np.einsum("ij,ij->i", N, A[ok])
    counts = (np.abs(P @ N.T - off) < dist).sum(axis=0)
    best = int(np.argmax(counts))
    inl = np.abs(P @ N[best] - off[best]) < dist
    c = P[inl].mean(axis=0)
    n = np.linalg.svd(P[inl] - c, full_matrices=False)[2][-1]
    return n, float(n @ c), float(inl.mean())


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return rotvec_to_R(perp / np.linalg.norm(perp) * np.pi)
    return rotvec_to_R(axis / s * np.arctan2(s, c))


def resting_pose_hypotheses(
    up_obj: np.ndarray,
    origin_height: float,
    ref_centroid_obj: np.ndarray,
    query_plane: Plane,
    query_centroid: np.ndarray,
    n_yaw: int = 12,
) -> list[np.ndarray]:
    """``T_obj2cam`` hypotheses that rest the object on the query plane with the reference's face down.

    ``up_obj``: the reference plane normal in the object frame; ``origin_height``: height of the
    object origin above the reference plane (metres). The object's centroid is placed over the
    query centroid and its origin at ``origin_height`` above the query plane; yaw is sampled.
    """
    n_q = query_plane.normal
    R_align = rotation_between(up_obj, n_q)
    out = []
    for k in range(n_yaw):
        R = rotvec_to_R(n_q * (2 * np.pi * k / n_yaw)) @ R_align
        t = query_centroid - R @ ref_centroid_obj
        t = t + (origin_height - query_plane.height(t)) * n_q  # origin at its reference height
        out.append(make_T(R, t))
    return out


def box_face_hypotheses(
    box_center: np.ndarray,
    box_half: np.ndarray,
    face: Plane,
    query_points: np.ndarray,
    n_yaw: int = 24,
) -> list[np.ndarray]:
    """``T_obj2cam`` hypotheses that put each of the annotated box's six faces onto the query's
    seen ``face`` (:func:`fit_visible_face`), yaw sampled, the box behind it (away from the camera).

    The same construction as :func:`box_resting_hypotheses` with the face as the "table" seen from
    below: the box rests on a plane whose normal points away from the camera.
    """
    return box_resting_hypotheses(box_center, box_half, seen_face_support(face), query_points, n_yaw)


def seen_face_support(face: Plane) -> Plane:
    """The seen ``face`` (normal towards the camera) as the plane a box rests on from behind it:
    the same plane, normal away from the camera."""
    return Plane(-np.asarray(face.normal, dtype=np.float64), -face.offset, face.inlier_fraction)


def box_resting_hypotheses(
    box_center: np.ndarray,
    box_half: np.ndarray,
    query_plane: Plane,
    query_points: np.ndarray,
    n_yaw: int = 24,
    edge_percentile: float = 3.0,
) -> list[np.ndarray]:
    """``T_obj2cam`` hypotheses that rest the annotated box on the query plane on each of its six
    faces, yaw sampled, placed so that the box fits the query points; face by face, in the order
    of :func:`box_face_down`.

    ``box_center`` / ``box_half``: the annotated box in the object frame (metres); ``query_points``
    (N, 3): the object's points in the query camera frame (metres). The reference's own resting
    face (:func:`resting_pose_hypotheses`) misses an object turned onto its side or upside down,
    the views where the query shows what the reference never saw; a box that lies on the table has
    one face down, its height above the plane follows from the box, and its position on the plane
    from the query points: along each in-plane box axis the face turned towards the camera is the
    visible one, so the box's near face is put at the points' near edge (a robust percentile).
    (An occluder that cuts that edge off shifts the box; also trying the far edge there did not
    pay on the tuning sets: 70.8 / 73.1 -> 70.3 / 73.6 % ADD(-S)-0.1d at +2 % time.)
    """
    n = query_plane.normal
    c = np.asarray(box_center, dtype=np.float64)
    h = np.asarray(box_half, dtype=np.float64)
    Q = np.asarray(query_points, dtype=np.float64)
    yaws = list(rotvecs_to_R(np.array([n * (2 * np.pi * k / n_yaw) for k in range(n_yaw)])))  # one batched call
    Rs, heights, others = [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            down = np.zeros(3)
            down[axis] = sign  # object-frame direction that points into the table
            R_align = rotation_between(-down, n)
            Rs += [Y @ R_align for Y in yaws]
            heights += [sign * c[axis] + h[axis]] * n_yaw  # the lowest box face on the plane
            others += [[j for j in range(3) if j != axis]] * n_yaw
    Rs, others = np.stack(Rs), np.array(others)  # (m, 3, 3), (m, 2)
    B = np.take_along_axis(Rs, others[:, None, :], axis=2)  # (m, 3, 2) in-plane box axes, camera frame
    S = Q @ B  # (m, N, 2) point coordinates along them (batched matmul: einsum has no BLAS path here)
    lo, med, hi = np.percentile(S, [edge_percentile, 50.0, 100.0 - edge_percentile], axis=1)
    c_o, h_o = c[others], h[others]  # (m, 2)
    # camera (coordinate 0) on the + side of the points: the +b face is the visible one
    along = np.where(med < 0, hi - c_o - h_o, lo - c_o + h_o)
    t = (np.array(heights) + query_plane.offset)[:, None] * n + np.einsum("mij,mj->mi", B, along)
    out = np.tile(np.eye(4), (len(Rs), 1, 1))
    out[:, :3, :3], out[:, :3, 3] = Rs, t
    return list(out)


def box_face_down(T_obj2cam: np.ndarray, plane: Plane) -> int | np.ndarray:
    """Which face of the box posed by ``T_obj2cam`` (4x4, or (n, 4, 4) for an array of answers)
    rests on ``plane``: 2 x axis + (1 if the face is the axis' negative end), the numbering
    :func:`box_resting_hypotheses` goes through in order."""
    R = np.asarray(T_obj2cam, dtype=np.float64)[..., :3, :3]
    down_obj = -np.einsum("...ji,j->...i", R, plane.normal)  # R^T n, the table's "down" in the object frame
    axis = np.argmax(np.abs(down_obj), axis=-1)
    negative = np.take_along_axis(down_obj, axis[..., None], axis=-1)[..., 0] < 0
    face = 2 * axis + negative.astype(int)
    return int(face) if face.ndim == 0 else face
