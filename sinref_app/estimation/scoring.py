"""Render-free pose scoring: does the posed reference agree with the query's depth and colour?

A single reference is a *partial* view, so a pose is checked by projecting the posed reference
points into the query image (no model, no renderer needed):

- **support**: the point lands inside the query mask and its depth agrees with the measured
  depth within ``tau`` — the query sees that surface where the pose puts it;
- **violation**: free-space contradiction — the point lies clearly *in front of* the measured
  surface (the camera would have seen it), or lands outside the mask on a pixel whose measured
  depth is farther away (the object would be visible there but is not);
- otherwise neutral: behind the observed surface (self-occlusion or occlusion).

Only reference points whose normals face the query camera are counted as expected-visible.
Colour agreement is measured on supported points in a chromaticity space that is robust to
lighting changes. The combined score ``support / (support + 3 violations) x (0.3 + 0.7 colour)`` is in
[0, 1]; a right pose scores high, a flipped or shifted one low, which lets callers reject bad
estimates. ``coverage`` (the fraction of query points explained) is reported but not scored: it
rewards poses that glue the reference onto whatever surface the query shows.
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
    coverage: float
    color: float
    residual: float = 1.0  # mean |dz| of supported points / tau (0 = perfect fit)
    n_points: int = 0  # reference points scored

    def as_dict(self) -> dict:
        return {
            "score": self.score, "support": self.support, "violations": self.violations,
            "expected": self.expected, "coverage": self.coverage, "color": self.color,
            "residual": self.residual, "n_points": self.n_points,
        }


@dataclass
class QueryImage:
    """Query data the scorer needs: metric depth (H, W), bool mask, RGB in [0,1], intrinsics,
    and the (downsampled) query cloud (N, 3) for coverage."""

    depth_m: np.ndarray
    mask: np.ndarray
    rgb01: np.ndarray
    intrinsics: CameraIntrinsics
    points: np.ndarray


def make_query_image(depth_m: np.ndarray, mask: np.ndarray, rgb: np.ndarray, intrinsics: CameraIntrinsics, points: np.ndarray) -> QueryImage:
    return QueryImage(depth_m, np.asarray(mask) > 0, np.asarray(rgb, dtype=np.float64) / 255.0, intrinsics, points)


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
    ok = z > 1e-6
    if ref_normals_obj is not None:
        n = ref_normals_obj @ R.T
        # a surface point is expected visible if its normal faces the camera (view ray . n < 0)
        ok &= np.einsum("ij,ij->i", n, P) < 0.1 * np.linalg.norm(P, axis=1)
    K = query.intrinsics
    u = np.round(K.fx * P[:, 0] / np.where(ok, z, 1) + K.cx).astype(np.int64)
    v = np.round(K.fy * P[:, 1] / np.where(ok, z, 1) + K.cy).astype(np.int64)
    inside = ok & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    expected = int(np.count_nonzero(ok))
    out_of_image = int(np.count_nonzero(ok & ~inside))
    ui, vi, zi = u[inside], v[inside], z[inside]
    z_obs = query.depth_m[vi, ui]
    in_mask = query.mask[vi, ui]
    has_depth = z_obs > 0
    agree = has_depth & (np.abs(zi - z_obs) < tau)
    support_sel = in_mask & agree
    front = has_depth & (zi < z_obs - tau)  # free space: camera sees through where the point should be
    outside_visible = (~in_mask) & has_depth & (z_obs > zi - tau)  # object would be visible outside its mask
    violations = int(np.count_nonzero(front | outside_visible)) + out_of_image
    support = int(np.count_nonzero(support_sel))
    # colour agreement on supported points
    if support > 0:
        idx = np.nonzero(inside)[0][support_sel]
        c_ref = chromaticity(ref_colors[idx])
        c_q = chromaticity(query.rgb01[vi[support_sel], ui[support_sel]])
        d2 = np.sum((c_ref[:, :2] - c_q[:, :2]) ** 2, axis=1) + 0.25 * (c_ref[:, 2] - c_q[:, 2]) ** 2
        color = float(np.mean(np.exp(-d2 / (2 * color_sigma**2))))
    else:
        color = 0.0
    # coverage: fraction of query points explained by the posed reference
    from scipy.spatial import cKDTree

    dqr, _ = cKDTree(P).query(query.points, k=1, distance_upper_bound=tau)
    coverage = float(np.mean(np.isfinite(dqr)))
    residual = float(np.mean(np.abs(zi - z_obs)[support_sel]) / tau) if support else 1.0
    # Violations weigh three times a support: a wrong pose that glues the reference's surface onto
    # a different query surface explains many points but also puts surface where the camera sees
    # free space. (Weights chosen on a tuning set rendered with another seed than the benchmark.)
    geom = support / max(support + 3 * violations, 1)
    score = float(geom * (0.3 + 0.7 * color))
    return PoseScore(score, support, violations, expected, coverage, color, residual, len(P))

