"""Batched visibility-aware robust ICP of the reference onto the query, and the grid search's
translation-only ICP.

All poses are 4x4 ``T_obj2cam`` (object -> query camera, metres); distances scale with the
reference voxel. Why the plane solver and why the defaults: ``docs/geometric-tuning.md``.
"""

from __future__ import annotations

import numpy as np

from sinref_app.estimation.geometric.config import GRID_ICP_STEPS, GRID_P2P_WEIGHT, GeometricConfig
from sinref_app.estimation.geometric.state import QueryState, ReferenceState, keypoint_matches
from sinref_app.estimation.scoring import facing_dots
from sinref_app.geometry.registration import point_to_plane_steps, tukey_weights, weighted_procrustes


def icp(cfg: GeometricConfig, ref: ReferenceState, q: QueryState, T: np.ndarray, iterations: int | None = None,
        fine: bool = False) -> np.ndarray:
    """Visibility-aware robust ICP of one seed ``T`` (see :func:`icp_batch`)."""
    return icp_batch(cfg, ref, q, T[None], iterations, fine)[0]


def icp_batch(cfg: GeometricConfig, ref: ReferenceState, q: QueryState, Ts: np.ndarray, iterations: int | None = None,
              fine: bool = False) -> np.ndarray:
    """Refine (n, 4, 4) seeds ``Ts`` side by side; returns the (n, 4, 4) refined poses.

    Only reference points whose normals face the query camera under the current pose take part
    (the reference's far side has no counterpart in the query and would drag a correct pose away
    when the views overlap little). Each step is a Gauss-Newton point-to-plane solve
    (:func:`point_to_plane_steps`, ``icp_solver="plane"``) with the SIFT matches the current pose
    agrees with as point-to-point anchors (they hold what sliding leaves free, a can's turn);
    ``icp_solver="foot"`` is the older Procrustes onto tangent-plane feet. The correspondence
    distance goes from 3 voxels to 1.5 (to 1 for the ``fine`` polish), ``iterations`` defaults to
    ``cfg.icp_max_iteration``.

    Each iteration poses all running seeds, queries the KD-tree once and solves all their steps
    in one vectorised call; a seed stops on its own (converged, or fewer than 6 partners: then it
    stays as it is) where it would alone, so the poses are those of one seed at a time up to
    rounding (tested).
    """
    Ts = np.array(Ts, dtype=np.float64).reshape(-1, 4, 4)
    tree = q.tree
    Pq, Nq = q.cloud.points, q.cloud.normals
    Pr, Nr = ref.cloud.points, ref.cloud.normals
    n_it = cfg.icp_max_iteration if iterations is None else iterations
    plane = cfg.icp_solver == "plane"
    kp_ref, kp_q = (keypoint_matches(ref, q) if plane and cfg.use_keypoints and cfg.icp_keypoint_weight > 0
                    else (np.zeros((0, 3)), np.zeros((0, 3))))
    running = np.arange(len(Ts))
    for it in range(n_it):
        if not len(running):
            break
        # coarse-to-fine correspondence distance: 3 voxels, then 1.5 (then 1 for the final polish)
        dist = (3.0 if it < n_it // 2 else (1.0 if fine and it >= 3 * n_it // 4 else 1.5)) * ref.voxel
        R, t = Ts[running, :3, :3], Ts[running, :3, 3]
        Rt = R.transpose(0, 2, 1)
        # batched matmul rather than einsum (no BLAS path there; ~10x slower for these shapes)
        P = Pr @ Rt + t[:, None]  # (b, N, 3) posed reference, camera frame
        facing = facing_dots(Ts[running], Pr, Nr) < 0.2 * np.linalg.norm(P, axis=2)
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
                posed = kp_ref @ R.transpose(0, 2, 1) + t[:, None]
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


def grid_translation_icp(ref: ReferenceState, q: QueryState, Rs: np.ndarray, Pr: np.ndarray, Nr: np.ndarray) -> np.ndarray:
    """(n, 3) translations (camera frame, metres) for the (n, 3, 3) rotations ``Rs``: centroids
    aligned, then :data:`GRID_ICP_STEPS` translation-only ICP steps of the camera-facing points
    ``Pr`` (normals ``Nr``, object frame), point-to-plane plus a :data:`GRID_P2P_WEIGHT`
    point-to-point term (one 3x3 solve per rotation).

    The plane term matters: with a partial reference a nearest-neighbour mean shift alone slides
    along the surface and stalls a tenth of the object size off; the point term keeps flat views
    (one normal direction) well conditioned.
    """
    t = q.cloud.points.mean(axis=0)[None] - Rs @ ref.centroid_obj  # (n, 3)
    RP = Pr @ Rs.transpose(0, 2, 1)  # (n, m, 3)
    RN = Nr @ Rs.transpose(0, 2, 1)
    for _ in range(GRID_ICP_STEPS):
        P = RP + t[:, None]
        # only camera-facing points take part, so only they are looked up (the k-d tree query is
        # most of this function's time); the others get no partner, as before
        facing = np.einsum("nmi,nmi->nm", RN, P) < 0
        dd = np.full(P.shape[:2], np.inf)
        nn = np.zeros(P.shape[:2], np.int64)
        dd[facing], nn[facing] = q.tree.query(P[facing], k=1, distance_upper_bound=4 * ref.voxel)
        ok = np.isfinite(dd) & facing
        nn = np.where(np.isfinite(dd), nn, 0)
        nq = q.cloud.normals[nn] * ok[..., None]  # (n, m, 3), zero where no partner
        delta = (q.cloud.points[nn] - P) * ok[..., None]
        r = np.einsum("nmi,nmi->nm", nq, delta)
        # point-to-plane plus a little point-to-point (keeps flat views well conditioned)
        cnt = ok.sum(axis=1)[:, None, None]
        A = nq.transpose(0, 2, 1) @ nq + (GRID_P2P_WEIGHT * cnt + 1e-9) * np.eye(3)
        b = (nq.transpose(0, 2, 1) @ r[..., None])[..., 0] + GRID_P2P_WEIGHT * delta.sum(axis=1)
        t = t + np.linalg.solve(A, b[..., None])[..., 0]
    return t
