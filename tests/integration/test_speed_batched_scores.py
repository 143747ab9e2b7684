"""The vectorised candidate scores (issue 38) equal the one-pose-at-a-time scores they replace:
``GeometricBackend.score_batch`` against ``score_pose`` + ``check_appearance`` + the keypoint
factor per pose, on real candidates of rendered queries (tolerances, not bit equality)."""

import dataclasses

import numpy as np
import pytest


@pytest.fixture(scope="module")
def rendered(render_small_set):
    from sinref_app.bench.predict import build_references, iter_targets

    ds, refs = render_small_set("speed_scores", scenes=1, frames=3, seed=11)
    references = build_references(ds, refs, "test")
    return references, list(iter_targets(ds, "test", set(references), refs, 0.3))


def _one_at_a_time(backend, ref, q, T):
    from sinref_app.estimation import scoring
    from sinref_app.estimation.appearance import check_appearance
    from sinref_app.estimation.scoring import score_pose

    cfg, tau = backend.config, 1.5 * ref.voxel
    app = check_appearance(T, ref.texture, q.rgb_blur, q.image.depth_m, q.image.mask, q.image.intrinsics, tau)
    s = score_pose(T, ref.cloud.points, ref.cloud.normals, ref.cloud.colors, q.image, tau=tau,
                   color_sigma=cfg.score_color_sigma, hull=ref.hull, query_points_cam=q.cloud.points, appearance=app)
    factor, k = backend._keypoint_factor(ref, q, T[None], scoring.texture_trust(s.color))
    return dataclasses.replace(s, score=s.score * float(factor[0]), keypoint_inliers=int(k[0]))


def test_batched_scores_equal_the_per_pose_scores(rendered):
    from sinref_app.estimation.geometric import GeometricEstimator

    references, targets = rendered
    est = GeometricEstimator()
    checked = 0
    for scene, im_id, gi, inst in targets[:4]:
        rgb, depth, K, mask = scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics, scene.load_mask_visib(im_id, gi)
        r = est.estimate(references[inst.obj_id], rgb, depth, K, mask)
        assert r.ok, r.reason
        backend, view = est._backend(references[inst.obj_id])
        ref = backend.prepare_reference(view)
        q = backend.prepare_query(est.query_view(rgb, depth, K, mask))
        Ts = np.stack([c["T_obj2cam"] for c in r.details["candidates"]])
        # plus poses the rounds never keep: shifted and turned away (few or no points seen)
        Ts = np.concatenate([Ts, Ts[:2] + np.array([[0, 0, 0, 0.05]] * 3 + [[0, 0, 0, 0]])[None], Ts[:1] @ np.diag([1.0, -1, -1, 1])])
        batch = backend.score_batch(ref, q, Ts)
        for T, b in zip(Ts, batch):
            one = _one_at_a_time(backend, ref, q, T)
            for f in dataclasses.fields(one):
                va, vb = getattr(one, f.name), getattr(b, f.name)
                assert vb == pytest.approx(va, abs=1e-9), (f.name, va, vb)
            assert b.rank == pytest.approx(one.rank, abs=1e-9)
            checked += 1
    assert checked >= 20
