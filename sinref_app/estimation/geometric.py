"""The geometric single-reference estimator: a classical backend of the SinRef loop.

Iteration 1 (global alignment), seeds from
  (1) colour-augmented FPFH matching + deterministic 3-point RANSAC, with and without the mutual
      filter (two restarts),
  (2) SIFT matches between the reference (plus simulated affine views of it, as ASIFT) and the
      query image, lifted to 3-D + 3-point RANSAC,
  (3) the reference rotation placed at the query centroid (the "same orientation" prior),
  (4) resting-pose hypotheses: the object on the query's support plane with the reference's
      face down, yaw sampled (:mod:`sinref_app.estimation.support_plane`),
  (5) an exhaustive near-uniform rotation grid, ranked by a vectorised score, best few kept;
  (6) box resting poses: the annotated box on each of its faces on the query plane, yaw sampled,
      the best of each face and the best few overall by a score that rewards poses the data
      cannot contradict, slid on the plane
      (the object turned onto a side or upside down, where the query shows what the reference
      never saw); they stay candidates unrefined too, since ICP drags them where nothing overlaps;
  (7) the same box poses behind the query's seen face (the dominant plane of the object's own
      points) instead of on the table: a box stacked, leaning or with no table in view;
each seed is refined by visibility-aware robust point-to-plane ICP (agreeing SIFT matches as
anchors) and scored render-free against the query's depth, mask (silhouette) and colour, the
query's points against the reference view's free space and the annotated box
(:mod:`sinref_app.estimation.scoring`), the SIFT matches the pose maps onto each other (the
print tells a box from its flip), and the reference's pixels against the query image where the
pose shows them (:mod:`sinref_app.estimation.appearance`: a pose that shows much of the reference
but not its pattern pays). A second round
refines the best few plus their 180-degree turns about the annotated box's axes and small
rotations (boxes, cans: geometry cannot tell, appearance and the silhouette can); a final polish
at a tighter distance picks the pose. Iterations 2..T (refine): point-to-plane soft
correspondences of the focalised query against the camera-facing reference points, weighted by a
robust kernel and by colour agreement, solved by the loop's weighted SVD.

All distances scale with the object size ``d`` (the annotated box diagonal, metres), and the
result is deterministic for a given input (seeded RNG, no multi-threaded RANSAC).
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from sinref_app.estimation.appearance import ReferenceTexture, blurred_rgb01, check_appearance, reference_texture
from sinref_app.estimation.features import PreparedCloud, prepare_cloud
from sinref_app.estimation.interface import PoseEstimate, validate_query
from sinref_app.estimation.keypoints import ASIFT_VIEWS, Keypoints3D, detect_keypoints_3d, match_keypoints
from sinref_app.estimation.loop import CloudView, Correspondences, masked_query_view, run_sinref_loop
from sinref_app.estimation import scoring
from sinref_app.estimation.scoring import (
    PoseScore, QueryImage, ReferenceHull, chromaticity, grow_mask, make_query_image, score_pose, score_poses_batch,
)
from sinref_app.estimation.support_plane import (
    Plane, box_face_down, box_face_hypotheses, box_resting_hypotheses, fit_support_plane, fit_visible_face,
    resting_pose_hypotheses, seen_face_support,
)
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.registration import point_to_plane_steps, ransac_rigid, tukey_weights, weighted_procrustes
from sinref_app.geometry.rotation_grid import super_fibonacci_rotations
from sinref_app.geometry.transforms import invert_T, make_T, rotation_errors_deg, rotvec_to_R, rotvecs_to_R
from sinref_app.io.reference import ReferenceRecord


@dataclass(frozen=True)
class GeometricConfig:
    """Parameters of the geometric estimator (sizes are fractions of the object size ``d``)."""

    iterations: int = 3
    voxels_per_diameter: float = 22.0
    color_feature_weight: float = 0.6
    ransac_hypotheses: int = 3000
    use_keypoints: bool = True
    use_affine_views: bool = True  # ASIFT-style simulated views of the reference for the SIFT matches
    keypoint_ransac_hypotheses: int = 500
    keypoint_score_weight: float = 1.0  # weight of the SIFT matches a pose agrees with in its score (0 = off)
    keypoint_score_full: int = 8  # agreeing SIFT matches at which the score's keypoint term saturates
    keep_sift_seed: bool = True  # refine the SIFT seed even if the cheap pre-score ranks it out
    use_support_plane: bool = True
    n_yaw: int = 16
    box_rest_yaw: int = 24  # yaw samples of each box face resting on the query plane (0 = off)
    box_rest_keep: int = 12  # box-face resting hypotheses kept (the best of each face, then the best by the cheap score)
    box_rest_support_prior: float = 0.3  # support pseudo-count (share of reference points) of that cheap score
    box_rest_per_face: int = 1  # at least this many of the kept box hypotheses per box face (0 = best overall only)
    box_rest_protect: bool = True  # box resting seeds skip the cheap pre-score cut (like the SIFT seed)
    # box hypotheses behind the query's seen face (a box off the table; 0 = off). Tuning sets
    # (seeds 7 / 8): none 66.4 / 70.0 %, 6 69.7 / 72.5, 12 70.8 / 73.1 ADD(-S)-0.1d at +7 % time;
    # a second face (the plane of the points off the first) 71.4 / 73.1 at +5 % more: not kept
    box_face_keep: int = 12
    try_flips: bool = True
    # the second round's 180-degree turns: "box" about the annotated box's axes through its centre
    # (the box's twins, which keep its footprint), "principal" about the reference cloud's principal
    # axes through its centroid (a partial view's centroid is off the object's centre), "both".
    # Tuning sets (seeds 7 / 8): principal 75.0 / 75.0 %, box 75.6 / 75.3, both 76.1 / 75.6 at +12 % time;
    # with the appearance colour credit box 76.4 / 77.8, both 77.2 / 78.1 at +6 %; on the fresh full
    # sets (seeds 9 / 10, 707 / 696 queries) box 68.8 / 67.9, both 68.5 / 68.2: no gain, so box stays
    flip_axes: str = "box"
    n_flip_seeds: int = 2
    n_refine: int = 5
    perturb_deg: float = 20.0
    ransac_restarts: int = 2
    score_color_sigma: float = 0.06  # chromaticity difference scale of the colour agreement
    max_seeds: int = 20  # refine only the best seeds by the cheap score (0 = all; 24: same recall, slower)
    n_grid: int = 600
    use_hull: bool = True  # check query points against the reference view's free space and the box
    use_appearance: bool = True  # dense photometric check (:mod:`sinref_app.estimation.appearance`)
    grid_keep: int = 16
    icp_max_iteration: int = 15  # the plane solver converges in a few; 24 gains 0.2 points at +20 % time
    icp_solver: str = "plane"  # "plane": Gauss-Newton point-to-plane; "foot": Procrustes onto tangent-plane feet
    icp_point_weight: float = 0.1  # point-to-point share of the plane solver (conditions flat views)
    icp_keypoint_weight: float = 5.0  # weight of each agreeing SIFT match in the plane solver (0 = off)
    icp_tolerance: float = 3e-4  # ICP stops when |dt| (m) + |dR| (Frobenius) falls below this
    erode_px: int = 2
    min_query_points: int = 30
    min_score: float = 0.0
    seed: int = 0
    threads: int = 2  # worker threads of the rotation-grid search (1 = in the calling thread)
    max_candidates: int = 32  # refined candidates returned in ``PoseEstimate.details["candidates"]``

    def __post_init__(self) -> None:
        if self.flip_axes not in ("principal", "box", "both"):
            raise ValueError(f"flip_axes must be 'principal', 'box' or 'both', got {self.flip_axes!r}")
        if self.icp_solver not in ("plane", "foot"):
            raise ValueError(f"icp_solver must be 'plane' or 'foot', got {self.icp_solver!r}")
        if self.threads < 1:
            raise ValueError(f"threads must be at least 1, got {self.threads}")


def _near_any(T: np.ndarray, Ts: np.ndarray, max_deg: float, max_shift: float) -> bool:
    """Whether the 4x4 pose ``T`` lies within ``max_deg`` degrees (geodesic) and ``max_shift``
    metres of any of the (n, 4, 4) poses ``Ts``."""
    if len(Ts) == 0:
        return False
    near_t = np.linalg.norm(Ts[:, :3, 3] - T[:3, 3], axis=1) < max_shift
    return bool(np.any(near_t & (rotation_errors_deg(Ts[:, :3, :3], T[:3, :3]) < max_deg)))


def _even_indices(n: int, at_most: int = 100) -> np.ndarray:
    """At most ``at_most`` evenly spread indices into ``n`` items (the coarse scores' subsample)."""
    return np.linspace(0, n - 1, min(n, at_most)).astype(int)


@dataclass
class _ReferenceState:
    cloud: PreparedCloud  # object frame
    keypoints: Keypoints3D  # object frame
    d: float
    voxel: float
    R_ref: np.ndarray  # reference camera rotation (object -> reference camera)
    centroid_obj: np.ndarray
    flips: list[np.ndarray]  # 4x4 T_obj2obj 180-degree turns tried in round 2 (GeometricConfig.flip_axes)
    hull: ReferenceHull | None = None  # where the reference view and the box allow the object to be
    box_center: np.ndarray = field(default_factory=lambda: np.zeros(3))  # annotated box, object frame, metres
    box_half: np.ndarray = field(default_factory=lambda: np.zeros(3))
    up_obj: np.ndarray | None = None  # reference support-plane normal in the object frame
    origin_height: float = 0.0  # object origin above the reference support plane, metres
    texture: ReferenceTexture | None = None  # reference pixels for the dense appearance check

    @property
    def sub_index(self) -> np.ndarray:
        """Indices of at most 100 evenly picked reference points for the batched coarse scores."""
        return _even_indices(len(self.cloud.points))


@dataclass
class _QueryState:
    cloud: PreparedCloud  # camera frame
    keypoints: Keypoints3D
    image: QueryImage
    plane: Plane | None = None
    tree: object = None  # scipy cKDTree over cloud.points
    rgb_blur: np.ndarray | None = None  # blurred query image in [0, 1] for the appearance check
    feature_pairs: tuple[np.ndarray, np.ndarray] | None = None
    keypoint_matches: tuple[np.ndarray, np.ndarray] | None = None  # matched SIFT points (ref obj frame, query cam frame)
    best: np.ndarray | None = None
    best_score: PoseScore | None = None
    candidates: list = field(default_factory=list)  # (rank, name, T_obj2cam, PoseScore), best first
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def hypotheses(self) -> list[tuple[str, float]]:
        """(seed name, rank) of the refined candidates, best first (diagnostics)."""
        return [(name, sc) for sc, name, _, _ in self.candidates]

    @property
    def points_cam(self) -> np.ndarray:
        """The downsampled camera-frame query points the loop solves the pose for."""
        return self.cloud.points

    @property
    def sub_points(self) -> np.ndarray:
        """At most 100 evenly picked query points (camera frame) for the batched coarse scores."""
        return self.cloud.points[_even_indices(len(self.cloud.points))]


# The refinement's pose replaces the global alignment's unless that one scores or ranks more than
# this much higher (the WSVD refinement made the fit worse: too little overlap). Tuning sets (seeds
# 7 / 8): 0 and 0.05 both 72.2 / 73.3 % ADD(-S)-0.1d, 0.1 71.7 / 73.1.
REFINE_KEEP_MARGIN = 0.05
GRID_P2P_WEIGHT = 1.0  # point-to-point weight of the grid's translation steps (plane term = 1)
GRID_ICP_STEPS = 3  # translation-only ICP steps that place each grid rotation (2: same tuning-set recall, kept 3)
# every how many of the (at most 100) scored reference points take part in them: the k-d tree
# lookups of 600 rotations dominated the grid; 4 instead of 2 (25 points) gives the same tuning-set
# recall (64.4 / 66.4 -> 64.2 / 66.7 %) at a median 0.270 / 0.282 -> 0.252 / 0.239 s per query
GRID_ICP_STRIDE = 4
_POOLS: dict[int, ThreadPoolExecutor] = {}


def _thread_pool(n: int) -> ThreadPoolExecutor:
    """A process-wide pool of ``n`` worker threads (created once, shared by every estimator)."""
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="sinref-grid")
    return _POOLS[n]


def _turns(center: np.ndarray, rotvecs: np.ndarray) -> list[np.ndarray]:
    """T_obj2obj rotations by each rotation vector (radians, object frame) about ``center``."""
    out = []
    for rv in rotvecs:
        R = rotvec_to_R(rv)
        out.append(make_T(R, center - R @ center))
    return out


def _perturbations(center: np.ndarray, angle_deg: float) -> list[np.ndarray]:
    """T_obj2obj rotations by +-angle about the object axes through ``center`` (local search seeds)."""
    a = np.radians(angle_deg)
    return _turns(center, [axis * sign * a for axis in np.eye(3) for sign in (1.0, -1.0)])


def _box_flips(center: np.ndarray) -> list[np.ndarray]:
    """T_obj2obj 180-degree turns about the object (= annotated box) axes through the box centre:
    the box's twins, which keep its footprint and extent."""
    return _turns(center, np.eye(3) * np.pi)


def _principal_flips(points: np.ndarray) -> list[np.ndarray]:
    """T_obj2obj 180-degree turns about the principal axes of ``points`` through their centroid."""
    c = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - c, full_matrices=False)
    return _turns(c, Vt * np.pi)


class GeometricBackend:
    """:class:`sinref_app.estimation.loop.AlignmentBackend` built on FPFH, SIFT, RANSAC and ICP."""

    def __init__(self, config: GeometricConfig, reference: ReferenceRecord) -> None:
        self.config = config
        self.reference = reference
        self._ref_state: _ReferenceState | None = None
        self._grid: np.ndarray | None = None

    # -- reference ------------------------------------------------------------------------
    def prepare_reference(self, reference_obj: CloudView) -> _ReferenceState:
        """Downsample, features and keypoints of the focalised reference (cached: once per reference)."""
        if self._ref_state is not None:
            return self._ref_state
        ref = self.reference
        d = ref.diameter_m
        voxel = d / self.config.voxels_per_diameter
        T_cam2obj = invert_T(ref.T_obj2cam)
        viewpoint = T_cam2obj[:3, 3]  # reference camera centre in the object frame
        cloud = prepare_cloud(reference_obj.points, reference_obj.colors, voxel, viewpoint, self.config.color_feature_weight)
        kps = (
            detect_keypoints_3d(ref.rgb, ref.depth_m, ref.mask, ref.intrinsics, T_cam2obj,
                                affine_views=ASIFT_VIEWS if self.config.use_affine_views else ())
            if self.config.use_keypoints else Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
        )
        hull = ReferenceHull(ref.T_obj2cam, ref.depth_m, grow_mask(ref.mask, scoring.HULL_SILHOUETTE_MARGIN), ref.intrinsics,
                             np.asarray(ref.box_center_m, float), np.asarray(ref.box_size_m, float) / 2)
        state = _ReferenceState(
            cloud, kps, d, voxel, ref.T_obj2cam[:3, :3].copy(), cloud.points.mean(axis=0), self._flips(cloud.points, hull.box_center),
            hull if self.config.use_hull else None, hull.box_center, hull.box_half,
        )
        if self.config.use_support_plane:
            plane = fit_support_plane(ref.depth_m, ref.mask, ref.intrinsics, d)
            if plane is not None:
                state.up_obj = ref.T_obj2cam[:3, :3].T @ plane.normal
                state.origin_height = float(plane.height(ref.T_obj2cam[:3, 3]))
        if self.config.use_appearance:
            state.texture = reference_texture(ref.rgb, ref.depth_m, ref.mask, ref.intrinsics, ref.T_obj2cam)
        self._ref_state = state
        return state

    def _flips(self, points_obj: np.ndarray, box_center_obj: np.ndarray) -> list[np.ndarray]:
        """The round-2 turns (T_obj2obj) :attr:`GeometricConfig.flip_axes` asks for: about the
        principal axes of ``points_obj`` and / or the annotated box's axes through
        ``box_center_obj`` (object frame, metres)."""
        axes = self.config.flip_axes
        principal = _principal_flips(points_obj) if axes in ("principal", "both") else []
        box = _box_flips(box_center_obj) if axes in ("box", "both") else []
        return principal + box

    # -- query ----------------------------------------------------------------------------
    def prepare_query(self, query_cam: CloudView) -> _QueryState:
        """Downsample (at the reference's voxel size), features, keypoints and the scoring image."""
        ref_state = self._ref_state
        if ref_state is None or query_cam.depth_m is None or query_cam.rgb is None or query_cam.intrinsics is None:
            raise ValueError("prepare_reference must run first and the query view needs rgb, depth and intrinsics")
        cloud = prepare_cloud(query_cam.points, query_cam.colors, ref_state.voxel, np.zeros(3), self.config.color_feature_weight)
        kps = (
            detect_keypoints_3d(query_cam.rgb, query_cam.depth_m, query_cam.mask, query_cam.intrinsics)
            if self.config.use_keypoints else Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
        )
        plane = None
        if self.config.use_support_plane:
            plane = fit_support_plane(query_cam.depth_m, query_cam.mask, query_cam.intrinsics, ref_state.d)
        image = make_query_image(query_cam.depth_m, query_cam.mask, query_cam.rgb, query_cam.intrinsics)
        from scipy.spatial import cKDTree

        rgb_blur = blurred_rgb01(query_cam.rgb, query_cam.mask) if self.config.use_appearance else None
        return _QueryState(cloud, kps, image, plane, cKDTree(cloud.points), rgb_blur=rgb_blur)

    # -- global alignment -----------------------------------------------------------------
    def _feature_pairs(self, ref: _ReferenceState, q: _QueryState) -> tuple[np.ndarray, np.ndarray]:
        """(mutual, all) index pairs (ref, query) of nearest neighbours in feature space (cached per query)."""
        if q.feature_pairs is None:
            from scipy.spatial import cKDTree

            fr, fq = ref.cloud.features, q.cloud.features
            _, r2q = cKDTree(fq).query(fr, k=1)
            _, q2r = cKDTree(fr).query(fq, k=1)
            fwd = np.stack([np.arange(len(fr)), r2q], axis=1)
            bwd = np.stack([q2r, np.arange(len(fq))], axis=1)
            mutual = fwd[q2r[r2q] == np.arange(len(fr))]
            q.feature_pairs = (mutual, np.unique(np.concatenate([fwd, bwd]), axis=0))
        return q.feature_pairs

    def _ransac_fpfh(self, ref: _ReferenceState, q: _QueryState, mutual: bool, rng: np.random.Generator) -> np.ndarray | None:
        pairs = self._feature_pairs(ref, q)[0 if mutual else 1]
        if len(pairs) < 3:
            return None
        T, inl = ransac_rigid(ref.cloud.points[pairs[:, 0]], q.cloud.points[pairs[:, 1]], 1.5 * ref.voxel, rng,
                              self.config.ransac_hypotheses)
        return T if T is not None and inl.sum() >= 4 else None

    def _ransac_keypoints(self, ref: _ReferenceState, q: _QueryState, rng: np.random.Generator) -> np.ndarray | None:
        P_ref, P_q = self._keypoint_matches(ref, q)
        if len(P_ref) < 4:
            return None
        T, inl = ransac_rigid(P_ref, P_q, 1.5 * ref.voxel, rng, self.config.keypoint_ransac_hypotheses)
        return T if T is not None and inl.sum() >= 4 else None

    def _icp(self, ref: _ReferenceState, q: _QueryState, T: np.ndarray, iterations: int | None = None, fine: bool = False) -> np.ndarray:
        """Visibility-aware robust ICP of the reference onto the query (point-to-plane foot points, WSVD).

        Only reference points whose normals face the query camera under the current pose take
        part: the reference's far side has no counterpart in the query, and letting it pull
        makes ICP drift away from a correct pose when the two views overlap little.

        Each step is a Gauss-Newton point-to-plane solve (:func:`point_to_plane_step`) with the
        SIFT matches that the current pose agrees with as point-to-point anchors: the plane term
        lets the surfaces slide into place in a few iterations (the foot-point Procrustes it
        replaced needed dozens: from the grid rotation nearest the truth, 8 iterations reached
        0.1 d in 10 of 64 hard tuning queries, 48 iterations in 21), and the anchors hold what
        sliding leaves free (a can's turn). Tuning sets (seeds 7 and 8): 56.4 -> 58.9 % and
        57.5 -> 59.2 % ADD(-S)-0.1d at 15 iterations (59.2 / 59.4 % at 24, 20 % slower);
        ``icp_solver="foot"`` keeps the old step. The price: from a seed already near the truth
        the plane step occasionally slides off where the view constrains little (rendered set,
        10 degrees off: 3 of 17 end beyond 0.1 d, none with the foot step); a 5-degree trust
        region halves that but did not move the tuning-set recall (+0.25 points), so it is not used.
        One seed here; the estimator refines all seeds of a round at once (:meth:`_icp_batch`).
        """
        return self._icp_batch(ref, q, T[None], iterations, fine)[0]

    def _icp_batch(self, ref: _ReferenceState, q: _QueryState, Ts: np.ndarray, iterations: int | None = None,
                   fine: bool = False) -> np.ndarray:
        """:meth:`_icp` of (n, 4, 4) seeds side by side: each iteration poses all running seeds,
        queries the KD-tree once and solves all their steps in one vectorised call
        (:func:`point_to_plane_steps`); a seed stops on its own (converged or too few partners)
        where it would alone. Same poses as one seed at a time up to rounding (tested); 20 seeds
        x 5 iterations take 20 ms instead of about 35 ms one by one (interpreter overhead), the
        estimator's median time per query on a tuning set 0.274 -> 0.260 s, same recall."""
        cfg = self.config
        Ts = np.array(Ts, dtype=np.float64).reshape(-1, 4, 4)
        tree = q.tree
        Pq, Nq = q.cloud.points, q.cloud.normals
        Pr, Nr = ref.cloud.points, ref.cloud.normals
        n_it = cfg.icp_max_iteration if iterations is None else iterations
        plane = cfg.icp_solver == "plane"
        kp_ref, kp_q = (self._keypoint_matches(ref, q) if plane and cfg.use_keypoints and cfg.icp_keypoint_weight > 0
                        else (np.zeros((0, 3)), np.zeros((0, 3))))
        running = np.arange(len(Ts))
        for it in range(n_it):
            if not len(running):
                break
            # coarse-to-fine correspondence distance: 3 voxels, then 1.5 (then 1 for the final polish)
            dist = (3.0 if it < n_it // 2 else (1.0 if fine and it >= 3 * n_it // 4 else 1.5)) * ref.voxel
            R, t = Ts[running, :3, :3], Ts[running, :3, 3]
            P = np.einsum("bij,nj->bni", R, Pr) + t[:, None]  # (b, N, 3) posed reference, camera frame
            facing = np.einsum("bni,bni->bn", np.einsum("bij,nj->bni", R, Nr), P) < 0.2 * np.linalg.norm(P, axis=2)
            grp, idx = np.nonzero(facing)
            dd, nn = tree.query(P[grp, idx], k=1, distance_upper_bound=dist)
            ok = np.isfinite(dd)
            alive = np.bincount(grp[ok], minlength=len(running)) >= 6  # too few partners: that seed stops as it is
            ok &= alive[grp]
            if not np.any(alive):
                break
            # renumber the surviving seeds 0..m-1 for the grouped solve
            new_id = np.cumsum(alive) - 1
            grp, idx, nn, dd = new_id[grp[ok]], idx[ok], nn[ok], dd[ok]
            running = running[alive]
            R, t, P = R[alive], t[alive], P[alive]
            w = tukey_weights(dd, dist)
            if plane:
                anchors = None
                if len(kp_ref):  # texture matches the current pose agrees with hold it where geometry slides
                    posed = np.einsum("bij,kj->bki", R, kp_ref) + t[:, None]
                    da = np.linalg.norm(posed - kp_q[None], axis=2)
                    ga, ka = np.nonzero(da < dist)
                    if len(ga):
                        anchors = (ga, posed[ga, ka], kp_q[ka], cfg.icp_keypoint_weight * tukey_weights(da[ga, ka], dist))
                steps = point_to_plane_steps(grp, len(running), P[grp, idx], Pq[nn], Nq[nn], w, cfg.icp_point_weight, anchors)
                T_new = steps @ Ts[running]
            else:  # "foot": Procrustes onto the feet of the posed points on the query tangent planes
                diff = P[grp, idx] - Pq[nn]
                foot = P[grp, idx] - np.einsum("ij,ij->i", diff, Nq[nn])[:, None] * Nq[nn]
                T_new = np.stack([weighted_procrustes(Pr[idx[grp == k]], foot[grp == k], w[grp == k]) for k in range(len(running))])
            step = (np.linalg.norm(T_new[:, :3, 3] - Ts[running, :3, 3], axis=1)
                    + np.linalg.norm(T_new[:, :3, :3] - Ts[running, :3, :3], axis=(1, 2)))
            Ts[running] = T_new
            running = running[step >= cfg.icp_tolerance]
        return Ts

    def _keypoint_matches(self, ref: _ReferenceState, q: _QueryState) -> tuple[np.ndarray, np.ndarray]:
        """Ratio-test SIFT matches as two (M, 3) point arrays: reference (object frame, metres) and
        query (camera frame, metres); matched once per query, used by the RANSAC seed and every score."""
        if q.keypoint_matches is None:
            pairs = match_keypoints(ref.keypoints, q.keypoints, min_separation_m=ref.voxel)
            q.keypoint_matches = (ref.keypoints.points[pairs[:, 0]], q.keypoints.points[pairs[:, 1]])
        return q.keypoint_matches

    def _keypoint_factor(self, ref: _ReferenceState, q: _QueryState, Ts: np.ndarray,
                         trust: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """((n,) score factors ``(1 + w f) / (1 + w)``, (n,) agreeing match counts) for (n, 4, 4) poses;
        ``trust`` in [0, 1] scales ``f`` (:func:`sinref_app.estimation.scoring.texture_trust`)."""
        cfg = self.config
        P_ref, P_q = self._keypoint_matches(ref, q)
        k = np.zeros(len(Ts), np.int64)
        if len(P_ref):
            posed = np.einsum("nij,mj->nmi", Ts[:, :3, :3], P_ref) + Ts[:, None, :3, 3]
            k = np.count_nonzero(np.linalg.norm(posed - P_q[None], axis=2) < 2 * ref.voxel, axis=1)
        w = cfg.keypoint_score_weight
        return (1.0 + w * trust * np.minimum(k, cfg.keypoint_score_full) / cfg.keypoint_score_full) / (1.0 + w), k

    def _score(self, ref: _ReferenceState, q: _QueryState, T: np.ndarray) -> PoseScore:
        """:func:`score_pose` weighed with the dense appearance check
        (:func:`sinref_app.estimation.appearance.check_appearance`: its factor, and its agreement
        in place of the chromaticity agreement where it is higher) and with the SIFT matches the
        pose maps onto each other: ``score x (1 + w f) / (1 + w)``, ``f`` = agreeing matches /
        ``keypoint_score_full`` (at most 1), ``w`` = ``keypoint_score_weight``; still in [0, 1].

        Matched texture is the one cue that tells a box's front from its back print and a can's
        label angle; a pose that lands many independent matches within 2 voxels is rarely wrong.
        Tuning sets (seeds 7 and 8, 20 queries per object): ADD(-S)-0.1d of the ten YCB objects
        42.0 -> 48.0 % (seed 7), all 18 objects 52.8 -> 55.8 % (seed 8) with w = 1; w >= 2 starts
        to trust chance matches on views the reference never saw.
        """
        cfg = self.config
        tau = 1.5 * ref.voxel
        app = None
        if ref.texture is not None and q.rgb_blur is not None:
            app = check_appearance(T, ref.texture, q.rgb_blur, q.image.depth_m, q.image.mask, q.image.intrinsics, tau)
        s = score_pose(T, ref.cloud.points, ref.cloud.normals, ref.cloud.colors, q.image, tau=tau,
                       color_sigma=cfg.score_color_sigma, hull=ref.hull, query_points_cam=q.cloud.points, appearance=app)
        if cfg.keypoint_score_weight <= 0 or not cfg.use_keypoints:
            return s
        factor, k = self._keypoint_factor(ref, q, T[None], scoring.texture_trust(s.color))
        return dataclasses.replace(s, score=s.score * float(factor[0]), keypoint_inliers=int(k[0]))

    def global_alignment(self, ref: _ReferenceState, q: _QueryState) -> tuple[np.ndarray, PoseScore]:
        """Generate seeds, refine and score them in two rounds, return the best pose and its score."""
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)  # same input, same pose
        seeds: list[tuple[str, np.ndarray]] = []
        t0 = time.perf_counter()
        c_q = q.cloud.points.mean(axis=0)
        seeds.append(("prior", make_T(ref.R_ref, c_q - ref.R_ref @ ref.centroid_obj)))
        for _ in range(cfg.ransac_restarts):
            for mutual in (True, False):
                T = self._ransac_fpfh(ref, q, mutual, rng)
                if T is not None:
                    seeds.append((f"fpfh{'-mutual' if mutual else ''}", T))
        t1 = time.perf_counter()
        if cfg.use_keypoints:
            T = self._ransac_keypoints(ref, q, rng)
            if T is not None:
                seeds.append(("sift", T))
        if q.plane is not None and ref.up_obj is not None:
            for k, T in enumerate(resting_pose_hypotheses(ref.up_obj, ref.origin_height, ref.centroid_obj, q.plane, c_q, cfg.n_yaw)):
                seeds.append((f"rest{k * 360 // cfg.n_yaw}", T))
        if cfg.box_rest_yaw > 0:
            if q.plane is not None and cfg.box_rest_keep > 0:
                Ts = box_resting_hypotheses(ref.box_center, ref.box_half, q.plane, q.cloud.points, cfg.box_rest_yaw)
                seeds += self._box_seeds(ref, q, np.stack(Ts), q.plane, cfg.box_rest_keep, "box")
            face = fit_visible_face(q.cloud.points, ref.d) if cfg.box_face_keep > 0 else None
            if face is not None:
                Ts = box_face_hypotheses(ref.box_center, ref.box_half, face, q.cloud.points, cfg.box_rest_yaw)
                seeds += self._box_seeds(ref, q, np.stack(Ts), seen_face_support(face), cfg.box_face_keep, "boxface")
        if cfg.n_grid > 0:
            seeds += self._grid_seeds(ref, q)
        t2 = time.perf_counter()
        short = max(4, cfg.icp_max_iteration // 3)
        if cfg.max_seeds and len(seeds) > cfg.max_seeds:
            # rank the unrefined seeds with the cheap vectorised score and refine only the best
            sub = ref.sub_index
            pre = score_poses_batch(np.stack([T for _, T in seeds]), ref.cloud.points[sub], ref.cloud.normals[sub],
                                    q.image, tau=3.0 * ref.voxel, hull=ref.hull, query_points_cam=q.sub_points)
            keep = set(np.argsort(-pre, kind="stable")[: cfg.max_seeds].tolist())
            keep |= {i for i, (name, _) in enumerate(seeds) if self._spared_by_pre_score(name)}
            seeds = [seeds[i] for i in sorted(keep, key=lambda i: -pre[i])]
        scored = self._refine_and_score(ref, q, seeds, short)
        # round 2: the best few, plus their 180-degree turns and small rotations about the annotated
        # box's centre (about the partial cloud's centroid instead: tuning sets 76.7 / 78.1 -> 76.4 / 77.8 %)
        top = scored[: cfg.n_refine]
        seeds2: list[tuple[str, np.ndarray]] = [(name, T) for _, name, T, _ in top]
        for _, name, T, _ in top[: cfg.n_flip_seeds]:
            if cfg.try_flips:
                seeds2 += [(f"{name}+flip{k}", T @ F) for k, F in enumerate(ref.flips)]
            seeds2 += [(f"{name}+rot{k}", T @ P) for k, P in enumerate(_perturbations(ref.box_center, cfg.perturb_deg))]
        refined = self._refine_and_score(ref, q, seeds2, short)
        final = self._refine_and_score(ref, q, [(name, T) for _, name, T, _ in refined[:3]], cfg.icp_max_iteration, fine=True)
        t3 = time.perf_counter()
        # the best-ranked pose of all rounds, not just of the polished three: the polish can lower a
        # pose's rank below one an earlier round refined (tuning sets: the earlier pose was right and
        # the polished one wrong in 14 and 16 of 360 queries, the other way round in 3 and 6; ADD(-S)-0.1d
        # 70.8 -> 72.2 % and 73.1 -> 73.3 %; with the three before their polish as candidates too
        # 73.1 / 73.3 %)
        q.candidates = sorted(final + refined + scored, key=lambda x: -x[0])
        q.timings.update({"ransac_fpfh": t1 - t0, "seeds_other": t2 - t1, "refine_and_score": t3 - t2, "n_seeds": float(len(seeds) + len(seeds2))})
        return q.candidates[0][2], q.candidates[0][3]

    def _spared_by_pre_score(self, seed_name: str) -> bool:
        """Seeds refined whatever the cheap pre-score says: the SIFT seed (texture evidence, which
        the keypoint score checks and the cheap one cannot) and the box resting seeds (the cheap
        score has no colour and already chose them per face)."""
        return ((self.config.keep_sift_seed and seed_name == "sift")
                or (self.config.box_rest_protect and seed_name.startswith("box")))

    def _grid_seeds(self, ref: _ReferenceState, q: _QueryState) -> list[tuple[str, np.ndarray]]:
        """Exhaustive coarse search: a near-uniform rotation grid, each placed by a few
        translation-only ICP steps and ranked by the vectorised silhouette/free-space score.

        Feature matching finds nothing when the views share little texture or shape; the grid
        guarantees a seed within ~15 degrees of any rotation and the score picks plausible ones.
        """
        cfg = self.config
        if self._grid is None:
            self._grid = super_fibonacci_rotations(cfg.n_grid)
        Rs = self._grid
        sub = ref.sub_index
        Pr, Nr = ref.cloud.points[sub], ref.cloud.normals[sub]

        def place_and_score(R_chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            T = np.tile(np.eye(4), (len(R_chunk), 1, 1))
            T[:, :3, :3] = R_chunk
            T[:, :3, 3] = self._grid_translation_icp(ref, q, R_chunk, Pr[::GRID_ICP_STRIDE], Nr[::GRID_ICP_STRIDE])  # coarse placement
            return T, score_poses_batch(T, Pr, Nr, q.image, tau=1.5 * ref.voxel, hull=ref.hull, query_points_cam=q.sub_points)

        # numpy and the k-d tree release the GIL: two threads on 2 cores take the grid from 94 to
        # 58-63 ms per query (interleaved timing, tuning set); chunks are joined in order, so the
        # seeds are the same as in one thread
        if cfg.threads > 1:
            parts = list(_thread_pool(cfg.threads).map(place_and_score, np.array_split(Rs, cfg.threads)))
        else:
            parts = [place_and_score(Rs)]
        Ts = np.concatenate([T for T, _ in parts])
        scores = np.concatenate([sc for _, sc in parts])
        return [(f"grid{int(i)}", Ts[i]) for i in np.argsort(-scores, kind="stable")[: cfg.grid_keep]]

    def _box_seeds(self, ref: _ReferenceState, q: _QueryState, Ts: np.ndarray, plane: Plane, keep: int,
                   prefix: str) -> list[tuple[str, np.ndarray]]:
        """Of the (n, 4, 4) box poses ``Ts`` resting on ``plane`` (each face down, yaw sampled, see
        :func:`box_resting_hypotheses`): the best of each face and then the best overall by the
        cheap score with a support prior (``keep`` in all), each polished on the plane
        (:meth:`_slide_on_plane`), named ``prefix`` + hypothesis index: seeds for objects turned
        onto a side the reference never saw, where ICP has nothing to pull."""
        cfg = self.config
        sub = ref.sub_index
        Pr, Nr = ref.cloud.points[sub], ref.cloud.normals[sub]

        def score(T):
            return score_poses_batch(T, Pr, Nr, q.image, tau=1.5 * ref.voxel, hull=ref.hull, query_points_cam=q.sub_points,
                                     support_prior=cfg.box_rest_support_prior)

        sc = score(Ts)
        order = np.argsort(-sc, kind="stable")
        if cfg.box_rest_per_face > 0:
            # the best of every face first: the cheap score has no colour, so a flat box's unseen
            # face down (upside down) lost to its seen face glued onto the query's unseen one (tuning
            # set seed 7, gelatin box upside down: the truth among the 144 hypotheses within 0.1 d
            # in 9 of 11 queries, among the 8 kept in 1); with the best per face, 12 kept, the box
            # seeds exempt from the pre-score cut and the unseen-pose rank floor
            # (:data:`sinref_app.estimation.scoring.UNSEEN_RANK`): tuning sets 64.2 -> 65.3 % and
            # 66.7 -> 68.6 % ADD(-S)-0.1d (the seeds alone 65.0 / 67.2, the floor alone 64.7 / 66.7)
            face = box_face_down(Ts[order], plane)
            per_face = [int(i) for f in range(6) for i in order[face == f][: cfg.box_rest_per_face]]
            taken = set(per_face)
            rest = [int(i) for i in order if int(i) not in taken]
            best = np.array(sorted(per_face, key=lambda i: -sc[i]) + rest)[: max(keep, len(per_face))]
        else:
            best = order[:keep]
        Ts = self._slide_on_plane(ref, Ts[best], plane, score)
        return [(f"{prefix}{int(i)}", T) for i, T in zip(best, Ts)]

    def _slide_on_plane(self, ref: _ReferenceState, Ts: np.ndarray, plane: Plane, score, rounds: int = 4) -> np.ndarray:
        """Local search of (n, 4, 4) resting poses over the three in-plane degrees of freedom (yaw
        about the normal of ``plane`` through the box centre, shifts along it) by ``score``;
        steps start at half the yaw sampling and 0.05 d and halve each round."""
        n = plane.normal
        e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        yaw, shift = np.pi / max(self.config.box_rest_yaw, 1), 0.05 * ref.d
        Ts = Ts.copy()
        for _ in range(rounds):
            # a star (7 moves) rather than the 3x3x3 cube (27): a quarter of the poses to score per round
            moves = [(0.0, 0.0, 0.0), (-yaw, 0.0, 0.0), (yaw, 0.0, 0.0), (0.0, -shift, 0.0), (0.0, shift, 0.0),
                     (0.0, 0.0, -shift), (0.0, 0.0, shift)]
            Rm = rotvecs_to_R(np.array([n * dy for dy, _, _ in moves]))  # (k, 3, 3)
            dt = np.array([a * e1 + b * e2 for _, a, b in moves])  # (k, 3)
            c = Ts[:, :3, :3] @ ref.box_center + Ts[:, :3, 3]  # (n, 3) box centres, camera frame
            cand = np.tile(np.eye(4), (len(Ts), len(moves), 1, 1))
            cand[:, :, :3, :3] = np.einsum("kij,njl->nkil", Rm, Ts[:, :3, :3])
            cand[:, :, :3, 3] = (np.einsum("kij,nj->nki", Rm, Ts[:, :3, 3] - c) + c[:, None] + dt[None])
            s = score(cand.reshape(-1, 4, 4)).reshape(len(Ts), len(moves))
            Ts = cand[np.arange(len(Ts)), np.argmax(s, axis=1)]
            yaw, shift = yaw / 2, shift / 2
        return Ts

    @staticmethod
    def _grid_translation_icp(ref: _ReferenceState, q: _QueryState, Rs: np.ndarray, Pr: np.ndarray, Nr: np.ndarray) -> np.ndarray:
        """(n, 3) translations for the rotations ``Rs``: centroids aligned, then 3 translation-only
        ICP steps of the camera-facing points, point-to-plane plus an equally weighted
        point-to-point term (one 3x3 solve per rotation).

        The plane term matters: with a partial reference a nearest-neighbour mean shift alone
        slides along the surface and stalls a tenth of the object size off (tuning set seed 7,
        under the true rotation: median error 0.13 d mean shift, 0.05 d point-to-plane); the
        point term keeps flat views (one normal direction) well conditioned.
        """
        t = q.cloud.points.mean(axis=0)[None] - Rs @ ref.centroid_obj  # (n, 3)
        RP = np.einsum("nij,mj->nmi", Rs, Pr)
        RN = np.einsum("nij,mj->nmi", Rs, Nr)
        for _ in range(GRID_ICP_STEPS):
            P = RP + t[:, None]
            dd, nn = q.tree.query(P.reshape(-1, 3), k=1, distance_upper_bound=4 * ref.voxel)
            ok = np.isfinite(dd).reshape(P.shape[:2]) & (np.einsum("nmi,nmi->nm", RN, P) < 0)
            nn = np.where(np.isfinite(dd), nn, 0).reshape(P.shape[:2])
            nq = q.cloud.normals[nn] * ok[..., None]  # (n, m, 3), zero where no partner
            delta = (q.cloud.points[nn] - P) * ok[..., None]
            r = np.einsum("nmi,nmi->nm", nq, delta)
            # point-to-plane plus a little point-to-point (keeps flat views well conditioned)
            cnt = ok.sum(axis=1)[:, None, None]
            A = np.einsum("nmi,nmj->nij", nq, nq) + (GRID_P2P_WEIGHT * cnt + 1e-9) * np.eye(3)
            b = np.einsum("nmi,nm->ni", nq, r) + GRID_P2P_WEIGHT * delta.sum(axis=1)
            t = t + np.linalg.solve(A, b[..., None])[..., 0]
        return t

    def _refine_and_score(self, ref, q, seeds, iterations: int, fine: bool = False) -> list[tuple[float, str, np.ndarray, PoseScore]]:
        """ICP each seed, drop duplicates, score; best ``PoseScore.rank`` first. Box resting seeds
        (``box*``) are scored both as they are and after ICP (``box*-icp``)."""
        out: list[tuple[float, str, np.ndarray, PoseScore]] = []
        kept = np.zeros((len(seeds) * 2, 4, 4))  # the poses in ``out``, for the vectorised duplicate check
        refined = self._icp_batch(ref, q, np.stack([T for _, T in seeds]), iterations, fine) if seeds else []
        for (name, T0), T_icp in zip(seeds, refined):
            poses = [(name, T_icp)]
            if name.startswith("box") and "+" not in name and not name.endswith("-icp"):
                # a box resting pose stays a candidate as it is: where the views barely overlap ICP has
                # little to pull on and drags it off (tuning sets, low-overlap queries with a box seed
                # within 0.1 d: 37 -> 26 and 34 -> 29 after a short ICP)
                poses = [(name, T0), (f"{name}-icp", T_icp)]
            for pose_name, T in poses:
                if _near_any(T, kept[: len(out)], 3.0, 0.5 * ref.voxel):
                    continue
                s = self._score(ref, q, T)
                kept[len(out)] = T
                out.append((s.rank, pose_name, T, s))
        out.sort(key=lambda x: -x[0])
        return out

    # -- loop interface -------------------------------------------------------------------
    def correspond(self, ref: _ReferenceState, q: _QueryState, query_focal: np.ndarray, iteration: int) -> Correspondences:
        """Iteration 0: global alignment. Later: visibility-aware point-to-plane soft correspondences."""
        from scipy.spatial import cKDTree

        if iteration == 0:
            q.best, q.best_score = self.global_alignment(ref, q)
            T = q.best
            # express the query in the chosen object frame; the step below turns the hypothesis
            # into correspondences for the loop's weighted SVD
            query_focal = (q.cloud.points - T[:3, 3]) @ T[:3, :3]
            dist = 1.5 * ref.voxel
        else:
            # the current pose is the one that focalised the query (exact, from the two point sets)
            T = weighted_procrustes(query_focal, q.cloud.points)
            dist = (1.5 if iteration == 1 else 1.0) * ref.voxel
        # only reference points facing the query camera can correspond to query points
        cam_obj = -T[:3, :3].T @ T[:3, 3]
        facing = np.einsum("ij,ij->i", ref.cloud.normals, ref.cloud.points - cam_obj) < 0
        idx_ref = np.nonzero(facing)[0] if np.count_nonzero(facing) >= 6 else np.arange(len(ref.cloud.points))
        dd, nn_local = cKDTree(ref.cloud.points[idx_ref]).query(query_focal, k=1)
        nn = idx_ref[nn_local]
        r = ref.cloud.points[nn]
        n = ref.cloud.normals[nn]
        # foot point of the focalised query point on the reference tangent plane (point-to-plane)
        foot = query_focal - np.einsum("ij,ij->i", query_focal - r, n)[:, None] * n
        w = tukey_weights(dd, dist)
        c_q = chromaticity(q.cloud.colors)
        c_r = chromaticity(ref.cloud.colors[nn])
        w *= 0.25 + 0.75 * np.exp(-np.sum((c_q[:, :2] - c_r[:, :2]) ** 2, axis=1) / (2 * 0.06**2))
        return Correspondences(np.arange(len(query_focal)), foot, w, {"max_dist": dist})


def candidate_records(candidates: list, at_most: int) -> list[dict]:
    """The refined candidates of the global alignment, best rank first, as plain records for a
    re-ranker above this layer (the learned verifier): ``name`` (seed), ``rank``
    (:attr:`PoseScore.rank`), ``T_obj2cam`` (4x4 float64, metres, object -> query camera, after
    ICP, before the loop's WSVD refinement) and ``score`` (:class:`PoseScore`)."""
    return [{"name": name, "rank": float(rank), "T_obj2cam": np.array(T, dtype=np.float64), "score": sc}
            for rank, name, T, sc in candidates[:at_most]]


class GeometricEstimator:
    """Single-reference pose estimator from geometry + colour (no learning, no weights)."""

    name = "geometric"

    def __init__(self, config: GeometricConfig | None = None, cache_size: int = 32, name: str | None = None) -> None:
        self.config = config or GeometricConfig()
        if name:
            self.name = name  # a configuration benchmarked under its own name (an ablation)
        self._cache: OrderedDict[int, tuple[ReferenceRecord, GeometricBackend, CloudView]] = OrderedDict()
        self._cache_size = cache_size

    def _backend(self, reference: ReferenceRecord) -> tuple[GeometricBackend, CloudView]:
        """One backend per reference record, kept in a small LRU so repeated queries reuse its features."""
        key = id(reference)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is reference:
            self._cache.move_to_end(key)
            return hit[1], hit[2]
        pts, cols = reference.cloud_obj(min_points=1, erode_px=self.config.erode_px)
        view = CloudView(pts, cols, np.zeros((len(pts), 2), np.int64))
        backend = GeometricBackend(self.config, reference)
        self._cache[key] = (reference, backend, view)
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return backend, view

    def query_view(self, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray) -> CloudView:
        """The query as the loop sees it: the eroded mask's points (camera frame, metres, NaN depth
        read as missing) with their colours, plus the images the scorer checks against."""
        return masked_query_view(rgb, depth_m, intrinsics, mask, self.config.erode_px)

    def estimate(
        self,
        reference: ReferenceRecord,
        query_rgb: np.ndarray,
        query_depth_m: np.ndarray,
        intrinsics: CameraIntrinsics,
        query_mask: np.ndarray,
    ) -> PoseEstimate:
        t_start = time.perf_counter()
        validate_query(query_rgb, query_depth_m, intrinsics, query_mask)
        query_view = self.query_view(query_rgb, query_depth_m, intrinsics, query_mask)
        if len(query_view.points) < self.config.min_query_points:
            return PoseEstimate.none(f"query mask has only {len(query_view.points)} points with valid depth "
                                     f"(need {self.config.min_query_points})")
        backend, ref_view = self._backend(reference)
        result = run_sinref_loop(backend, ref_view, query_view, self.config.iterations)
        q_state: _QueryState | None = result.query_state
        timings = {f"{k}_s": v for k, v in result.timings.items()}
        if q_state is not None:
            timings.update({f"{k}_s": v for k, v in q_state.timings.items()})
        if q_state is None or (result.T_obj2cam is None and q_state.best is None):
            timings["total_s"] = time.perf_counter() - t_start
            return PoseEstimate.none(result.reason or "no pose found", timings)
        best = q_state.best_score
        if result.T_obj2cam is None:
            # the global alignment found a pose but the refinement had nothing to pull on (a pose
            # that turns the reference's seen side away leaves no query point near a reference
            # point): the hypothesis stands as it was chosen
            T, final = q_state.best, best
        else:
            T = result.T_obj2cam
            final = backend._score(backend.prepare_reference(ref_view), q_state, T)
            if best is not None and (best.score > final.score + REFINE_KEEP_MARGIN or best.rank > final.rank + REFINE_KEEP_MARGIN):
                # the WSVD refinement made the fit (or, for a pose nothing contradicts, its rank)
                # worse: too little overlap; keep the global alignment's (ICP-refined) hypothesis
                T, final = q_state.best, best
        timings["total_s"] = time.perf_counter() - t_start
        if final.score < self.config.min_score:
            return PoseEstimate.none(f"best pose scores {final.score:.2f} < min_score {self.config.min_score:.2f}", timings)
        return PoseEstimate(T, final.score, timings, "", {
            "score": final.as_dict(), "hypotheses": q_state.hypotheses[:8],
            "candidates": candidate_records(q_state.candidates, self.config.max_candidates)})
