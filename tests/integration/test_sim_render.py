"""Rendering in the simulated cell: GT poses projected through the intrinsics land on the masks
and agree with the noiseless depth; the ChArUco board is detectable at its GT pose; the depth
model degrades depth realistically."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sinref_app.geometry.camera import project_points
from sinref_app.geometry.transforms import apply_T, invert_T, look_at, make_T, rotvec_to_R
from sinref_app.sim.depth_noise import DepthNoiseModel
from sinref_app.sim.objects import load_asset, resolve_objects
from sinref_app.sim.render import L515_COLOR_640x480, render
from sinref_app.sim.scene import RenderWorld, charuco_board

INTR = L515_COLOR_640x480.scaled(0.5)  # 320x240 keeps the test quick


@pytest.fixture(scope="module")
def world():
    w = RenderWorld(board=True)
    yield w
    w.close()


def test_gt_poses_land_on_masks_and_match_noiseless_depth(world):
    assets = [load_asset(s) for s in resolve_objects(["ycb:005_tomato_soup_can", "lm:ape"])]
    poses = [make_T(rotvec_to_R([0.3, -0.2, 1.0]), [0.55, -0.06, 0.06]),
             make_T(rotvec_to_R([0.0, 0.0, 2.0]), [0.55, 0.08, 0.05])]
    bodies = [world.add_object(a, T) for a, T in zip(assets, poses)]
    try:
        T_c2w = look_at([0.25, 0.05, 0.42], [0.55, 0.0, 0.04])
        res = render(world.client, INTR, T_c2w)
        T_w2c = invert_T(T_c2w)
        for a, T, b in zip(assets, poses, bodies):
            mask = res.seg == b
            assert mask.sum() > 300, a.name
            P = apply_T(T_w2c @ T, a.vertices)
            uv = np.round(project_points(P, INTR)).astype(int)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < INTR.width) & (uv[:, 1] >= 0) & (uv[:, 1] < INTR.height)
            assert inside.all()
            on_mask = mask[uv[:, 1], uv[:, 0]]
            assert on_mask.mean() > 0.9, f"{a.name}: only {on_mask.mean():.2f} of projected vertices on the mask"
            dz = res.depth_m[uv[:, 1], uv[:, 0]] - P[:, 2]
            front = on_mask & (np.abs(dz) < 0.01)  # vertices facing the camera
            assert front.mean() > 0.25
            assert np.median(np.abs(dz[front])) < 0.002
            # the rendered silhouette equals the GT-projected mesh rasterised by OpenCV (no pixel shift)
            tri = np.round(project_points(P, INTR)[a.faces] * 16).astype(np.int32)  # 4 fractional bits
            proj = np.zeros(mask.shape, np.uint8)
            cv2.fillPoly(proj, list(tri), 1, lineType=cv2.LINE_8, shift=4)
            proj = proj.astype(bool)
            iou = (proj & mask).sum() / (proj | mask).sum()
            assert iou > 0.93, f"{a.name}: IoU {iou:.3f}"
            ys, xs = np.nonzero(mask)
            yp, xp = np.nonzero(proj)
            assert abs(xs.mean() - xp.mean()) < 0.3 and abs(ys.mean() - yp.mean()) < 0.3
    finally:
        world.clear_objects()


def test_charuco_board_is_detected_at_its_ground_truth_pose(world):
    T_b2w = world.T_board2world
    centre = apply_T(T_b2w, np.array([[0.1, 0.14, 0.0]]))[0]
    T_c2w = look_at(centre + np.array([0.2, -0.1, 0.45]), centre)
    res = render(world.client, L515_COLOR_640x480, T_c2w)
    det = cv2.aruco.CharucoDetector(charuco_board())
    cc, ids, _, _ = det.detectBoard(cv2.cvtColor(res.rgb, cv2.COLOR_RGB2GRAY))
    assert ids is not None and len(ids) >= 20
    obj = charuco_board().getChessboardCorners()[ids.ravel()]
    ok, rvec, tvec = cv2.solvePnP(obj, cc, L515_COLOR_640x480.K, None)
    assert ok
    T_b2c = invert_T(T_c2w) @ T_b2w
    assert np.linalg.norm(tvec.ravel() - T_b2c[:3, 3]) < 0.003
    R, _ = cv2.Rodrigues(rvec)
    ang = np.degrees(np.arccos(np.clip((np.trace(R.T @ T_b2c[:3, :3]) - 1) / 2, -1, 1)))
    assert ang < 0.5


def test_depth_model_noise_grows_with_distance_and_drops_grazing_pixels():
    intr = INTR
    rng = np.random.default_rng(0)
    model = DepthNoiseModel()
    near = np.full((intr.height, intr.width), 0.4)
    far = np.full((intr.height, intr.width), 1.5)
    dn, df = model.apply(near, None, intr, rng), model.apply(far, None, intr, rng)
    s_near = np.std((dn - near)[dn > 0])
    s_far = np.std((df - far)[df > 0])
    assert 0.0003 < s_near < 0.0015 and s_far > 2.5 * s_near
    # quantised to the L515 depth unit
    q = dn[dn > 0] / model.quantum_m
    assert np.allclose(q, np.round(q), atol=1e-6)
    # a plane tilted 84 deg from the optical axis: incidence from ~69 deg to ~89 deg across the image
    v, u = np.indices((intr.height, intr.width), dtype=float)
    th = np.radians(84.0)
    xr, yr = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    den = np.sin(th) * xr + np.cos(th)
    z = np.where(den > 1e-3, np.cos(th) * 1.0 / np.maximum(den, 1e-3), 0.0)
    z[(z < 0.3) | (z > 3.0)] = 0.0
    inc = np.degrees(np.arccos(np.clip(den / np.sqrt(xr**2 + yr**2 + 1), 0, 1)))
    graze = model.apply(z, None, intr, rng)
    valid = cv2.erode((z > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # away from range cut-offs
    core = valid & (np.abs(v - intr.cy) < intr.height / 3)
    drop = graze == 0
    assert drop[core & (inc > 87.0)].mean() > 0.9
    assert drop[core & (inc < 71.0)].mean() < 0.05
    # dark pixels lose depth more often than bright ones
    rgb = np.zeros((intr.height, intr.width, 3), np.uint8)
    rgb[:, : intr.width // 2] = 200
    d = model.apply(near, rgb, intr, rng)
    assert (d[:, intr.width // 2 + 2 : -2] == 0).mean() > 0.4 > (d[:, 2 : intr.width // 2 - 2] == 0).mean()
