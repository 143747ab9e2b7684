"""Render-free pose scoring: does the posed reference agree with the query's depth and colour?

A single reference is a *partial* view, so a pose is checked by projecting the posed reference
points into the query image (no model, no renderer needed):

- **support**: the point lands inside the query mask and its depth agrees with the measured
  depth within ``tau`` — the query sees that surface where the pose puts it;
- **violation**: a visible (camera-facing) point lies clearly *in front of* the measured surface
  (free space: the camera would have seen it), or ANY point, visible or not, lands outside the
  object's mask (grown by a small margin) on a pixel where nothing occludes it (the silhouette
  constraint, which holds however little the two views overlap); a point projecting outside the
  image is unknown, not a violation (objects cut by the image border);
- otherwise neutral: behind the observed surface (self-occlusion or occlusion).

Only reference points whose normals face the query camera count as support.

With a :class:`ReferenceHull` the check also runs the other way: every query point, mapped into the
object frame by the pose, must lie inside the annotated box and where the *reference* camera did
not see free space (behind or on its observed surface, inside its silhouette). This half keeps
working when the query shows sides the reference never saw, where support vanishes.

Colour agreement is measured on supported points in a chromaticity space that is robust to
lighting changes. The combined score
``support / (support + 3 violations + 2 hull_violations x n_ref / n_query) x (0.3 + 0.7 colour)
x (1 - 0.6 min(residual, 1))`` (the last factor: supported points close to the measured surface)
is in [0, 1]; with a dense appearance check (:class:`sinref_app.estimation.appearance.AppearanceCheck`)
it is multiplied by the check's factor and the colour term takes the better of the chromaticity
agreement and the check's; a right pose scores high, a flipped or shifted one low, which lets callers reject
bad estimates. Candidates are ranked by ``score x`` :func:`view_prior` (lifted by agreeing texture
matches, :attr:`PoseScore.rank`). The fraction of query
points a pose explains is deliberately not scored: it rewards poses that glue the reference onto
whatever surface the query shows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics

if TYPE_CHECKING:
    from sinref_app.estimation.appearance import AppearanceCheck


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
    hull_violations: int = 0  # query points the pose puts where the reference saw no object
    n_query: int = 0  # query points checked against the reference hull (0 = not checked)
    keypoint_inliers: int = 0  # appearance matches (reference, query) the pose maps onto each other
    view_prior: float = 1.0  # (0, 1]: viewpoint prior the candidates are ranked with, see :func:`view_prior`
    appearance_ncc: float = 0.0  # dense texture correlation (:mod:`sinref_app.estimation.appearance`; 0 = not measured)
    appearance_pixels: int = 0  # reference pixels it paired with the query's

    @property
    def rank(self) -> float:
        """What candidate poses are ranked by: ``score x`` the view prior (the score alone says how
        well the pose fits; the prior says how plausible its view of the reference is), relaxed
        towards 1 by the texture matches the pose agrees with (see :data:`PRIOR_RELAX_KEYPOINTS`)."""
        relax = min(self.keypoint_inliers / PRIOR_RELAX_KEYPOINTS, 1.0) if PRIOR_RELAX_KEYPOINTS > 0 else 0.0
        relax *= texture_trust(self.color)
        return max(self.score * (self.view_prior + (1.0 - self.view_prior) * relax), self.unseen_rank)

    @property
    def unseen_rank(self) -> float:
        """The rank floor of a pose that turns the reference's view away from the query camera
        (see :data:`UNSEEN_RANK`): ``UNSEEN_RANK x unseen share x P / (P + weighted violations)``,
        ``P = UNSEEN_PRIOR x n_points``; 0 for a pose the query sees all of the reference in."""
        if UNSEEN_RANK <= 0 or self.n_points <= 0:
            return 0.0
        unseen = max(0.0, 1.0 - self.expected / self.n_points)
        hull_scaled = self.hull_violations * self.n_points / max(self.n_query, 1)
        return UNSEEN_RANK * unseen * float(_combine(0, self.violations, hull_scaled, UNSEEN_PRIOR * self.n_points))

    def as_dict(self) -> dict:
        return {
            "score": self.score, "support": self.support, "violations": self.violations,
            "expected": self.expected, "color": self.color,
            "residual": self.residual, "n_points": self.n_points,
            "hull_violations": self.hull_violations, "n_query": self.n_query,
            "keypoint_inliers": self.keypoint_inliers, "view_prior": self.view_prior,
            "appearance_ncc": self.appearance_ncc, "appearance_pixels": self.appearance_pixels,
        }


# The view prior assumes the query sees the reference from another side; texture matches the
# pose maps onto each other say it sees the same side, so with PRIOR_RELAX_KEYPOINTS agreeing
# matches the prior is lifted entirely (linearly below; 0 = never). Tuning-set failures where the
# views overlap had the right pose with 20-66 agreeing matches and 0.9 of the reference in view
# losing to a box resting pose with none. Tuning sets (seeds 7 / 8, full pipeline): 61.9 -> 64.4 %
# and 66.7 -> 66.4 % ADD(-S)-0.1d; where the views overlap 75.8 -> 80.9 and 85.3 -> 86.1, where
# they do not 35.5 -> 33.1 and 23.9 -> 21.1 (chance matches lift the prior of a few wrong poses).
# 8 instead of 12: 63.3 % on seed 7.
PRIOR_RELAX_KEYPOINTS = 12

# Texture matches a pose agrees with count in full only where its colours agree too: a box whose
# back repeats the front's print layout in other colours has its flipped twin agree with 20-48
# chance matches at 15-30 % colour agreement (tuning set seed 7, cracker box). Their weight (in
# the score's keypoint factor and the view-prior relaxation) is scaled by
# min(colour agreement / KEYPOINT_COLOR_GATE, 1); 0 = no gate. Tuning sets (seeds 7 / 8): 65.8 ->
# 66.4 % and 69.4 -> 70.0 % ADD(-S)-0.1d (0.35: 66.1 / 70.0).
KEYPOINT_COLOR_GATE = 0.5


def texture_trust(color: float) -> float:
    """In [0, 1]: how far the texture matches of a pose with colour agreement ``color`` count."""
    if KEYPOINT_COLOR_GATE <= 0:
        return 1.0
    return float(min(max(color, 0.0) / KEYPOINT_COLOR_GATE, 1.0))


# A pose that turns the reference's seen surface away from the query camera (the object upside
# down or on a side the reference never saw) has nothing to support it: its fit score is 0
# however well it agrees with the silhouette, the free space and the box, so it lost to any pose
# that glues the reference's surface onto the query's unseen one, even one whose colours disagree
# (tuning set seed 7, gelatin box upside down: the right pose scored 0, the glued twin 0.17 at
# 12 % colour agreement). Such a pose ranks at least UNSEEN_RANK x its unseen share x
# P / (P + weighted violations), P = UNSEEN_PRIOR x its points: uncontradicted beats contradicted,
# confirmed poses (typically ranked 0.15-0.5) still beat it. Tuning sets (seeds 7 / 8, with the
# per-face box seeds of the geometric estimator): 65.0 -> 65.3 % and 67.2 -> 68.6 % ADD(-S)-0.1d;
# 0.12 and 0.18 within 0.6 points of 0.15; 0.27 and above lose where the views overlap.
UNSEEN_RANK = 0.15
UNSEEN_PRIOR = 0.3


@dataclass
class QueryImage:
    """Query data the scorer needs: metric depth (H, W), bool mask, RGB in [0, 1], intrinsics.

    ``silhouette``: the mask grown by a small margin (:data:`SILHOUETTE_MARGIN`), what the
    silhouette check tests against, so that a pose a few pixels off (within the 0.1 d a grasp
    tolerates) is not charged for every edge point it moves past the mask (None = the mask).
    """

    depth_m: np.ndarray
    mask: np.ndarray
    rgb01: np.ndarray
    intrinsics: CameraIntrinsics
    silhouette: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.silhouette is None:
            self.silhouette = self.mask


# Silhouette margin, as a fraction of the mask's larger side in pixels (at least 1 px). Tuning sets
# (seeds 7 and 8): 0 -> 0.02: 60.6 -> 61.7 % and 65.6 -> 66.1 % ADD(-S)-0.1d; 0.04: 61.4 / 65.3 %.
SILHOUETTE_MARGIN = 0.02
HULL_SILHOUETTE_MARGIN = 0.02  # the same for the reference mask the hull check uses (61.7 / 66.1 -> 61.7 / 66.7 %)


def grow_mask(mask: np.ndarray, margin: float) -> np.ndarray:
    """``mask`` (bool) dilated by ``margin`` x its larger side in pixels (at least 1 px; 0 = as is)."""
    m = np.asarray(mask) > 0
    if margin <= 0 or not m.any():
        return m
    import cv2

    ys, xs = np.nonzero(m)
    px = max(1, int(round(margin * max(np.ptp(xs) + 1, np.ptp(ys) + 1))))
    return cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))) > 0


def make_query_image(depth_m: np.ndarray, mask: np.ndarray, rgb: np.ndarray, intrinsics: CameraIntrinsics) -> QueryImage:
    m = np.asarray(mask) > 0
    return QueryImage(depth_m, m, np.asarray(rgb, dtype=np.float64) / 255.0, intrinsics, grow_mask(m, SILHOUETTE_MARGIN))


def score_pose(
    T_obj2cam: np.ndarray,
    ref_points_obj: np.ndarray,
    ref_normals_obj: np.ndarray | None,
    ref_colors: np.ndarray,
    query: QueryImage,
    tau: float,
    color_sigma: float = 0.06,
    hull: "ReferenceHull | None" = None,
    query_points_cam: np.ndarray | None = None,
    appearance: AppearanceCheck | None = None,
) -> PoseScore:
    """Score ``T_obj2cam`` (see module docstring). ``tau``: depth tolerance in metres.

    ``appearance``: the dense appearance check of the same pose, folded into the score: a pose
    that shows much of the reference pays for a print that does not line up (its factor), and one
    whose print lines up gets the colour credit its shifted colours withheld (its agreement).

    With ``hull`` and ``query_points_cam`` (the query's points, camera frame, metres) the check
    runs both ways: query points the pose puts outside the reference hull count as violations too
    (scaled to the number of reference points), see :class:`ReferenceHull`.
    """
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
    # (a point projecting outside the image is unknown, not a violation: objects cut by the border)
    off_silhouette = inside & ~query.silhouette[vc, uc] & ~occluded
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
    hull_v, n_q = 0, 0
    if hull is not None and query_points_cam is not None and len(query_points_cam):
        hull_v = int(hull_violations_batch(T_obj2cam[None], query_points_cam, hull, tau)[0])
        n_q = len(query_points_cam)
    color_term, app_factor, app_ncc, app_pixels = color_factor(color), 1.0, 0.0, 0
    if appearance is not None:
        color_term = color_factor(max(color, appearance.agreement))
        app_factor, app_ncc, app_pixels = appearance.factor, appearance.ncc, appearance.pixels
    score = float(_combine(support, violations, hull_v * len(P) / max(n_q, 1)) * color_term
                  * (1.0 - RESIDUAL_WEIGHT * min(residual, 1.0)) * app_factor)
    return PoseScore(score, support, violations, expected, color, residual, len(P), hull_v, n_q,
                     view_prior=view_prior(expected, len(P)), appearance_ncc=app_ncc, appearance_pixels=app_pixels)


def facing_dots(Ts: np.ndarray, points_obj: np.ndarray, normals_obj: np.ndarray) -> np.ndarray:
    """(n, M) ``(R n_i) . (R p_i + t)`` for (n, 4, 4) poses ``Ts`` (T_obj2cam) and (M, 3) object-frame
    points and normals: the view-ray test of the scores, as ``n_i . p_i + n_i . (R^T t)`` (one
    (n, 3) x (3, M) product instead of posing the normals)."""
    Rtt = np.einsum("nji,nj->ni", Ts[:, :3, :3], Ts[:, :3, 3])  # (n, 3) R^T t
    return np.einsum("ij,ij->i", normals_obj, points_obj)[None] + Rtt @ np.asarray(normals_obj).T


def score_pose_batch(
    Ts: np.ndarray,
    ref_points_obj: np.ndarray,
    ref_normals_obj: np.ndarray | None,
    ref_colors: np.ndarray,
    query: QueryImage,
    tau: float,
    color_sigma: float = 0.06,
    hull: "ReferenceHull | None" = None,
    query_points_cam: np.ndarray | None = None,
    appearances: "list[AppearanceCheck | None] | None" = None,
) -> list[PoseScore]:
    """:func:`score_pose` of each (n, 4, 4) pose ``Ts`` (T_obj2cam, metres) at once, with its
    ``appearances[k]`` (or None): one projection of the (n, M) posed reference points and one
    hull check for all, instead of a Python call per candidate; the same scores up to float rounding
    of the per-pose means (tested against :func:`score_pose`)."""
    Ts = np.asarray(Ts, dtype=np.float64).reshape(-1, 4, 4)
    n_T, M = len(Ts), len(ref_points_obj)
    Rt = Ts[:, :3, :3].transpose(0, 2, 1)
    P = ref_points_obj @ Rt + Ts[:, None, :3, 3]  # (n, M, 3) camera frame
    z = P[..., 2]
    front_of_cam = z > 1e-6
    facing = front_of_cam.copy()
    if ref_normals_obj is not None:
        facing &= facing_dots(Ts, ref_points_obj, ref_normals_obj) < 0.1 * np.linalg.norm(P, axis=-1)
    K = query.intrinsics
    zs = np.where(front_of_cam, z, 1.0)
    u = np.round(K.fx * P[..., 0] / zs + K.cx).astype(np.int64)
    v = np.round(K.fy * P[..., 1] / zs + K.cy).astype(np.int64)
    inside = front_of_cam & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    expected = np.count_nonzero(facing, axis=1)
    uc, vc = np.clip(u, 0, K.width - 1), np.clip(v, 0, K.height - 1)
    z_obs = query.depth_m[vc, uc]
    in_mask = query.mask[vc, uc] & inside
    has_depth = (z_obs > 0) & inside
    occluded = has_depth & (z_obs < z - tau)
    agree = has_depth & (np.abs(z - z_obs) < tau)
    support_sel = facing & in_mask & agree
    front = facing & has_depth & (z < z_obs - tau)
    off_silhouette = inside & ~query.silhouette[vc, uc] & ~occluded
    violations = np.count_nonzero(front | off_silhouette, axis=1) + np.count_nonzero(~front_of_cam, axis=1)
    support = np.count_nonzero(support_sel, axis=1)
    # colour agreement and depth residual of the supported points (chromaticity is per point)
    c_ref = chromaticity(ref_colors)
    c_q = chromaticity(query.rgb01[vc, uc].reshape(-1, 3)).reshape(n_T, M, 3)
    d2 = np.sum((c_ref[None, :, :2] - c_q[..., :2]) ** 2, axis=-1) + 0.25 * (c_ref[None, :, 2] - c_q[..., 2]) ** 2
    e_col = np.where(support_sel, np.exp(-d2 / (2 * color_sigma**2)), 0.0)
    e_res = np.where(support_sel, np.abs(z - z_obs), 0.0)
    hull_v = np.zeros(n_T, np.int64)
    n_q = 0
    if hull is not None and query_points_cam is not None and len(query_points_cam):
        hull_v = hull_violations_batch(Ts, query_points_cam, hull, tau)
        n_q = len(query_points_cam)
    out = []
    for k in range(n_T):
        sup = int(support[k])
        color = float(e_col[k].sum() / sup) if sup > 0 else 0.0
        residual = float(e_res[k].sum() / sup / tau) if sup else 1.0
        app = appearances[k] if appearances is not None else None
        color_term, app_factor, app_ncc, app_pixels = color_factor(color), 1.0, 0.0, 0
        if app is not None:
            color_term = color_factor(max(color, app.agreement))
            app_factor, app_ncc, app_pixels = app.factor, app.ncc, app.pixels
        hv = int(hull_v[k])
        score = float(_combine(sup, int(violations[k]), hv * M / max(n_q, 1)) * color_term
                      * (1.0 - RESIDUAL_WEIGHT * min(residual, 1.0)) * app_factor)
        out.append(PoseScore(score, sup, int(violations[k]), int(expected[k]), color, residual, M, hv, n_q,
                             view_prior=view_prior(int(expected[k]), M), appearance_ncc=app_ncc, appearance_pixels=app_pixels))
    return out


# Violations weigh more than a support: a wrong pose that glues the reference's surface onto a
# different query surface explains many points but also puts surface where the camera sees free
# space (or query surface where the reference saw free space). Weights chosen on tuning sets
# rendered with other seeds than the benchmark (7 and 8; the bench preset uses 2026).
VIOLATION_WEIGHT = 3.0
HULL_VIOLATION_WEIGHT = 2.0
COLOR_FLOOR = 0.3


def color_factor(color: float) -> float:
    """The score's colour term ``COLOR_FLOOR + (1 - COLOR_FLOOR) x color`` for an agreement in [0, 1]."""
    return COLOR_FLOOR + (1.0 - COLOR_FLOOR) * color


# The fit term: a right pose lands its supported points close to the measured surface, a
# slightly wrong one that still "supports" sits at the edge of the tolerance. Score factor
# ``1 - 0.6 min(residual, 1)``.
RESIDUAL_WEIGHT = 0.6
FACING_WEIGHT = 0.6


def view_prior(expected: int, n_points: int) -> float:
    """``1 - 0.6 expected / n_points`` in (0, 1]: the share of the reference a pose turns towards
    the query camera, as a prior for ranking candidates (not part of the fit score).

    A wrong pose that glues the reference's surface onto whatever the query shows turns the whole
    reference view towards the camera; a query taken from another viewpoint than the reference
    usually faces only part of it. Re-ranking the final candidates of the tuning sets (seeds 7
    and 8, 360 queries each) with this prior and the residual term: ADD(-S)-0.1d 52.8 -> 55.0 %
    and 56.0 -> 58.2 % (both weights flat between 0.4 and 0.7, falling off beyond 0.8); in the
    full pipeline 53.3 -> 56.4 % and 55.7 -> 57.5 %. A query from (nearly) the reference's own
    viewpoint makes the right pose pay the most (x 0.4); there its fit score is far above the
    alternatives', and the recall where the views overlap rose with the prior, not fell.
    """
    return 1.0 - FACING_WEIGHT * expected / max(n_points, 1)


def _combine(support, violations, hull_violations_scaled, prior=0.0):
    """(support + prior) / (support + prior + weighted violations); hull violations pre-scaled to
    reference points; ``prior``: pseudo-count of support (0 = none)."""
    bad = VIOLATION_WEIGHT * violations + HULL_VIOLATION_WEIGHT * hull_violations_scaled
    return (support + prior) / np.maximum(support + prior + bad, 1)



def score_poses_batch(Ts: np.ndarray, ref_points_obj: np.ndarray, ref_normals_obj: np.ndarray, query: QueryImage, tau: float,
                      hull: "ReferenceHull | None" = None, query_points_cam: np.ndarray | None = None,
                      support_prior: float = 0.0) -> np.ndarray:
    """Geometric part of :func:`score_pose` (no colour) for (n, 4, 4) poses at once.

    Used to rank many coarse hypotheses cheaply before the expensive refinement.
    ``support_prior``: a pseudo-count of support, as a fraction of the reference points. With
    it, a pose the data cannot contradict (few violations) outranks one that merely glues a few
    points on; that is the only evidence left when the query shows sides the reference never saw
    (support near zero for every pose, the plain ratio then ranks by noise).
    """
    R = Ts[:, :3, :3]
    Rt = R.transpose(0, 2, 1)
    # batched matmul, not einsum: numpy's einsum has no BLAS path for these and was ~10x slower
    P = ref_points_obj @ Rt + Ts[:, None, :3, 3]  # (n, M, 3)
    z = P[..., 2]
    front_of_cam = z > 1e-6
    facing = front_of_cam & (facing_dots(Ts, ref_points_obj, ref_normals_obj) < 0.1 * np.linalg.norm(P, axis=-1))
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
    violations = ((facing & has_depth & (z < z_obs - tau)) | (inside & ~query.silhouette[vc, uc] & ~occluded)).sum(axis=1)
    violations = violations + (~front_of_cam).sum(axis=1)
    hull_v = np.zeros(len(Ts))
    if hull is not None and query_points_cam is not None and len(query_points_cam):
        hull_v = hull_violations_batch(Ts, query_points_cam, hull, tau) * len(ref_points_obj) / len(query_points_cam)
    return _combine(support, violations, hull_v, support_prior * len(ref_points_obj))


@dataclass
class ReferenceHull:
    """What the reference view says about where the object's surface can be, in the object frame.

    The reference camera saw free space in front of the observed surface and around the
    object's silhouette, and the annotated box bounds the object. Under a right pose every
    *query* point, mapped into the object frame, lies inside the box and behind (or on) the
    reference surface inside the reference mask. This checks a pose from the query's side and,
    unlike support, does not vanish when the query shows surfaces the reference never saw.

    ``T_obj2cam``: the reference's annotated pose; ``depth_m`` metres (0 = no depth); ``mask``
    bool; ``box_center`` / ``box_half`` in the object frame, metres.
    """

    T_obj2cam: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    intrinsics: CameraIntrinsics
    box_center: np.ndarray
    box_half: np.ndarray


def hull_violations_batch(Ts: np.ndarray, query_points_cam: np.ndarray, hull: ReferenceHull, tau: float) -> np.ndarray:
    """(n,) number of query points that pose ``Ts[k]`` (T_obj2cam, (n, 4, 4)) puts where the
    reference says there is no object: outside the box (+ tau), in front of the reference
    surface by more than ``tau``, or outside the reference silhouette where nothing occludes it.
    Points projecting outside the reference image or onto pixels without depth are neutral."""
    R, t = Ts[:, :3, :3], Ts[:, :3, 3]
    X = (query_points_cam[None] - t[:, None]) @ R  # (n, m, 3) object frame (R^T (q - t), batched matmul)
    lim = hull.box_half + tau
    # axis by axis on (n, m) views: a reduction over a last axis of 3 is slow in numpy
    out_box = ((np.abs(X[..., 0] - hull.box_center[0]) > lim[0]) | (np.abs(X[..., 1] - hull.box_center[1]) > lim[1])
               | (np.abs(X[..., 2] - hull.box_center[2]) > lim[2]))
    Rr, tr = hull.T_obj2cam[:3, :3], hull.T_obj2cam[:3, 3]
    Y = X @ Rr.T + tr  # reference camera frame
    z = Y[..., 2]
    ok_z = z > 1e-6
    zs = np.where(ok_z, z, 1.0)
    K = hull.intrinsics
    u = np.round(K.fx * Y[..., 0] / zs + K.cx).astype(np.int64)
    v = np.round(K.fy * Y[..., 1] / zs + K.cy).astype(np.int64)
    inside = ok_z & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    uc, vc = np.clip(u, 0, K.width - 1), np.clip(v, 0, K.height - 1)
    z_obs = hull.depth_m[vc, uc]
    has_depth = inside & (z_obs > 0)
    in_mask = inside & hull.mask[vc, uc]
    occluded = has_depth & (z_obs < z - tau)
    free = has_depth & (z < z_obs - tau)  # in front of what the reference camera saw
    off_sil = has_depth & ~in_mask & ~occluded
    return (out_box | free | off_sil).sum(axis=1)
