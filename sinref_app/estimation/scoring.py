"""Render-free pose scoring: does the posed reference agree with the query's depth and colour?

A single reference is a *partial* view, so a pose is checked by projecting the posed reference
points into the query image (no model, no renderer needed):

- **support**: the point lands inside the query mask and its depth agrees with the measured
  depth within ``tau`` — the query sees that surface where the pose puts it;
- **violation**: a visible (camera-facing) point lies clearly *in front of* the measured surface
  (free space: the camera would have seen it), or ANY point, visible or not, lands outside the
  object's mask on a pixel where nothing occludes it (the silhouette constraint, which holds
  however little the two views overlap);
- otherwise neutral: behind the observed surface (self-occlusion or occlusion).

Only reference points whose normals face the query camera count as support.
Colour agreement is measured on supported points in a chromaticity space that is robust to
lighting changes. The combined score ``support / (support + 3 violations) x (0.3 + 0.7 colour)`` is in
[0, 1]; a right pose scores high, a flipped or shifted one low, which lets callers reject bad
estimates. The fraction of query points a pose explains is deliberately not scored: it rewards poses
that glue the reference onto whatever surface the query shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics


def chromaticity(colors: np.ndarray) -> np.ndarray:
    """(N, 3) RGB in [0, 1] -> (N, 3) [r/(r+g+b), g/(r+g+b), brightness] robust-ish to lighting."""
    c = np.asarray(colors, dtype=np.float64)
    s = c.sum(axis=1, keepdims=True) + 1e-3
    return np.concatenate([c[:, :2] / s, 0.5 * s / 3.0], axis=1)


@dataclass(frozen=True)
class PoseScore:
    score: float
    support: int
    violations: int
    expected: int
    color: float
    residual: float = 1.0  # mean |dz| of supported points / tau (0 = perfect fit)
    n_points: int = 0  # reference points scored

    def as_dict(self) -> dict:
        return {
            "score": self.score, "support": self.support, "violations": self.violations,
            "expected": self.expected, "color": self.color,
            "residual": self.residual, "n_points": self.n_points,
        }


@dataclass
class QueryImage:
    """Query data the scorer needs: metric depth (H, W), bool mask, RGB in [0, 1], intrinsics."""

    depth_m: np.ndarray
    mask: np.ndarray
    rgb01: np.ndarray
    intrinsics: CameraIntrinsics


def make_query_image(depth_m: np.ndarray, mask: np.ndarray, rgb: np.ndarray, intrinsics: CameraIntrinsics) -> QueryImage:
    return QueryImage(depth_m, np.asarray(mask) > 0, np.asarray(rgb, dtype=np.float64) / 255.0, intrinsics)


def score_pose(
    T_obj2cam: np.ndarray,
    ref_points_obj: np.ndarray,
    ref_normals_obj: np.ndarray | None,
    ref_colors: np.ndarray,
    query: QueryImage,
    tau: float,
    color_sigma: float = 0.06,
) -> PoseScore:
    """Score ``T_obj2cam`` (see module docstring). ``tau``: depth tolerance in metres."""
    R = T_obj2cam[:3, :3]
    P = ref_points_obj @ R.T + T_obj2cam[:3, 3]
    z = P[:, 2]
    front_of_cam = z > 1e-6
    facing = front_of_cam.copy()
    if ref_normals_obj is not None:
        n = ref_normals_obj @ R.T
        # a surface point is expected visible if its normal faces the camera (view ray . n < 0)
        facing &= np.einsum("ij,ij->i", n, P) < 0.1 * np.linalg.norm(P, axis=1)
    K = query.intrinsics
    zs = np.where(front_of_cam, z, 1.0)
    u = np.round(K.fx * P[:, 0] / zs + K.cx).astype(np.int64)
    v = np.round(K.fy * P[:, 1] / zs + K.cy).astype(np.int64)
    inside = front_of_cam & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    expected = int(np.count_nonzero(facing))
    uc, vc = np.clip(u, 0, K.width - 1), np.clip(v, 0, K.height - 1)
    z_obs = query.depth_m[vc, uc]
    in_mask = query.mask[vc, uc] & inside
    has_depth = (z_obs > 0) & inside
    occluded = has_depth & (z_obs < z - tau)  # something in front of the point
    agree = has_depth & (np.abs(z - z_obs) < tau)
    support_sel = facing & in_mask & agree
    # free space: the camera sees through where a visible surface point should be
    front = facing & has_depth & (z < z_obs - tau)
    # silhouette: EVERY object point, visible or not, projects inside the object's mask unless
    # something occludes it; this holds however little the two views overlap
    off_silhouette = front_of_cam & ~in_mask & ~occluded
    violations = int(np.count_nonzero(front | off_silhouette)) + int(np.count_nonzero(~front_of_cam))
    support = int(np.count_nonzero(support_sel))
    # colour agreement on supported points
    if support > 0:
        c_ref = chromaticity(ref_colors[support_sel])
        c_q = chromaticity(query.rgb01[vc[support_sel], uc[support_sel]])
        d2 = np.sum((c_ref[:, :2] - c_q[:, :2]) ** 2, axis=1) + 0.25 * (c_ref[:, 2] - c_q[:, 2]) ** 2
        color = float(np.mean(np.exp(-d2 / (2 * color_sigma**2))))
    else:
        color = 0.0
    residual = float(np.mean(np.abs(z - z_obs)[support_sel]) / tau) if support else 1.0
    # Violations weigh three times a support: a wrong pose that glues the reference's surface onto
    # a different query surface explains many points but also puts surface where the camera sees
    # free space. (Weights chosen on a tuning set rendered with another seed than the benchmark.)
    geom = support / max(support + 3 * violations, 1)
    score = float(geom * (0.3 + 0.7 * color))
    return PoseScore(score, support, violations, expected, color, residual, len(P))



def score_poses_batch(Ts: np.ndarray, ref_points_obj: np.ndarray, ref_normals_obj: np.ndarray, query: QueryImage, tau: float) -> np.ndarray:
    """Geometric part of :func:`score_pose` (support / (support + 3 violations)) for (n, 4, 4) poses at once.

    Used to rank many coarse hypotheses cheaply before the expensive refinement.
    """
    R = Ts[:, :3, :3]
    P = np.einsum("nij,mj->nmi", R, ref_points_obj) + Ts[:, None, :3, 3]  # (n, M, 3)
    z = P[..., 2]
    front_of_cam = z > 1e-6
    facing = front_of_cam & (np.einsum("nij,mj,nmi->nm", R, ref_normals_obj, P) < 0.1 * np.linalg.norm(P, axis=-1))
    K = query.intrinsics
    zs = np.where(front_of_cam, z, 1.0)
    u = np.round(K.fx * P[..., 0] / zs + K.cx).astype(np.int64)
    v = np.round(K.fy * P[..., 1] / zs + K.cy).astype(np.int64)
    inside = front_of_cam & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    uc, vc = np.clip(u, 0, K.width - 1), np.clip(v, 0, K.height - 1)
    z_obs = query.depth_m[vc, uc]
    in_mask = query.mask[vc, uc] & inside
    has_depth = (z_obs > 0) & inside
    occluded = has_depth & (z_obs < z - tau)
    support = (facing & in_mask & has_depth & (np.abs(z - z_obs) < tau)).sum(axis=1)
    violations = ((facing & has_depth & (z < z_obs - tau)) | (front_of_cam & ~in_mask & ~occluded)).sum(axis=1)
    violations = violations + (~front_of_cam).sum(axis=1)
    return support / np.maximum(support + 3 * violations, 1)
