"""Seed poses of the global alignment (each a 4x4 ``T_obj2cam``, object -> query camera, metres).

Round 1: the reference rotation at the query centroid (``prior``), colour-augmented FPFH matches
+ 3-point RANSAC with and without the mutual filter (``fpfh-mutual``, ``fpfh``), SIFT matches +
RANSAC (``sift``), the reference face down on the query's support plane (``rest<yaw deg>``), the
annotated box on each face on the plane (``box<i>``) or behind the query's seen face
(``boxface<i>``), and a rotation grid (``grid<i>``). Round 2: 180-degree turns and small
rotations of the best candidates (``<name>+flip<k>``, ``<name>+rot<k>``). Every generator returns
typed :class:`~.records.Seed` records (kind, index, pose, parent); the names are their
:attr:`~.records.Seed.name`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from sinref_app.estimation.geometric.config import GRID_ICP_STRIDE, GeometricConfig
from sinref_app.estimation.geometric.icp import grid_translation_icp
from sinref_app.estimation.geometric.records import BOX_KINDS, Seed, SeedKind
from sinref_app.estimation.geometric.state import QueryState, ReferenceState, feature_pairs, keypoint_matches
from sinref_app.estimation.scoring import score_poses_batch
from sinref_app.estimation.support_plane import (
    Plane, box_face_down, box_face_hypotheses, box_resting_hypotheses, fit_visible_face, resting_pose_hypotheses,
    seen_face_support,
)
from sinref_app.geometry.registration import ransac_rigid
from sinref_app.geometry.transforms import make_T, rotvec_to_R, rotvecs_to_R

_POOLS: dict[int, ThreadPoolExecutor] = {}


def _thread_pool(n: int) -> ThreadPoolExecutor:
    """A process-wide pool of ``n`` worker threads (created once, shared by every estimator)."""
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="sinref-grid")
    return _POOLS[n]


# -- turns of the object about its own axes (T_obj2obj) ---------------------------------------
def _turns(center: np.ndarray, rotvecs: np.ndarray) -> list[np.ndarray]:
    """T_obj2obj rotations by each rotation vector (radians, object frame) about ``center``."""
    out = []
    for rv in rotvecs:
        R = rotvec_to_R(rv)
        out.append(make_T(R, center - R @ center))
    return out


def perturbations(center: np.ndarray, angle_deg: float) -> list[np.ndarray]:
    """T_obj2obj rotations by +-angle about the object axes through ``center`` (local search seeds)."""
    a = np.radians(angle_deg)
    return _turns(center, [axis * sign * a for axis in np.eye(3) for sign in (1.0, -1.0)])


def box_flips(center: np.ndarray) -> list[np.ndarray]:
    """T_obj2obj 180-degree turns about the object (= annotated box) axes through the box centre:
    the box's twins, which keep its footprint and extent."""
    return _turns(center, np.eye(3) * np.pi)


def principal_flips(points: np.ndarray) -> list[np.ndarray]:
    """T_obj2obj 180-degree turns about the principal axes of ``points`` through their centroid."""
    c = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - c, full_matrices=False)
    return _turns(c, Vt * np.pi)


def reference_flips(cfg: GeometricConfig, points_obj: np.ndarray, box_center_obj: np.ndarray) -> list[np.ndarray]:
    """The round-2 turns (T_obj2obj) :attr:`GeometricConfig.flip_axes` asks for: about the
    principal axes of ``points_obj`` and / or the annotated box's axes through
    ``box_center_obj`` (object frame, metres)."""
    axes = cfg.flip_axes
    principal = principal_flips(points_obj) if axes in ("principal", "both") else []
    box = box_flips(box_center_obj) if axes in ("box", "both") else []
    return principal + box


# -- round 1 ----------------------------------------------------------------------------------
def prior_seed(ref: ReferenceState, q: QueryState) -> Seed:
    """The reference rotation placed at the query centroid (the "same orientation" prior)."""
    c_q = q.cloud.points.mean(axis=0)
    return Seed(SeedKind.PRIOR, make_T(ref.R_ref, c_q - ref.R_ref @ ref.centroid_obj))


def fpfh_seeds(cfg: GeometricConfig, ref: ReferenceState, q: QueryState, rng: np.random.Generator) -> list[Seed]:
    """FPFH + RANSAC poses, ``cfg.ransac_restarts`` times with and then without the mutual filter."""
    seeds = []
    for _ in range(cfg.ransac_restarts):
        for mutual in (True, False):
            pairs = feature_pairs(ref, q)[0 if mutual else 1]
            if len(pairs) < 3:
                continue
            T, inl = ransac_rigid(ref.cloud.points[pairs[:, 0]], q.cloud.points[pairs[:, 1]], 1.5 * ref.voxel, rng,
                                  cfg.ransac_hypotheses)
            if T is not None and inl.sum() >= 4:
                seeds.append(Seed(SeedKind.FPFH_MUTUAL if mutual else SeedKind.FPFH, T))
    return seeds


def sift_seed(cfg: GeometricConfig, ref: ReferenceState, q: QueryState, rng: np.random.Generator) -> list[Seed]:
    """The SIFT matches + RANSAC pose (none, or one)."""
    P_ref, P_q = keypoint_matches(ref, q)
    if len(P_ref) < 4:
        return []
    T, inl = ransac_rigid(P_ref, P_q, 1.5 * ref.voxel, rng, cfg.keypoint_ransac_hypotheses)
    return [Seed(SeedKind.SIFT, T)] if T is not None and inl.sum() >= 4 else []


def rest_seeds(cfg: GeometricConfig, ref: ReferenceState, q: QueryState) -> list[Seed]:
    """The object on the query's support plane with the reference's face down, ``cfg.n_yaw`` yaws
    (named by the yaw in whole degrees); none without both support planes."""
    if q.plane is None or ref.up_obj is None:
        return []
    c_q = q.cloud.points.mean(axis=0)
    hyps = resting_pose_hypotheses(ref.up_obj, ref.origin_height, ref.centroid_obj, q.plane, c_q, cfg.n_yaw)
    return [Seed(SeedKind.REST, T, index=k * 360 // cfg.n_yaw) for k, T in enumerate(hyps)]


def box_pose_seeds(cfg: GeometricConfig, ref: ReferenceState, q: QueryState) -> list[Seed]:
    """The annotated box on each of its faces on the query plane (``box``) and behind the query's
    seen face (``boxface``: a box stacked, leaning or with no table in view), yaw sampled."""
    seeds: list[Seed] = []
    if cfg.box_rest_yaw <= 0:
        return seeds
    if q.plane is not None and cfg.box_rest_keep > 0:
        Ts = box_resting_hypotheses(ref.box_center, ref.box_half, q.plane, q.cloud.points, cfg.box_rest_yaw)
        seeds += box_seeds(cfg, ref, q, np.stack(Ts), q.plane, cfg.box_rest_keep, SeedKind.BOX)
    face = fit_visible_face(q.cloud.points, ref.d) if cfg.box_face_keep > 0 else None
    if face is not None:
        Ts = box_face_hypotheses(ref.box_center, ref.box_half, face, q.cloud.points, cfg.box_rest_yaw)
        seeds += box_seeds(cfg, ref, q, np.stack(Ts), seen_face_support(face), cfg.box_face_keep, SeedKind.BOXFACE)
    return seeds


def box_seeds(cfg: GeometricConfig, ref: ReferenceState, q: QueryState, Ts: np.ndarray, plane: Plane, keep: int,
              kind: SeedKind) -> list[Seed]:
    """Of the (n, 4, 4) box poses ``Ts`` resting on ``plane`` (each face down, yaw sampled, see
    :func:`box_resting_hypotheses`): the best of each face and then the best overall by the
    cheap score with a support prior (``keep`` in all), each polished on the plane
    (:func:`slide_on_plane`), as ``kind`` seeds (BOX or BOXFACE) indexed by hypothesis: for objects turned
    onto a side the reference never saw, where ICP has nothing to pull."""
    sub = ref.sub_index
    Pr, Nr = ref.cloud.points[sub], ref.cloud.normals[sub]

    def score(T):
        return score_poses_batch(T, Pr, Nr, q.image, tau=1.5 * ref.voxel, hull=ref.hull, query_points_cam=q.sub_points,
                                 support_prior=cfg.box_rest_support_prior)

    sc = score(Ts)
    order = np.argsort(-sc, kind="stable")
    if cfg.box_rest_per_face > 0:
        # the best of every face first: the cheap score has no colour, so a flat box's unseen face
        # down lost to its seen face glued onto the query's unseen one (docs/geometric-tuning.md)
        face = box_face_down(Ts[order], plane)
        per_face = [int(i) for f in range(6) for i in order[face == f][: cfg.box_rest_per_face]]
        taken = set(per_face)
        rest = [int(i) for i in order if int(i) not in taken]
        best = np.array(sorted(per_face, key=lambda i: -sc[i]) + rest)[: max(keep, len(per_face))]
    else:
        best = order[:keep]
    Ts = slide_on_plane(cfg, ref, Ts[best], plane, score)
    return [Seed(kind, T, index=int(i)) for i, T in zip(best, Ts)]


def slide_on_plane(cfg: GeometricConfig, ref: ReferenceState, Ts: np.ndarray, plane: Plane, score,
                   rounds: int = 4) -> np.ndarray:
    """Local search of (n, 4, 4) resting poses over the three in-plane degrees of freedom (yaw
    about the normal of ``plane`` through the box centre, shifts along it) by ``score``;
    steps start at half the yaw sampling and 0.05 d and halve each round."""
    n = plane.normal
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    yaw, shift = np.pi / max(cfg.box_rest_yaw, 1), 0.05 * ref.d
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


def grid_seeds(cfg: GeometricConfig, ref: ReferenceState, q: QueryState, Rs: np.ndarray) -> list[Seed]:
    """Exhaustive coarse search: the (n, 3, 3) near-uniform rotation grid ``Rs``, each placed by a
    few translation-only ICP steps and ranked by the vectorised silhouette/free-space score; the
    best ``cfg.grid_keep``, indexed by grid rotation.

    Feature matching finds nothing when the views share little texture or shape; the grid
    guarantees a seed within ~15 degrees of any rotation and the score picks plausible ones.
    """
    sub = ref.sub_index
    Pr, Nr = ref.cloud.points[sub], ref.cloud.normals[sub]

    def place_and_score(R_chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = np.tile(np.eye(4), (len(R_chunk), 1, 1))
        T[:, :3, :3] = R_chunk
        T[:, :3, 3] = grid_translation_icp(ref, q, R_chunk, Pr[::GRID_ICP_STRIDE], Nr[::GRID_ICP_STRIDE])  # coarse placement
        return T, score_poses_batch(T, Pr, Nr, q.image, tau=1.5 * ref.voxel, hull=ref.hull, query_points_cam=q.sub_points)

    # numpy and the k-d tree release the GIL, so threads share the work; chunks are joined in
    # order, so the seeds are those of one thread
    if cfg.threads > 1:
        parts = list(_thread_pool(cfg.threads).map(place_and_score, np.array_split(Rs, cfg.threads)))
    else:
        parts = [place_and_score(Rs)]
    Ts = np.concatenate([T for T, _ in parts])
    scores = np.concatenate([sc for _, sc in parts])
    return [Seed(SeedKind.GRID, Ts[i], index=int(i)) for i in np.argsort(-scores, kind="stable")[: cfg.grid_keep]]


def spared_by_pre_score(cfg: GeometricConfig, seed: Seed) -> bool:
    """Seeds refined whatever the cheap pre-score says: the SIFT seed (texture evidence, which
    the keypoint score checks and the cheap one cannot) and the box resting seeds (the cheap
    score has no colour and already chose them per face)."""
    return ((cfg.keep_sift_seed and seed.kind is SeedKind.SIFT)
            or (cfg.box_rest_protect and seed.kind in BOX_KINDS))


# -- round 2 ----------------------------------------------------------------------------------
def turn_seeds(cfg: GeometricConfig, ref: ReferenceState, parent: Seed) -> list[Seed]:
    """Round-2 seeds around the candidate seed ``parent`` (at the candidate's pose): its 180-degree
    turns (``FLIP``, when ``cfg.try_flips``) and its small rotations about the box centre (``ROT``)."""
    T = parent.T_obj2cam
    seeds = [Seed(SeedKind.FLIP, T @ F, index=k, parent=parent) for k, F in enumerate(ref.flips)] if cfg.try_flips else []
    return seeds + [Seed(SeedKind.ROT, T @ P, index=k, parent=parent)
                    for k, P in enumerate(perturbations(ref.box_center, cfg.perturb_deg))]
