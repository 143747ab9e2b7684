"""The geometric estimator on rendered single-reference pairs from the simulated cell.

A small BOP set is rendered (3 objects, 2 scenes x 4 frames, fixed seed); each object's
reference is one frame, every other frame showing it is a query. The geometric estimator must
clearly beat the centroid baseline, and its score must tell right poses from wrong ones.
"""

import numpy as np
import pytest

from sinref_app.bench.predict import predict_dataset
from sinref_app.app.estimators import make_estimator
from sinref_app.io.bop import BopDataset
from sinref_app.metrics.evaluation import evaluate_results
from sinref_app.metrics.pose_errors import add_or_adds


@pytest.fixture(scope="module")
def rendered_set(render_small_set):
    return render_small_set("rendered", scenes=2, frames=4, seed=11)


def _cracker_reference(ds, refs):
    """(obj_id, reference record) of the printed cracker box in the rendered set."""
    import json

    from sinref_app.bench.predict import build_references

    names = json.loads((ds.root / "objects.json").read_text())
    oid = next(int(k) for k, v in names.items() if "cracker" in v["name"])
    return oid, build_references(ds, {oid: refs[oid]}, "test")[oid]


def _cracker_backend(ds, refs, config=None):
    """(obj_id, reference, estimator, backend, reference view, prepared reference state) of the
    cracker box under ``config`` (default: the default configuration)."""
    from sinref_app.estimation.geometric import GeometricConfig, GeometricEstimator

    oid, reference = _cracker_reference(ds, refs)
    est = GeometricEstimator(config or GeometricConfig())
    backend, ref_view = est._backend(reference)
    return oid, reference, est, backend, ref_view, backend.prepare_reference(ref_view)


def _query_views(ds, refs, est, oid, min_points=100):
    """(GT instance, query view) for every frame showing ``oid`` except its reference frame,
    skipping views with fewer than ``min_points`` points."""
    for scene_id in ds.scene_ids():
        scene = ds.scene(scene_id)
        for im_id, gi, gt in scene.instances():
            if gt.obj_id != oid or (scene_id, im_id) == tuple(refs[oid]):
                continue
            view = est.query_view(scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics,
                                  scene.load_mask_visib(im_id, gi))
            if len(view.points) >= min_points:
                yield gt, view

def test_geometric_beats_the_centroid_baseline(rendered_set):
    ds, refs = rendered_set
    assert len(refs) == 3
    recalls = {}
    for name in ("geometric", "centroid"):
        results, stats = predict_dataset(ds, make_estimator(name), refs, "test", progress=False)
        assert stats["bad_input"] == 0
        report = evaluate_results(ds, results, "test", refs)
        assert report["mean"]["targets"] >= 12
        recalls[name] = report["mean"]["add_s_01d"]
    assert recalls["geometric"] >= 20.0, recalls
    assert recalls["geometric"] >= recalls["centroid"] + 15.0, recalls


def test_score_separates_right_from_wrong_poses(rendered_set):
    ds, refs = rendered_set
    results, _ = predict_dataset(ds, make_estimator("geometric"), refs, "test", progress=False)
    right, wrong = [], []
    for r in results:
        scene = ds.scene(r.scene_id)
        gt = next(g for g in scene.gt(r.im_id) if g.obj_id == r.obj_id)
        info = ds.models_info[r.obj_id]
        V = ds.load_model(r.obj_id).vertices[::10]
        err = add_or_adds(r.T_obj2cam, gt.T_obj2cam, V, info.is_symmetric)
        (right if err < 0.1 * info.diameter else wrong).append(r.score)
    assert right and wrong
    assert np.mean(right) > np.mean(wrong), (np.mean(right), np.mean(wrong))
    assert all(0.0 <= s <= 1.0 for s in right + wrong)


def test_reference_overlap_is_one_for_the_reference_view_and_splits_the_recall(rendered_set):
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.metrics.overlap import reference_overlaps

    ds, refs = rendered_set
    targets = list(iter_targets(ds, "test", set(refs), refs, 0.1))
    overlaps = reference_overlaps(ds, refs, targets)
    assert len(overlaps) == len(targets) and all(0.0 <= v <= 1.0 for v in overlaps.values())
    # the reference frame against itself: everything it shows, it saw
    oid, (sid, im) = next(iter(refs.items()))
    scene = ds.scene(sid)
    gi = next(k for k, g in enumerate(scene.gt(im)) if g.obj_id == oid)
    self_overlap = reference_overlaps(ds, refs, [(scene, im, gi, scene.gt(im)[gi])])
    assert self_overlap[(sid, im, gi)] > 0.95
    results, _ = predict_dataset(ds, make_estimator("centroid"), refs, "test", progress=False)
    split = evaluate_results(ds, results, "test", refs, overlaps=overlaps)["by_overlap"]
    assert split["low"]["targets"] + split["high"]["targets"] == len(targets)


def test_reference_overlaps_read_each_query_frame_depth_once(rendered_set, monkeypatch):
    """Targets come frame by frame: a frame showing several objects is read once, not per object
    (plus one read of each object's reference frame), and the overlaps are those of separate calls."""
    from sinref_app.io.bop import BopScene
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.metrics.overlap import reference_overlaps

    ds, refs = rendered_set
    targets = list(iter_targets(ds, "test", set(refs), refs, 0.1))
    frames = {(t[0].scene_id, t[1]) for t in targets}
    assert len(frames) < len(targets), "the rendered set has frames with several objects"
    one_by_one = {}
    for t in targets:
        one_by_one.update(reference_overlaps(ds, refs, [t]))
    reads = []
    load = BopScene.load_depth_m
    monkeypatch.setattr(BopScene, "load_depth_m", lambda self, im_id: reads.append((self.scene_id, im_id)) or load(self, im_id))
    overlaps = reference_overlaps(ds, refs, targets)
    assert len(reads) == len(frames) + len(refs)
    assert overlaps == one_by_one


def test_sift_matches_tell_the_printed_box_from_its_flip(rendered_set):
    """The cracker box's print: at the true pose many SIFT matches land on each other, at the
    pose turned 180 degrees about a box axis (same box, other print or upside down) few do."""
    from sinref_app.geometry.transforms import make_T, rotvec_to_R

    ds, refs = rendered_set
    oid, reference, est, backend, ref_view, ref_state = _cracker_backend(ds, refs)  # default: SIFT matches weigh in the score
    assert len(ref_state.keypoints.points) > 400  # the simulated views add keypoints to the plain 400
    at_truth, at_flip = [], []
    c = np.asarray(reference.box_center_m, float)
    R = rotvec_to_R(np.array([0.0, 0.0, np.pi]))
    for gt, view in _query_views(ds, refs, est, oid):
        q = backend.prepare_query(view)
        at_truth.append(backend.score(ref_state, q, gt.T_obj2cam).keypoint_inliers)
        at_flip.append(backend.score(ref_state, q, gt.T_obj2cam @ make_T(R, c - R @ c)).keypoint_inliers)
    assert at_truth, "no cracker-box query in the rendered set"
    assert max(at_truth) >= 4, at_truth
    assert sum(at_truth) > 2 * sum(at_flip), (at_truth, at_flip)


def test_dense_appearance_tells_the_printed_box_from_its_flip(rendered_set):
    """The cracker box's print, pixel by pixel: where a query sees part of what the reference saw,
    the true pose's reference pixels correlate with the query image and its flip's do not, so the
    flip pays the appearance factor and the truth does not."""
    from sinref_app.estimation.appearance import FULL_NCC, check_appearance
    from sinref_app.estimation.geometric import box_flips

    ds, refs = rendered_set
    oid, reference, est, backend, ref_view, ref_state = _cracker_backend(ds, refs)
    assert ref_state.texture is not None and len(ref_state.texture.points_obj) > 1000
    turn_about_z = box_flips(np.asarray(reference.box_center_m, float))[2]  # 180 degrees about the box's z axis
    pairs = []
    for gt, view in _query_views(ds, refs, est, oid):
        q = backend.prepare_query(view)
        tau = 1.5 * ref_state.voxel
        check = lambda T: check_appearance(T, ref_state.texture, q.rgb_blur, q.image.depth_m, q.image.mask, q.image.intrinsics, tau)
        truth, flip = check(gt.T_obj2cam), check(gt.T_obj2cam @ turn_about_z)
        if truth.checked:
            pairs.append((truth, flip))
    assert len(pairs) >= 2, "no cracker-box query sees enough of the reference's print"
    assert all(t.ncc > f.ncc for t, f in pairs), [(t.ncc, f.ncc) for t, f in pairs]
    assert all(t.ncc > FULL_NCC and t.factor == 1.0 for t, _ in pairs), [t.ncc for t, _ in pairs]
    assert all(f.factor < 1.0 for _, f in pairs if f.checked), [f.ncc for _, f in pairs]


def test_point_to_plane_icp_converges_from_further_than_the_foot_point_step(rendered_set):
    """From the truth turned 10 degrees and shifted ~1 cm, 8 Gauss-Newton point-to-plane steps
    end nearer the truth than 8 Procrustes steps onto tangent-plane feet (the old solver). (A
    few slide off where the view constrains little; see :func:`sinref_app.estimation.geometric.icp.icp_batch`.)"""
    from sinref_app.estimation.geometric import GeometricBackend, GeometricConfig, GeometricEstimator
    from sinref_app.estimation.geometric.icp import icp
    from sinref_app.bench.predict import build_references
    from sinref_app.geometry.transforms import make_T, rotvec_to_R

    ds, refs = rendered_set
    references = build_references(ds, refs, "test")
    est = GeometricEstimator(GeometricConfig())  # the plane solver (default)
    foot_config = GeometricConfig(icp_solver="foot")
    rng = np.random.default_rng(5)
    errors = {"plane": [], "foot": []}
    models = {}
    for scene_id in ds.scene_ids():
        scene = ds.scene(scene_id)
        for im_id, gi, gt in scene.instances():
            oid = gt.obj_id
            if oid not in references or (scene_id, im_id) == tuple(refs[oid]):
                continue
            view = est.query_view(scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics,
                                  scene.load_mask_visib(im_id, gi))
            if len(view.points) < 100:
                continue
            backend, ref_view = est._backend(references[oid])
            ref_state = backend.prepare_reference(ref_view)
            q = backend.prepare_query(view)  # the solver does not change the prepared clouds: one for both
            axis = rng.normal(size=3)
            R = rotvec_to_R(axis / np.linalg.norm(axis) * np.radians(10.0))
            c = ref_state.centroid_obj
            T0 = gt.T_obj2cam @ make_T(R, c - R @ c)
            T0[:3, 3] += rng.normal(size=3) * 0.006
            if oid not in models:
                models[oid] = ds.load_model(oid).vertices[::50]
            info = ds.models_info[oid]
            for solver, solver_backend in (("plane", backend), ("foot", GeometricBackend(foot_config, references[oid]))):
                T = icp(solver_backend.config, ref_state, q, T0, 8)
                errors[solver].append(add_or_adds(T, gt.T_obj2cam, models[oid], info.is_symmetric) / info.diameter)
    assert len(errors["plane"]) >= 10
    assert np.median(errors["plane"]) < np.median(errors["foot"]), {k: np.round(np.median(v), 3) for k, v in errors.items()}
    # most end at the truth (within 1 % of the object size); the old step is still on its way there
    precise = {k: int(np.sum(np.array(v) < 0.01)) for k, v in errors.items()}
    assert precise["plane"] >= len(errors["plane"]) // 2 and precise["plane"] > 2 * precise["foot"], precise
    with pytest.raises(ValueError, match="icp_solver"):
        GeometricConfig(icp_solver="gradient")


def test_box_resting_hypotheses_contain_the_rendered_pose_and_stay_candidates(rendered_set):
    """On rendered views (noisy depth, the table plane fitted from the image) the annotated box's
    resting poses contain the truth of the printed box standing on the table (within half a yaw
    step, and the placement from the points' near edges within 0.15 d); the few the estimator keeps
    (the best of each face among them) usually hold it (the score cannot always tell a box from its flip without texture: that is
    the SIFT seed's job); and the estimator keeps such poses as candidates without ICP (``box*``)
    next to their refined versions (``box*-icp``)."""
    from sinref_app.estimation.geometric import GeometricConfig, SeedKind
    from sinref_app.estimation.geometric.seeds import box_seeds
    from sinref_app.estimation.loop import run_sinref_loop
    from sinref_app.estimation.support_plane import box_face_down, box_resting_hypotheses
    from sinref_app.geometry.transforms import rotation_error_deg

    ds, refs = rendered_set
    config = GeometricConfig()
    oid, reference, est, backend, ref_view, ref_state = _cracker_backend(ds, refs, config)
    d = reference.diameter_m
    half_step = 180.0 / config.box_rest_yaw

    def nearest(Ts, T_gt):
        T = min(Ts, key=lambda T: np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) / d + rotation_error_deg(T[:3, :3], T_gt[:3, :3]) / 90)
        return rotation_error_deg(T[:3, :3], T_gt[:3, :3]), np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) / d

    tried, in_all, in_kept, kept_raw = 0, 0, 0, 0
    for gt, view in _query_views(ds, refs, est, oid):
        q = backend.prepare_query(view)
        assert q.plane is not None  # the object stands on the rendered table
        tried += 1
        Ts = box_resting_hypotheses(ref_state.box_center, ref_state.box_half, q.plane, q.cloud.points, config.box_rest_yaw)
        assert len(Ts) == 6 * config.box_rest_yaw
        rot, shift = nearest(Ts, gt.T_obj2cam)
        in_all += rot <= half_step + 3 and shift < 0.15
        # support-prior score, slid on the plane
        seeds = box_seeds(config, ref_state, q, np.stack(Ts), q.plane, config.box_rest_keep, SeedKind.BOX)
        assert all(s.kind is SeedKind.BOX for s in seeds)
        kept = [s.T_obj2cam for s in seeds]
        assert len(kept) == config.box_rest_keep
        # every face of the box keeps a hypothesis
        assert {box_face_down(s.T_obj2cam, q.plane) for s in seeds} == set(range(6))
        rot, shift = nearest(kept, gt.T_obj2cam)
        in_kept += rot <= half_step + 3 and shift < 0.1
        names_kept = [name for name, _ in run_sinref_loop(backend, ref_view, view, 1).query_state.hypotheses]
        kept_raw += any(n.startswith("box") and not n.endswith("-icp") for n in names_kept)
    assert tried >= 3
    assert in_all == tried, (in_all, tried)
    assert in_kept >= tried / 2, (in_kept, tried)
    assert kept_raw >= 1, "no unrefined box resting pose among the candidates"


def test_seen_face_box_seeds_place_the_box_without_a_table(rendered_set):
    """With no table to rest on (the support plane switched off, as for a box stacked on another
    or held), the box poses behind the query's seen face (``boxface*`` seeds) still contain the
    rendered cracker box's pose within half a yaw step and 0.1 d (in 5 of the 7 views: in the other
    two an occluder cuts the box's near edge off and shifts it by 0.13-0.15 d), the kept ones hold
    it in most views, and the estimator refines them; with the seeds switched off none appear."""
    from sinref_app.estimation.geometric import GeometricConfig, GeometricEstimator, SeedKind
    from sinref_app.estimation.geometric.seeds import box_seeds
    from sinref_app.estimation.loop import run_sinref_loop
    from sinref_app.estimation.support_plane import box_face_hypotheses, fit_visible_face, seen_face_support
    from sinref_app.geometry.transforms import rotation_error_deg

    ds, refs = rendered_set
    config = GeometricConfig(use_support_plane=False)
    oid, reference, est, backend, ref_view, ref_state = _cracker_backend(ds, refs, config)
    d = reference.diameter_m
    half_step = 180.0 / config.box_rest_yaw

    def close(Ts, T_gt):
        return any(rotation_error_deg(T[:3, :3], T_gt[:3, :3]) <= half_step + 3 and np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 0.1 * d
                   for T in Ts)

    tried, in_all, in_kept, offered = 0, 0, 0, 0
    for gt, view in _query_views(ds, refs, est, oid):
        q = backend.prepare_query(view)
        assert q.plane is None  # no table known
        face = fit_visible_face(q.cloud.points, ref_state.d)
        assert face is not None  # a box always shows a face
        tried += 1
        Ts = np.stack(box_face_hypotheses(ref_state.box_center, ref_state.box_half, face, q.cloud.points,
                                          config.box_rest_yaw))
        in_all += close(Ts, gt.T_obj2cam)
        seeds = box_seeds(config, ref_state, q, Ts, seen_face_support(face), config.box_face_keep, SeedKind.BOXFACE)
        assert len(seeds) == max(config.box_face_keep, 6)
        in_kept += close([s.T_obj2cam for s in seeds], gt.T_obj2cam)
        names = [n for n, _ in run_sinref_loop(backend, ref_view, view, 1).query_state.hypotheses]
        offered += any(n.startswith("boxface") for n in names)
    assert tried >= 3
    assert in_all >= 0.7 * tried, (in_all, tried)
    assert in_kept >= tried / 2, (in_kept, tried)
    assert offered == tried
    off = GeometricEstimator(GeometricConfig(use_support_plane=False, box_face_keep=0))
    backend_off, ref_view_off = off._backend(reference)
    _, view = next(_query_views(ds, refs, off, oid))
    names_off = [n for n, _ in run_sinref_loop(backend_off, ref_view_off, view, 1).query_state.hypotheses]
    assert not any(n.startswith("box") for n in names_off)


def test_global_alignment_returns_the_best_ranked_pose_of_all_rounds(rendered_set):
    """The pose the global alignment hands to the refinement is the best-ranked candidate of every
    round (seeds refined once, the second round, the polished few), and the candidates come best
    first: the polish may lower a pose's rank below one an earlier round found."""
    from sinref_app.estimation.loop import run_sinref_loop

    ds, refs = rendered_set
    oid, reference, est, backend, ref_view, _ = _cracker_backend(ds, refs)
    checked = 0
    for _, view in list(_query_views(ds, refs, est, oid))[:3]:
        q = run_sinref_loop(backend, ref_view, view, 1).query_state
        ranks = [c.rank for c in q.candidates]
        assert ranks == sorted(ranks, reverse=True)
        assert len(ranks) > 3  # more than the polished few
        np.testing.assert_array_equal(q.best, q.candidates[0].T_obj2cam)
        assert q.best_score.rank == ranks[0]
        checked += 1
    assert checked == 3


def test_threaded_grid_search_gives_the_same_pose_as_one_thread(rendered_set):
    from sinref_app.estimation.geometric import GeometricConfig, GeometricEstimator
    from sinref_app.bench.predict import build_references

    ds, refs = rendered_set
    references = build_references(ds, refs, "test")
    one, two = GeometricEstimator(GeometricConfig(threads=1)), GeometricEstimator(GeometricConfig(threads=2))
    scene = ds.scene(ds.scene_ids()[-1])
    im_id, gi, gt = next((i, g, t) for i, g, t in scene.instances() if t.obj_id in references)
    args = (references[gt.obj_id], scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics,
            scene.load_mask_visib(im_id, gi))
    a, b = one.estimate(*args), two.estimate(*args)
    assert a.T_obj2cam is not None and b.T_obj2cam is not None
    # the threads split the same candidates; their arithmetic may round differently (BLAS blocking,
    # summation order), so agreement within float noise is asked, not bit identity. Another chosen
    # candidate would differ by millimetres and degrees, far beyond these tolerances.
    from sinref_app.geometry.transforms import rotation_error_deg

    assert np.linalg.norm(a.T_obj2cam[:3, 3] - b.T_obj2cam[:3, 3]) < 1e-6
    assert rotation_error_deg(a.T_obj2cam[:3, :3], b.T_obj2cam[:3, :3]) < 1e-4
    assert a.score == pytest.approx(b.score, abs=1e-9)
    with pytest.raises(ValueError, match="threads"):
        GeometricConfig(threads=0)


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _reference_icp(cfg, ref, q, T0, n_it, kp_ref, kp_q):
    """geometric.icp.icp_batch as its docstring states it, written plainly for one seed: reference
    points facing the camera, nearest query point within 3 then 1.5 voxels, Tukey weights, one
    Gauss-Newton step of sum w ((T p - q).n)^2 + point_weight sum w |T p - q|^2 + the agreeing SIFT
    anchors, linearised about the weighted centroid and solved as a least-squares system."""
    from scipy.spatial import cKDTree

    from sinref_app.geometry.transforms import rotvec_to_R

    tree = cKDTree(q.cloud.points)
    Pq, Nq, Pr, Nr = q.cloud.points, q.cloud.normals, ref.cloud.points, ref.cloud.normals
    T = np.array(T0, dtype=np.float64)
    for it in range(n_it):
        dist = (3.0 if it < n_it // 2 else 1.5) * ref.voxel
        R, t = T[:3, :3], T[:3, 3]
        P = Pr @ R.T + t
        facing = np.sum((Nr @ R.T) * P, axis=1) < 0.2 * np.linalg.norm(P, axis=1)
        idx = np.flatnonzero(facing)
        dd, nn = tree.query(P[idx], k=1, distance_upper_bound=dist)
        ok = np.isfinite(dd)
        if ok.sum() < 6:
            break
        X, Y, N = P[idx[ok]], Pq[nn[ok]], Nq[nn[ok]]
        w = np.clip(1.0 - (dd[ok] / dist) ** 2, 0.0, None) ** 2
        c = (w[:, None] * X).sum(0) / w.sum()
        Xc, Yc = X - c, Y - c
        rows, rhs = [], []
        for x, y, n, wi in zip(Xc, Yc, N, w):
            s = np.sqrt(wi)
            rows.append(s * np.concatenate([np.cross(x, n), n]))
            rhs.append(-s * np.dot(x - y, n))
            sp = np.sqrt(cfg.icp_point_weight * wi)
            rows.extend(sp * np.hstack([-_skew(x), np.eye(3)]))
            rhs.extend(-sp * (x - y))
        if len(kp_ref) and cfg.icp_keypoint_weight > 0:
            posed = kp_ref @ R.T + t
            da = np.linalg.norm(posed - kp_q, axis=1)
            for k in np.flatnonzero(da < dist):
                sa = np.sqrt(cfg.icp_keypoint_weight * (1.0 - (da[k] / dist) ** 2) ** 2)
                xa, ya = posed[k] - c, kp_q[k] - c
                rows.extend(sa * np.hstack([-_skew(xa), np.eye(3)]))
                rhs.extend(-sa * (xa - ya))
        x = np.linalg.lstsq(np.asarray(rows), np.asarray(rhs), rcond=None)[0]
        Rs = rotvec_to_R(x[:3])
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = Rs, c + x[3:] - Rs @ c
        T_new = step @ T
        moved = np.linalg.norm(T_new[:3, 3] - T[:3, 3]) + np.linalg.norm(T_new[:3, :3] - T[:3, :3])
        T = T_new
        if moved < cfg.icp_tolerance:
            break
    return T


def test_batched_icp_refines_each_seed_as_if_alone(rendered_set):
    """The seeds of a query are refined side by side; each must end where a plain one-seed ICP
    (:func:`_reference_icp`) ends (seeds stop at different iterations, some converge, some run
    out of partners)."""
    from sinref_app.estimation.geometric.icp import icp_batch
    from sinref_app.estimation.geometric.state import keypoint_matches
    from sinref_app.geometry.transforms import make_T, rotvec_to_R, rotation_error_deg

    ds, refs = rendered_set
    oid, reference, est, backend, ref_view, ref = _cracker_backend(ds, refs)
    gt, view = next(_query_views(ds, refs, est, oid))
    q = backend.prepare_query(view)
    rng = np.random.default_rng(0)
    T_true = gt.T_obj2cam
    # near the truth (converge early), far off (run long), and one pushed behind the camera (no partners)
    seeds = [T_true @ make_T(rotvec_to_R(rng.normal(size=3) * s), rng.normal(size=3) * 0.2 * s * ref.d)
             for s in (0.05, 0.1, 0.3, 0.6, 1.0, 1.5)]
    seeds.append(make_T(np.eye(3), [0.0, 0.0, -1.0]))
    together = icp_batch(backend.config, ref, q, np.stack(seeds), 15)
    kp_ref, kp_q = keypoint_matches(ref, q)
    for T0, T_batch in zip(seeds, together):
        # an independent reference (one seed, explicit least-squares rows, its own KD-tree), not
        # icp, which is icp_batch with one seed. Tolerances: the two solve the same linear
        # problems by different factorisations (QR vs regularised normal equations), ~1e-12 apart
        # per step; a different nearest-neighbour choice would show as far more than 1e-6 m.
        T_ref = _reference_icp(backend.config, ref, q, T0, 15, kp_ref, kp_q)
        assert rotation_error_deg(T_ref[:3, :3], T_batch[:3, :3]) < 1e-4
        np.testing.assert_allclose(T_ref[:3, 3], T_batch[:3, 3], atol=1e-6)
    np.testing.assert_array_equal(together[-1], seeds[-1])  # nothing to pull on: left as it was
    # the near seed converges onto the truth
    assert rotation_error_deg(together[0][:3, :3], T_true[:3, :3]) < 3


def test_evaluation_reports_ar_vsd_from_the_rendered_models(rendered_set):
    """Ground truth as results scores AR_VSD 100 %; the centroid baseline far less."""
    from sinref_app.io.results_csv import PoseResult
    from sinref_app.io.bop_protocol import iter_targets

    ds, refs = rendered_set
    gt_results = [PoseResult(scene.scene_id, im_id, inst.obj_id, 1.0, inst.T_obj2cam, 0.0)
                  for scene, im_id, gi, inst in iter_targets(ds, "test", set(refs), refs, 0.1)]
    report = evaluate_results(ds, gt_results, "test", refs)
    assert report["mean"]["ar_vsd"] == pytest.approx(100.0)
    assert all(o["ar_vsd"] == pytest.approx(100.0) for o in report["per_object"])
    results, _ = predict_dataset(ds, make_estimator("centroid"), refs, "test", progress=False)
    centroid = evaluate_results(ds, results, "test", refs)["mean"]
    assert 0.0 <= centroid["ar_vsd"] < 60.0
    assert np.isnan(evaluate_results(ds, results, "test", refs, vsd=False)["mean"]["ar_vsd"])


def test_predict_evaluate_and_bench_from_the_command_line(rendered_set, tmp_path):
    """`sinref predict` writes BOP results, `sinref evaluate` prints the per-object table (AR_VSD
    included) and writes JSON, `sinref bench pose` reports estimators side by side."""
    import json
    import subprocess
    import sys

    from sinref_app.io.results_csv import read_results

    ds, refs = rendered_set

    def cli(*args):
        proc = subprocess.run([sys.executable, "-m", "sinref_app", *map(str, args)], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc.stdout

    csv = tmp_path / "results.csv"
    cli("predict", "--dataset", ds.root, "--estimator", "centroid", "--masks", "gt", "--out", csv)
    results = read_results(csv)
    assert len(results) >= 12 and {r.obj_id for r in results} == set(refs)
    table = cli("evaluate", "--dataset", ds.root, "--results", csv, "--json", tmp_path / "report.json")
    assert "AR_VSD%" in table and "mean" in table
    report = json.loads((tmp_path / "report.json").read_text())
    assert {o["obj_id"] for o in report["per_object"]} == set(refs)
    assert 0.0 <= report["mean"]["ar_vsd"] <= 100.0 and report["mean"]["targets"] == len(results)
    out = cli("bench", "pose", "--dataset", ds.root, "--estimators", "centroid,o3d-ransac,asift-icp", "--limit", "2", "--overlays", "0",
              "--no-vsd", "--out", tmp_path / "bench")
    assert "== summary" in out and "o3d-ransac" in out and "asift-icp" in out and (tmp_path / "bench" / "report.json").is_file()


def test_a_chosen_pose_stands_when_the_refinement_has_nothing_to_pull_on(rendered_set):
    """A pose that turns the reference's seen side away from the camera leaves no query point near
    a reference point, so the loop's WSVD refinement gets no correspondences; the estimator then
    returns the global alignment's pose (it returned "no estimate" for 13 of 702 bench queries).
    The refinement finding nothing is simulated by zeroing the correspondence weights the real
    backend returns (our own code, not a third-party boundary)."""
    import dataclasses

    from sinref_app.estimation.geometric import GeometricEstimator

    ds, refs = rendered_set
    oid, reference = _cracker_reference(ds, refs)
    scene_id, im_id, gi = next((s, i, g) for s in ds.scene_ids() for i, g, gt in ds.scene(s).instances()
                               if gt.obj_id == oid and (s, i) != tuple(refs[oid]))
    scene = ds.scene(scene_id)
    args = (reference, scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics,
            scene.load_mask_visib(im_id, gi))
    est = GeometricEstimator()
    normal = est.estimate(*args)
    assert normal.ok
    backend, _ = est._backend(reference)
    real = backend.correspond
    chosen = []

    def nothing_to_pull_on(ref_state, q_state, query_focal, iteration):
        corr = real(ref_state, q_state, query_focal, iteration)
        chosen.append(q_state.best.copy())
        return dataclasses.replace(corr, weights=np.zeros_like(corr.weights))

    backend.correspond = nothing_to_pull_on
    stood = est.estimate(*args)
    assert stood.ok, stood.reason
    np.testing.assert_allclose(stood.T_obj2cam, chosen[0])
    # the refinement only polishes: the unrefined pose is close to the refined one
    assert np.linalg.norm(stood.T_obj2cam[:3, 3] - normal.T_obj2cam[:3, 3]) < 0.1 * reference.diameter_m


def _reference_frame_queries(ds, refs):
    """(obj_id, reference record, query args) with each object's reference frame as the query."""
    from sinref_app.bench.predict import build_references

    for oid, (sid, im) in sorted(refs.items()):
        reference = build_references(ds, {oid: (sid, im)}, "test")[oid]
        scene = ds.scene(sid)
        gi = next(k for k, g in enumerate(scene.gt(im)) if g.obj_id == oid)
        yield oid, reference, (scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics,
                               scene.load_mask_visib(im, gi))


def test_the_tuned_open3d_baseline_recovers_the_reference_frame_as_query(rendered_set):
    """With the query the reference frame itself (the same points on both sides) the tuned
    FPFH + RANSAC + ICP baseline finds the annotated pose (the tutorial's parameters do not always:
    on the tuning set seed 7 they miss the tuna can and the pudding box even so)."""
    ds, refs = rendered_set
    est = make_estimator("o3d-ransac-tuned")
    for oid, reference, query in _reference_frame_queries(ds, refs):
        result = est.estimate(reference, *query)
        assert result.T_obj2cam is not None
        V = ds.load_model(oid).vertices[::10]
        err = add_or_adds(result.T_obj2cam, reference.T_obj2cam, V, ds.models_info[oid].is_symmetric)
        assert err < 0.02 * ds.models_info[oid].diameter, (oid, err)


def test_second_views_show_what_the_first_reference_saw_least(rendered_set):
    """Each object's second reference is a clean query frame (visible >= 85 %, enough depth) with
    the least overlap with its first reference, never the first reference itself."""
    from sinref_app.bench.predict_second_view import MIN_DEPTH_PX, MIN_VISIB_FRACT, choose_second_views
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.metrics.overlap import reference_overlaps

    ds, refs = rendered_set
    targets = list(iter_targets(ds, "test", set(refs), refs, 0.0))
    overlaps = reference_overlaps(ds, refs, targets, "test")
    second = choose_second_views(ds, refs, overlaps)
    assert second, "the rendered set has clean second views"
    for scene, im_id, gi, inst in targets:
        if inst.obj_id not in second:
            continue
        clean = (scene.gt_info(im_id)[gi]["visib_fract"] >= MIN_VISIB_FRACT
                 and ((scene.load_depth_m(im_id) > 0) & scene.load_mask_visib(im_id, gi)).sum() >= MIN_DEPTH_PX)
        if clean:
            assert second[inst.obj_id].overlap <= overlaps[(scene.scene_id, im_id, gi)]
    for oid, view in second.items():
        assert view.frame != tuple(refs[oid])
        assert view.overlap == overlaps[(view.scene_id, view.im_id, view.gt_index)]


def test_estimate_with_references_returns_the_best_ranked_view(rendered_set):
    """Against the cracker box's two reference views the combined estimate is the estimate of the
    view whose pose ranks higher; on demand with a threshold below the first rank runs one view."""
    from sinref_app.estimation.geometric import GeometricEstimator
    from sinref_app.estimation.multi_reference import estimate_rank, estimate_with_references
    from sinref_app.bench.predict import build_references
    from sinref_app.bench.predict_second_view import choose_second_views
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.metrics.overlap import reference_overlaps

    ds, refs = rendered_set
    oid, first = _cracker_reference(ds, refs)
    overlaps = reference_overlaps(ds, refs, iter_targets(ds, "test", {oid}, refs, 0.0), "test")
    view = choose_second_views(ds, {oid: refs[oid]}, overlaps)[oid]
    second = build_references(ds, {oid: view.frame}, "test")[oid]
    est = GeometricEstimator()
    scene, im_id, gi, _ = next(t for t in iter_targets(ds, "test", {oid}, refs, 0.5) if (t[0].scene_id, t[1]) != view.frame)
    args = (scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics, scene.load_mask_visib(im_id, gi))
    singles = [est.estimate(r, *args) for r in (first, second)]
    ranks = [estimate_rank(e) for e in singles]
    both = estimate_with_references(est, [first, second], *args)
    k = int(np.argmax(ranks))
    assert both.details["reference_index"] == k and both.details["references_consulted"] == 2
    np.testing.assert_allclose(both.T_obj2cam, singles[k].T_obj2cam)
    one = estimate_with_references(est, [first, second], *args, second_below=ranks[0] - 1e-9)
    assert one.details["references_consulted"] == 1 and one.details["reference_index"] == 0
    np.testing.assert_allclose(one.T_obj2cam, singles[0].T_obj2cam)


def test_second_view_bench_from_the_command_line(rendered_set, tmp_path):
    """`sinref bench second-view` scores one view, best of two and on demand on the same queries
    and records which frames served as second views."""
    import json
    import subprocess
    import sys

    ds, refs = rendered_set
    proc = subprocess.run([sys.executable, "-m", "sinref_app", "bench", "second-view", "--dataset", str(ds.root), "--estimator", "centroid",
                           "--limit", "2", "--no-vsd", "--out", str(tmp_path / "sv")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for protocol in ("one view", "best of two", "on demand"):
        assert protocol in proc.stdout
    report = json.loads((tmp_path / "sv" / "report.json").read_text())
    assert set(report["reports"]) == {"one view", "best of two", "on demand"}
    targets = {p: r["mean"]["targets"] for p, r in report["reports"].items()}
    assert len(set(targets.values())) == 1 and targets["one view"] > 0  # the same queries for every protocol
    for oid, v in report["second_views"].items():
        assert (v["scene_id"], v["im_id"]) != tuple(refs[int(oid)])


def test_a_cancelled_second_view_run_keeps_what_it_tried(rendered_set):
    """Stopping the second-view run early keeps the queries done so far, and the targets it reports
    are exactly those, so that the evaluation does not count the untried ones as failures."""
    from sinref_app.bench.predict_second_view import PROTOCOLS, predict_second_view

    ds, refs = rendered_set
    calls = iter(range(1000))
    results, stats = predict_second_view(ds, make_estimator("centroid"), refs, {}, limit_per_object=3, progress=False,
                                         cancelled=lambda: next(calls) >= 2)
    assert stats["targets"] >= 3 and len(stats["target_keys"]) == 2
    for protocol in PROTOCOLS:  # no second view: every protocol is the one-view estimate
        assert [(r.scene_id, r.im_id) for r in results[protocol]] == [(r.scene_id, r.im_id) for r in results["one view"]]
    assert stats["second_view_runs"] == 0


def test_a_cancelled_prediction_reports_only_the_targets_it_tried(rendered_set):
    """predict_dataset shares the target loop: stopped after two targets it reports those two, so
    a cancelled benchmark is not scored as failing the rest."""
    ds, refs = rendered_set
    calls = iter(range(1000))
    results, stats = predict_dataset(ds, make_estimator("centroid"), refs, "test", progress=False, cancelled=lambda: next(calls) >= 2)
    assert stats["targets"] > 2 and len(stats["target_keys"]) == 2
    assert stats["estimated"] + stats["no_estimate"] + stats["bad_input"] == 2 and len(results) == stats["estimated"]


def test_an_unreadable_frame_image_costs_only_its_own_targets(rendered_set, tmp_path):
    """A corrupt rgb file in one query frame counts that frame's targets as bad input, with the
    decoding failure as the reason, and every other target is still estimated."""
    import shutil

    from sinref_app.io.bop_protocol import iter_targets

    ds, refs = rendered_set
    root = tmp_path / "copy"
    shutil.copytree(ds.root, root)
    copy = BopDataset(root)
    ref_frames = {tuple(v) for v in refs.values()}
    targets = list(iter_targets(copy, "test", set(refs), refs, 0.1))
    scene, im_id = next((t[0], t[1]) for t in targets if (t[0].scene_id, t[1]) not in ref_frames)
    scene.rgb_path(im_id).write_bytes(b"not a png")
    in_frame = sum(1 for t in targets if (t[0].scene_id, t[1]) == (scene.scene_id, im_id))
    results, stats = predict_dataset(copy, make_estimator("centroid"), refs, "test", progress=False)
    assert stats["bad_input"] == in_frame >= 1
    assert [n for r, n in stats["reasons"].items() if r.startswith("cannot decode image file")] == [in_frame]
    assert stats["estimated"] + stats["no_estimate"] == len(targets) - in_frame and len(results) == stats["estimated"]
    assert (scene.scene_id, im_id) not in {(r.scene_id, r.im_id) for r in results}
