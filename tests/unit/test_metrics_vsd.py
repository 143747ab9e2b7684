"""VSD: hand-computed distance images, the ray-cast renderer on a box, symmetry invariance, the
real LM-O frame (GT-posed models against the measured depth), and AR_VSD in the evaluation."""

import numpy as np
import pytest

from sinref_app.errors import IntrinsicsError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import make_T, rotvec_to_R
from sinref_app.metrics.pose_errors import add
from sinref_app.metrics.vsd import (
    VSD_TAUS, ModelRenderer, ar_vsd, depth_to_distance, ray_norms, vsd_errors,
)


def test_hand_computed_vsd():
    """4 x 1 strip, diameter 1 m: GT covers pixels 0-2, the estimate 1-3; pixel 1 agrees, pixel 2
    is 0.3 m off; pixel 0 only GT, pixel 3 only estimate (no measurement there: visible)."""
    dist_test = np.array([[2.0, 2.0, 2.0, 0.0]])
    dist_gt = np.array([[2.0, 2.0, 2.0, 0.0]])
    dist_est = np.array([[0.0, 2.0, 2.3, 2.1]])
    e = vsd_errors(dist_test, dist_est, dist_gt, diameter=1.0, delta=0.015, taus=(0.1, 0.5))
    # union = 4 pixels, intersection = {1, 2}, complement = 2; tau 0.1: pixel 2 fails too
    np.testing.assert_allclose(e, [3 / 4, 2 / 4])
    # an estimate behind the measured surface is visible only where GT is (pixels 0-2; pixel 3 lies
    # behind the measurement there): 3 common pixels, all 0.5 m off
    e_behind = vsd_errors(np.array([[2.0, 2.0, 2.0, 1.0]]), np.full((1, 4), 2.5), dist_gt, 1.0, 0.015, (0.1,))
    np.testing.assert_allclose(e_behind, [1.0])
    assert vsd_errors(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), 1.0).tolist() == [1.0] * len(VSD_TAUS)
    assert ar_vsd([np.zeros(len(VSD_TAUS)), np.ones(len(VSD_TAUS))]) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        vsd_errors(np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((2, 2)), 1.0)


def _box_renderer(size=0.1):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(size, size, size)
    mesh.translate([-size / 2] * 3)  # centred on the object origin
    return ModelRenderer(np.asarray(mesh.vertices), np.asarray(mesh.triangles))


K = CameraIntrinsics(fx=200.0, fy=200.0, cx=40.0, cy=30.0, width=80, height=60)


def test_renderer_sees_the_box_front_face_where_it_projects():
    r = _box_renderer()
    T = make_T(np.eye(3), [0.0, 0.0, 0.5])
    dist = r.render_distance(T, K)
    # the front face lies at z = 0.45 m; on the optical axis distance = depth
    assert dist[30, 40] == pytest.approx(0.45, abs=1e-6)
    depth = dist / ray_norms(K)
    assert np.allclose(depth[dist > 0], 0.45, atol=1e-5)  # a fronto-parallel face: constant depth
    side_px = 0.1 / 0.45 * 200  # the face's side in pixels
    assert abs(np.count_nonzero(dist) - side_px**2) < 4 * side_px  # up to the border pixels
    assert not r.render_distance(make_T(np.eye(3), [0.0, 0.0, -0.5]), K).any()  # behind the camera
    np.testing.assert_allclose(depth_to_distance(depth, K), dist, atol=1e-9)
    with pytest.raises(IntrinsicsError):
        depth_to_distance(np.zeros((10, 10)), K)
    with pytest.raises(ValueError, match="faces"):
        ModelRenderer(np.zeros((3, 3)), np.zeros((0, 3), int))


def test_vsd_is_blind_to_a_symmetry_that_looks_the_same_and_sees_a_shift():
    import open3d as o3d

    r = _box_renderer()
    T_gt = make_T(rotvec_to_R([0.3, -0.4, 0.2]), [0.01, -0.02, 0.6])
    dist_gt = r.render_distance(T_gt, K)
    dist_test = dist_gt.copy()  # the measured depth: the object alone
    # a cube turned 90 degrees about one of its axes looks the same: ADD is large, VSD is zero
    T_sym = T_gt @ make_T(rotvec_to_R([0.0, 0.0, np.pi / 2]), [0.0, 0.0, 0.0])
    verts = np.asarray(o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.1).vertices) - 0.05
    assert add(T_sym, T_gt, verts) > 0.05
    assert vsd_errors(dist_test, r.render_distance(T_sym, K), dist_gt, 0.173).max() < 0.02
    # 2 cm off sideways: the silhouettes no longer coincide
    shifted = vsd_errors(dist_test, r.render_distance(T_gt @ make_T(np.eye(3), [0.02, 0.0, 0.0]), K), dist_gt, 0.173)
    assert shifted.min() > 0.2
    # far away: nothing in common
    far = vsd_errors(dist_test, r.render_distance(make_T(np.eye(3), [0.3, 0.0, 0.6]), K), dist_gt, 0.173)
    np.testing.assert_allclose(far, 1.0)


def test_gt_posed_models_fit_the_real_depth(shared_data):
    """LM-O frame: every GT-posed model renders onto its measured surface (VSD at the GT small
    against an estimate 1 cm off, which fails the tight taus)."""
    from sinref_app.io.bop import BopScene, load_ply_model

    sc = BopScene(shared_data / "real" / "lmo_scene2_im3", 2)
    cam = sc.camera(3).intrinsics
    dist_test = depth_to_distance(sc.load_depth_m(3), cam)
    for gi, inst in enumerate(sc.gt(3)):
        model = load_ply_model(shared_data / "objects" / "lm" / "models" / f"obj_{inst.obj_id:06d}.ply", inst.obj_id)
        r = ModelRenderer(model.vertices, model.faces)
        dist_gt = r.render_distance(inst.T_obj2cam, cam)
        mask = sc.load_mask_visib(3, gi)
        sel = mask & (dist_gt > 0) & (dist_test > 0)
        assert np.median(np.abs(dist_gt[sel] - dist_test[sel])) < 0.008, inst.obj_id
        # the rendered silhouette covers the visible mask (which may be occluded by other objects)
        assert np.count_nonzero(mask & (dist_gt > 0)) > 0.9 * np.count_nonzero(mask), inst.obj_id
        off = r.render_distance(inst.T_obj2cam @ make_T(np.eye(3), [0.0, 0.0, 0.01]), cam)
        e_off = vsd_errors(dist_test, off, dist_gt, 0.1)
        assert e_off[0] > 0.2 and vsd_errors(dist_test, dist_gt, dist_gt, 0.1).max() == 0.0
