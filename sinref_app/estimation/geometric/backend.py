"""The geometric alignment backend of the SinRef loop (:class:`GeometricBackend`).

Iteration 1 (global alignment): the seeds of :mod:`.seeds`, each refined by the batched ICP of
:mod:`.icp` and scored render-free (:meth:`GeometricBackend.score`) in two rounds and a final
polish; the best-ranked candidate of all rounds is the pose. Iterations 2..T (refine):
point-to-plane soft correspondences of the focalised query against the camera-facing reference
points, weighted by a robust kernel and by colour agreement, solved by the loop's weighted SVD.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from sinref_app.estimation import scoring
from sinref_app.estimation.appearance import blurred_rgb01, check_appearance_batch, reference_texture
from sinref_app.estimation.features import prepare_cloud
from sinref_app.estimation.geometric import precompute
from sinref_app.estimation.geometric import seeds as seeding
from sinref_app.estimation.geometric.config import GeometricConfig
from sinref_app.estimation.geometric.icp import icp_batch
from sinref_app.estimation.geometric.records import Candidate, Seed
from sinref_app.estimation.geometric.state import QueryState, ReferenceState, keypoint_matches
from sinref_app.estimation.keypoints import ASIFT_VIEWS, Keypoints3D, detect_keypoints_3d
from sinref_app.estimation.loop import CloudView, Correspondences
from sinref_app.estimation.scoring import (
    PoseScore, ReferenceHull, chromaticity, grow_mask, make_query_image, score_pose_batch, score_poses_batch,
)
from sinref_app.estimation.support_plane import fit_support_plane
from sinref_app.geometry.registration import tukey_weights, weighted_procrustes
from sinref_app.geometry.rotation_grid import super_fibonacci_rotations
from sinref_app.geometry.transforms import invert_T, rotation_errors_deg
from sinref_app.io.reference import ReferenceRecord


def _near_any(T: np.ndarray, Ts: np.ndarray, max_deg: float, max_shift: float) -> bool:
    """Whether the 4x4 pose ``T`` lies within ``max_deg`` degrees (geodesic) and ``max_shift``
    metres of any of the (n, 4, 4) poses ``Ts``."""
    if len(Ts) == 0:
        return False
    near_t = np.linalg.norm(Ts[:, :3, 3] - T[:3, 3], axis=1) < max_shift
    return bool(np.any(near_t & (rotation_errors_deg(Ts[:, :3, :3], T[:3, :3]) < max_deg)))


def _no_keypoints() -> Keypoints3D:
    return Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))


def _add_time(q: QueryState, key: str, seconds: float) -> None:
    """Accumulate ``seconds`` into the stage timing ``key`` of ``q`` (the stage profile)."""
    q.timings[key] = q.timings.get(key, 0.0) + seconds


class GeometricBackend:
    """:class:`sinref_app.estimation.loop.AlignmentBackend` built on FPFH, SIFT, RANSAC and ICP."""

    def __init__(self, config: GeometricConfig, reference: ReferenceRecord) -> None:
        self.config = config
        self.reference = reference
        self._ref_state: ReferenceState | None = None
        self._grid: np.ndarray | None = None

    # -- reference ------------------------------------------------------------------------
    def prepare_reference(self, reference_obj: CloudView) -> ReferenceState:
        """Downsample, features and keypoints of the focalised reference (cached: once per reference).

        Taken from the record's precomputed data when it holds this configuration's, computed from
        the view (``reference_obj``: the focalised reference cloud, object frame, metres) and kept
        in the record otherwise (:mod:`.precompute`); the same state either way."""
        if self._ref_state is not None:
            return self._ref_state
        cfg, ref = self.config, self.reference
        hull = ReferenceHull(ref.T_obj2cam, ref.depth_m, grow_mask(ref.mask, scoring.HULL_SILHOUETTE_MARGIN), ref.intrinsics,
                             np.asarray(ref.box_center_m, float), np.asarray(ref.box_size_m, float) / 2)
        fields = None
        group = precompute.stored_group(ref, cfg)
        if group is not None:
            try:
                fields = precompute.unpack(group)
            except (KeyError, ValueError, TypeError):
                fields = None  # a malformed cache: computed again below
        if fields is None:
            fields = self._compute_reference_fields(reference_obj)
        cloud = fields["cloud"]
        state = ReferenceState(
            cloud=cloud, keypoints=fields["keypoints"], d=fields["d"], voxel=fields["voxel"], R_ref=ref.T_obj2cam[:3, :3].copy(),
            centroid_obj=cloud.points.mean(axis=0), flips=seeding.reference_flips(cfg, cloud.points, hull.box_center),
            hull=hull if cfg.use_hull else None, box_center=hull.box_center, box_half=hull.box_half,
            up_obj=fields["up_obj"], origin_height=fields["origin_height"], texture=fields["texture"],
        )
        if group is None:  # kept in the record: the next save stores it, the next backend reuses it
            ref.precomputed[precompute.config_key(cfg)] = precompute.reference_arrays(state, ref.content_fingerprint())
        self._ref_state = state
        return state

    def _compute_reference_fields(self, reference_obj: CloudView) -> dict:
        """The reference side from the view: cloud + features, keypoints, support plane, texture."""
        cfg, ref = self.config, self.reference
        d = ref.diameter_m
        voxel = d / cfg.voxels_per_diameter
        T_cam2obj = invert_T(ref.T_obj2cam)
        viewpoint = T_cam2obj[:3, 3]  # reference camera centre in the object frame
        cloud = prepare_cloud(reference_obj.points, reference_obj.colors, voxel, viewpoint, cfg.color_feature_weight)
        kps = (detect_keypoints_3d(ref.rgb, ref.depth_m, ref.mask, ref.intrinsics, T_cam2obj,
                                   affine_views=ASIFT_VIEWS if cfg.use_affine_views else ())
               if cfg.use_keypoints else _no_keypoints())
        fields = {"cloud": cloud, "keypoints": kps, "d": d, "voxel": voxel, "up_obj": None, "origin_height": 0.0, "texture": None}
        if cfg.use_support_plane:
            plane = fit_support_plane(ref.depth_m, ref.mask, ref.intrinsics, d)
            if plane is not None:
                fields["up_obj"] = ref.T_obj2cam[:3, :3].T @ plane.normal
                fields["origin_height"] = float(plane.height(ref.T_obj2cam[:3, 3]))
        if cfg.use_appearance:
            fields["texture"] = reference_texture(ref.rgb, ref.depth_m, ref.mask, ref.intrinsics, ref.T_obj2cam)
        return fields

    # -- query ----------------------------------------------------------------------------
    def prepare_query(self, query_cam: CloudView) -> QueryState:
        """Downsample (at the reference's voxel size), features, keypoints and the scoring image."""
        from scipy.spatial import cKDTree

        cfg, ref_state = self.config, self._ref_state
        if ref_state is None or query_cam.depth_m is None or query_cam.rgb is None or query_cam.intrinsics is None:
            raise ValueError("prepare_reference must run first and the query view needs rgb, depth and intrinsics")
        t0 = time.perf_counter()
        cloud = prepare_cloud(query_cam.points, query_cam.colors, ref_state.voxel, np.zeros(3), cfg.color_feature_weight)
        t1 = time.perf_counter()
        kps = (detect_keypoints_3d(query_cam.rgb, query_cam.depth_m, query_cam.mask, query_cam.intrinsics)
               if cfg.use_keypoints else _no_keypoints())
        t2 = time.perf_counter()
        plane = None
        if cfg.use_support_plane:
            plane = fit_support_plane(query_cam.depth_m, query_cam.mask, query_cam.intrinsics, ref_state.d)
        image = make_query_image(query_cam.depth_m, query_cam.mask, query_cam.rgb, query_cam.intrinsics)
        rgb_blur = blurred_rgb01(query_cam.rgb, query_cam.mask) if cfg.use_appearance else None
        q = QueryState(cloud=cloud, keypoints=kps, image=image, plane=plane, tree=cKDTree(cloud.points), rgb_blur=rgb_blur)
        q.timings.update({"query_cloud": t1 - t0, "query_keypoints": t2 - t1, "query_image": time.perf_counter() - t2})
        return q

    # -- score ----------------------------------------------------------------------------
    def score(self, ref: ReferenceState, q: QueryState, T: np.ndarray) -> PoseScore:
        """The render-free score of the pose ``T`` (4x4 T_obj2cam, metres) of the reference ``ref``
        in the query ``q``: :func:`score_pose` weighed with the dense appearance check
        (:func:`sinref_app.estimation.appearance.check_appearance`: its factor, and its agreement
        in place of the chromaticity agreement where it is higher) and with the SIFT matches the
        pose maps onto each other: ``score x (1 + w f) / (1 + w)``, ``f`` = agreeing matches /
        ``keypoint_score_full`` (at most 1), ``w`` = ``keypoint_score_weight``; still in [0, 1].

        Matched texture is the one cue that tells a box's front from its back print and a can's
        label angle; a pose that lands many independent matches within 2 voxels is rarely wrong.
        """
        return self.score_batch(ref, q, np.asarray(T, dtype=np.float64)[None])[0]

    def score_batch(self, ref: ReferenceState, q: QueryState, Ts: np.ndarray) -> list[PoseScore]:
        """:meth:`score` of each (n, 4, 4) pose ``Ts`` at once (vectorised over the poses: one
        projection of the reference points, texture pixels and query points for all of them)."""
        cfg = self.config
        tau = 1.5 * ref.voxel
        Ts = np.asarray(Ts, dtype=np.float64).reshape(-1, 4, 4)
        if not len(Ts):
            return []
        apps = None
        if ref.texture is not None and q.rgb_blur is not None:
            apps = check_appearance_batch(Ts, ref.texture, q.rgb_blur, q.image.depth_m, q.image.mask, q.image.intrinsics, tau)
        scores = score_pose_batch(Ts, ref.cloud.points, ref.cloud.normals, ref.cloud.colors, q.image, tau=tau,
                                  color_sigma=cfg.score_color_sigma, hull=ref.hull, query_points_cam=q.cloud.points,
                                  appearances=apps)
        if cfg.keypoint_score_weight <= 0 or not cfg.use_keypoints:
            return scores
        trust = np.array([scoring.texture_trust(s.color) for s in scores])
        factor, k = self._keypoint_factor(ref, q, Ts, trust)
        return [dataclasses.replace(s, score=s.score * float(f), keypoint_inliers=int(n)) for s, f, n in zip(scores, factor, k)]

    def _keypoint_factor(self, ref: ReferenceState, q: QueryState, Ts: np.ndarray,
                         trust: float | np.ndarray = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """((n,) score factors ``(1 + w f) / (1 + w)``, (n,) agreeing match counts) for (n, 4, 4) poses;
        ``trust`` in [0, 1] (one, or one per pose) scales ``f`` (:func:`sinref_app.estimation.scoring.texture_trust`)."""
        cfg = self.config
        P_ref, P_q = keypoint_matches(ref, q)
        k = np.zeros(len(Ts), np.int64)
        if len(P_ref):
            posed = P_ref @ Ts[:, :3, :3].transpose(0, 2, 1) + Ts[:, None, :3, 3]
            k = np.count_nonzero(np.linalg.norm(posed - P_q[None], axis=2) < 2 * ref.voxel, axis=1)
        w = cfg.keypoint_score_weight
        return (1.0 + w * trust * np.minimum(k, cfg.keypoint_score_full) / cfg.keypoint_score_full) / (1.0 + w), k

    # -- global alignment -----------------------------------------------------------------
    def _refine_and_score(self, ref: ReferenceState, q: QueryState, seeds: list[Seed], iterations: int,
                          fine: bool = False) -> list[Candidate]:
        """ICP each seed, drop duplicates, score; best ``PoseScore.rank`` first. Box resting seeds
        (:attr:`Seed.kept_unrefined`) are scored both as they are and after ICP (their ``refined``
        twin, ``box*-icp``)."""
        kept_seeds: list[Seed] = []
        kept = np.zeros((len(seeds) * 2, 4, 4))  # the poses kept, for the vectorised duplicate check
        t0 = time.perf_counter()
        refined = icp_batch(self.config, ref, q, np.stack([s.T_obj2cam for s in seeds]), iterations, fine) if seeds else []
        t1 = time.perf_counter()
        for seed, T_icp in zip(seeds, refined):
            poses = [(seed, T_icp)]
            if seed.kept_unrefined:
                # a box resting pose stays a candidate as it is: where the views barely overlap ICP
                # has little to pull on and drags it off (docs/geometric-tuning.md)
                poses = [(seed, seed.T_obj2cam), (dataclasses.replace(seed, refined=True), T_icp)]
            for pose_seed, T in poses:
                # the duplicate check looks at poses only, so it runs first and the kept poses are
                # scored together in one vectorised call
                if _near_any(T, kept[: len(kept_seeds)], 3.0, 0.5 * ref.voxel):
                    continue
                kept[len(kept_seeds)] = T
                kept_seeds.append(pose_seed)
        Ts = kept[: len(kept_seeds)].copy()
        out = [Candidate(seed=sd, rank=s.rank, T_obj2cam=T, score=s)
               for sd, T, s in zip(kept_seeds, Ts, self.score_batch(ref, q, Ts))]
        out.sort(key=lambda c: -c.rank)
        _add_time(q, "icp", t1 - t0)
        _add_time(q, "scoring", time.perf_counter() - t1)
        return out

    def global_alignment(self, ref: ReferenceState, q: QueryState) -> tuple[np.ndarray, PoseScore]:
        """Generate seeds, refine and score them in two rounds, return the best pose and its score;
        all candidates, best rank first, stay in ``q.candidates``."""
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)  # same input, same pose
        t0 = time.perf_counter()
        seeds = [seeding.prior_seed(ref, q)] + seeding.fpfh_seeds(cfg, ref, q, rng)
        t1 = time.perf_counter()
        if cfg.use_keypoints:
            seeds += seeding.sift_seed(cfg, ref, q, rng)
        t_sift = time.perf_counter()
        seeds += seeding.rest_seeds(cfg, ref, q)
        seeds += seeding.box_pose_seeds(cfg, ref, q)
        t_box = time.perf_counter()
        if cfg.n_grid > 0:
            if self._grid is None:
                self._grid = super_fibonacci_rotations(cfg.n_grid)
            seeds += seeding.grid_seeds(cfg, ref, q, self._grid)
        t2 = time.perf_counter()
        q.timings.update({"seeds_fpfh": t1 - t0, "seeds_sift": t_sift - t1, "seeds_rest_box": t_box - t_sift,
                          "seeds_grid": t2 - t_box})
        short = max(4, cfg.icp_max_iteration // 3)
        if cfg.max_seeds and len(seeds) > cfg.max_seeds:
            # rank the unrefined seeds with the cheap vectorised score and refine only the best
            sub = ref.sub_index
            pre = score_poses_batch(np.stack([s.T_obj2cam for s in seeds]), ref.cloud.points[sub], ref.cloud.normals[sub],
                                    q.image, tau=3.0 * ref.voxel, hull=ref.hull, query_points_cam=q.sub_points)
            keep = set(np.argsort(-pre, kind="stable")[: cfg.max_seeds].tolist())
            keep |= {i for i, seed in enumerate(seeds) if seeding.spared_by_pre_score(cfg, seed)}
            seeds = [seeds[i] for i in sorted(keep, key=lambda i: -pre[i])]
        q.timings["pre_score"] = time.perf_counter() - t2
        scored = self._refine_and_score(ref, q, seeds, short)
        # round 2: the best few, plus their 180-degree turns and small rotations about the
        # annotated box's centre
        top = scored[: cfg.n_refine]
        seeds2 = [c.as_seed() for c in top]
        for c in top[: cfg.n_flip_seeds]:
            seeds2 += seeding.turn_seeds(cfg, ref, c.as_seed())
        refined = self._refine_and_score(ref, q, seeds2, short)
        final = self._refine_and_score(ref, q, [c.as_seed() for c in refined[:3]], cfg.icp_max_iteration, fine=True)
        t3 = time.perf_counter()
        # the best-ranked pose of all rounds, not just of the polished three: the polish can lower
        # a pose's rank below one an earlier round refined (docs/geometric-tuning.md)
        q.candidates = sorted(final + refined + scored, key=lambda c: -c.rank)
        q.timings.update({"ransac_fpfh": t1 - t0, "seeds_other": t2 - t1, "refine_and_score": t3 - t2,
                          "n_seeds": float(len(seeds) + len(seeds2))})
        # what the rounds spend outside ICP and scoring (candidate bookkeeping, turn seeds)
        q.timings["rounds_other"] = t3 - t2 - q.timings.get("pre_score", 0.0) - q.timings["icp"] - q.timings["scoring"]
        return q.candidates[0].T_obj2cam, q.candidates[0].score

    # -- loop interface -------------------------------------------------------------------
    def correspond(self, ref: ReferenceState, q: QueryState, query_focal: np.ndarray, iteration: int) -> Correspondences:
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
