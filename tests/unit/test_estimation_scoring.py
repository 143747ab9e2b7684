"""Render-free pose scoring and the rotation grid used for exhaustive seeds."""

import numpy as np
import pytest

from sinref_app.estimation.scoring import (
    ReferenceHull, hull_violations_batch, make_query_image, score_pose, score_poses_batch, view_prior,
)
from sinref_app.geometry import CameraIntrinsics, make_T, rotation_error_deg, rotvec_to_R
from sinref_app.geometry.camera import masked_point_cloud
from sinref_app.geometry.rotation_grid import super_fibonacci_rotations

K = CameraIntrinsics(500.0, 500.0, 160.0, 120.0, 320, 240)


def _box_scene():
    """A 10 x 6 x 4 cm box 0.5 m in front of the camera: its depth image, mask and model surface."""
    rng = np.random.default_rng(0)
    half = np.array([0.05, 0.03, 0.02])
    pts, nrm = [], []
    for axis in range(3):
        for sign in (-1, 1):
            p = rng.uniform(-half, half, size=(300, 3))
            p[:, axis] = sign * half[axis]
            n = np.zeros((300, 3))
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    P, N = np.concatenate(pts), np.concatenate(nrm)
    T_gt = make_T(rotvec_to_R([0.3, -0.4, 0.2]), [0.0, 0.0, 0.5])
    # rasterise the box by ray casting against its 6 faces
    v, u = np.mgrid[0:240, 0:320]
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], axis=-1)
    R, t = T_gt[:3, :3], T_gt[:3, 3]
    o = -R.T @ t  # camera centre in the box frame
    d = rays @ R  # ray directions in the box frame
    depth = np.full((240, 320), np.inf)
    for axis in range(3):
        for sign in (-1, 1):
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (sign * half[axis] - o[axis]) / d[..., axis]
            hit = o + s[..., None] * d
            other = [a for a in range(3) if a != axis]
            ok = (s > 0) & np.all(np.abs(hit[..., other]) <= half[other], axis=-1)
            depth = np.where(ok & (s < depth), s, depth)
    mask = np.isfinite(depth)
    depth = np.where(mask, depth, 0.8)  # a wall behind the box
    rgb = np.full((240, 320, 3), 128, np.uint8)
    q = make_query_image(depth, mask, rgb, K)
    return P, N, T_gt, q


def test_reference_hull_accepts_the_true_pose_and_rejects_shifted_and_rotated_ones():
    P, N, T_gt, q = _box_scene()
    half = np.abs(P).max(axis=0)
    # the reference is the same view: its depth, mask and pose; the query points are what it sees
    hull = ReferenceHull(T_gt, q.depth_m, q.mask, K, np.zeros(3), half)
    Q = masked_point_cloud(q.depth_m, q.mask, K).points[::7]  # what the query sees: camera frame, metres
    shifted = T_gt.copy()
    shifted[2, 3] -= 0.03  # towards the camera: the points end up behind the box's far side
    rotated = T_gt @ make_T(rotvec_to_R([0, 0, np.pi / 2]), [0, 0, 0])  # 10 x 6 cm footprint turned
    v_gt, v_shift, v_rot = hull_violations_batch(np.stack([T_gt, shifted, rotated]), Q, hull, tau=0.004)
    assert v_gt <= 0.02 * len(Q)
    assert v_shift > 0.15 * len(Q) and v_rot > 0.15 * len(Q), (v_shift, v_rot, len(Q))
    # and the single-pose score counts them
    cols = np.full((len(P), 3), 128 / 255)
    s_gt = score_pose(T_gt, P, N, cols, q, 0.004, hull=hull, query_points_cam=Q)
    s_rot = score_pose(rotated, P, N, cols, q, 0.004, hull=hull, query_points_cam=Q)
    assert s_gt.hull_violations == v_gt and s_rot.hull_violations == v_rot and s_gt.n_query == len(Q)
    assert s_gt.score > s_rot.score


def test_score_prefers_the_true_pose_over_shifted_and_rotated_ones():
    P, N, T_gt, q = _box_scene()
    cols = np.full((len(P), 3), 128 / 255)
    tau = 0.005
    s_gt = score_pose(T_gt, P, N, cols, q, tau)
    shifted = T_gt.copy()
    shifted[0, 3] += 0.03
    s_shift = score_pose(shifted, P, N, cols, q, tau)
    rotated = T_gt @ make_T(rotvec_to_R([0, 0, np.pi / 2]), [0, 0, 0])
    s_rot = score_pose(rotated, P, N, cols, q, tau)
    assert s_gt.score > 0.8 and s_gt.violations < 0.05 * len(P)
    assert s_gt.score > s_shift.score + 0.3 and s_gt.score > s_rot.score + 0.2
    # the batched ranking agrees with the single-pose score on which pose is best
    batch = score_poses_batch(np.stack([T_gt, shifted, rotated]), P, N, q, tau)
    assert np.argmax(batch) == 0 and batch[0] > 0.8


def test_rotation_grid_is_deterministic_and_covers_so3():
    A = super_fibonacci_rotations(600)
    np.testing.assert_array_equal(A, super_fibonacci_rotations(600))
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", A, A), np.tile(np.eye(3), (600, 1, 1)), atol=1e-9)
    rng = np.random.default_rng(1)
    from sinref_app.geometry import random_rotation

    # every random rotation has a grid rotation within 25 degrees
    worst = max(min(rotation_error_deg(R, G) for G in A[::1]) for R in (random_rotation(rng) for _ in range(30)))
    assert worst < 25.0


def test_view_prior_ranks_poses_that_turn_the_whole_reference_to_the_camera_lower():
    P, N, T_gt, q = _box_scene()
    # a single reference sees part of the object: the faces turned to the camera, and one more
    cam_obj = -T_gt[:3, :3].T @ T_gt[:3, 3]
    part = (np.einsum("ij,ij->i", N, P - cam_obj) < 0) | (N[:, 0] > 0.5)
    P, N = P[part], N[part]
    cols = np.full((len(P), 3), 128 / 255)
    s = score_pose(T_gt, P, N, cols, q, 0.005)
    assert s.view_prior == pytest.approx(view_prior(s.expected, len(P)))
    assert s.rank == pytest.approx(s.score * s.view_prior) and s.rank <= s.score
    # turned away from the camera: fewer reference points face it, a higher prior
    away = T_gt @ make_T(rotvec_to_R([np.pi, 0, 0]), [0, 0, 0])
    s_away = score_pose(away, P, N, cols, q, 0.005)
    assert s_away.expected < s.expected and s_away.view_prior > s.view_prior
    assert view_prior(0, 100) == 1.0 and view_prior(100, 100) == pytest.approx(0.4)
    assert "view_prior" in s.as_dict()


def test_points_beyond_the_image_border_are_unknown_not_violations():
    P, N, T_gt, q = _box_scene()
    cols = np.full((len(P), 3), 128 / 255)
    tau = 0.005
    full = score_pose(T_gt, P, N, cols, q, tau)
    # the same view with the right third of the image cut off (the object crosses the border)
    w = 2 * K.width // 3
    Kc = CameraIntrinsics(K.fx, K.fy, K.cx, K.cy, w, K.height)
    qc = make_query_image(q.depth_m[:, :w], q.mask[:, :w], (q.rgb01[:, :w] * 255).astype(np.uint8), Kc)
    assert q.mask[:, w:].any() and qc.mask.any()
    cut = score_pose(T_gt, P, N, cols, qc, tau)
    assert cut.violations <= full.violations + 0.01 * len(P)
    assert cut.score > 0.8
    batch = score_poses_batch(T_gt[None], P, N, qc, tau)
    assert batch[0] > 0.8


def test_agreeing_texture_matches_lift_the_view_prior():
    """A pose that maps many texture matches onto each other sees the reference's own side: the
    view prior no longer holds it back; without matches the rank is score x prior."""
    import dataclasses

    from sinref_app.estimation import scoring
    from sinref_app.estimation.scoring import PoseScore

    s = PoseScore(score=0.8, support=300, violations=0, expected=400, color=0.7, n_points=400, view_prior=0.4)
    assert s.rank == pytest.approx(0.8 * 0.4)
    half = dataclasses.replace(s, keypoint_inliers=scoring.PRIOR_RELAX_KEYPOINTS // 2)
    full = dataclasses.replace(s, keypoint_inliers=3 * scoring.PRIOR_RELAX_KEYPOINTS)
    assert s.rank < half.rank < full.rank == pytest.approx(0.8)
    assert half.rank == pytest.approx(0.8 * (0.4 + 0.6 * (scoring.PRIOR_RELAX_KEYPOINTS // 2) / scoring.PRIOR_RELAX_KEYPOINTS))
    # the right pose of the tuning-set failure (many matches, whole reference in view) now beats a
    # resting pose that agrees with none of them but turns most of the reference away
    right = dataclasses.replace(s, score=0.68, keypoint_inliers=37)
    resting = PoseScore(score=0.45, support=80, violations=0, expected=105, color=0.95, n_points=443, view_prior=0.86)
    assert right.rank > resting.rank


def test_a_pose_nothing_contradicts_outranks_one_whose_colours_disagree():
    """A pose that turns the reference's seen side away from the query camera (the object upside
    down) has no support and a fit score of 0; if the silhouette, free space and box agree with it
    it still ranks at the floor UNSEEN_RANK, above the tuning-set twin that glues the reference's
    top face onto the query's unseen bottom at 12 % colour agreement, below a confirmed pose;
    violations lower the floor, a pose the query sees all of the reference in gets none."""
    import dataclasses

    from sinref_app.estimation import scoring
    from sinref_app.estimation.scoring import PoseScore

    upside_down = PoseScore(score=0.0, support=0, violations=0, expected=0, color=0.0, n_points=348, n_query=100, view_prior=1.0)
    assert upside_down.rank == pytest.approx(scoring.UNSEEN_RANK)
    glued = PoseScore(score=0.181, support=299, violations=0, expected=327, color=0.12, n_points=348, hull_violations=8,
                      n_query=100, view_prior=0.44)
    confirmed = PoseScore(score=0.63, support=300, violations=2, expected=340, color=0.8, n_points=348, n_query=100, view_prior=0.42)
    assert glued.rank < upside_down.rank < confirmed.rank
    assert confirmed.rank == pytest.approx(0.63 * 0.42)  # the floor does not lift a pose with evidence
    contradicted = dataclasses.replace(upside_down, violations=30, hull_violations=10)
    assert 0.0 < contradicted.rank < upside_down.rank
    all_seen = dataclasses.replace(upside_down, expected=348)
    assert all_seen.unseen_rank == 0.0 and all_seen.rank == 0.0


def test_texture_matches_count_only_as_far_as_the_colours_agree():
    """A flipped box whose back repeats the front's print layout in other colours agrees with many
    chance texture matches at low colour agreement: they lift its view prior only in proportion to
    colour agreement / KEYPOINT_COLOR_GATE."""
    import dataclasses

    from sinref_app.estimation import scoring
    from sinref_app.estimation.scoring import PoseScore, texture_trust

    gate = scoring.KEYPOINT_COLOR_GATE
    assert gate > 0
    assert texture_trust(0.0) == 0.0 and texture_trust(gate / 2) == pytest.approx(0.5) and texture_trust(0.99) == 1.0
    agreeing = PoseScore(score=0.4, support=250, violations=1, expected=290, color=max(gate, 0.6), n_points=291,
                         keypoint_inliers=42, n_query=100, view_prior=0.4)
    assert agreeing.rank == pytest.approx(0.4)  # full trust: the prior is lifted entirely
    twin = dataclasses.replace(agreeing, color=gate / 2)
    assert twin.rank == pytest.approx(0.4 * (0.4 + 0.6 * 0.5))
    grey = dataclasses.replace(agreeing, color=0.0)
    assert grey.rank == pytest.approx(0.4 * 0.4)


def test_the_appearance_check_folds_into_the_score():
    """A checked pose whose print does not correlate pays the check's floor factor; one whose print
    correlates gets its agreement as colour credit where the chromaticity agreed less; an
    unchecked check changes nothing but its recorded numbers."""
    from sinref_app.estimation import appearance, scoring
    from sinref_app.estimation.appearance import AppearanceCheck

    P, N, T_gt, q = _box_scene()
    colors = np.full((len(P), 3), 0.9)  # the query is grey: the chromaticity agreement is partial
    plain = score_pose(T_gt, P, N, colors, q, tau=0.005)
    assert 0.0 < plain.color < 1.0 and plain.score > 0
    unchecked = score_pose(T_gt, P, N, colors, q, tau=0.005, appearance=AppearanceCheck(0.2, 20, 0.01, False))
    assert unchecked.score == pytest.approx(plain.score) and unchecked.appearance_pixels == 20
    mismatch = score_pose(T_gt, P, N, colors, q, tau=0.005, appearance=AppearanceCheck(-0.5, 900, 0.6, True))
    assert mismatch.score == pytest.approx(plain.score * appearance.FLOOR)
    lined_up = score_pose(T_gt, P, N, colors, q, tau=0.005, appearance=AppearanceCheck(0.9, 900, 0.6, True))
    assert lined_up.score == pytest.approx(plain.score / scoring.color_factor(plain.color))  # full colour credit
    assert lined_up.color == plain.color and lined_up.appearance_ncc == 0.9
