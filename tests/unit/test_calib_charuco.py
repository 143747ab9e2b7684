"""ChArUco detection and board pose on the real OpenCV tutorial photos and on rendered boards."""

from __future__ import annotations

import json
from dataclasses import replace

from sinref_app.paths import shared_data_root

import numpy as np
import pytest

from sinref_app.calibration.board_pose import check_corner_geometry, estimate_board_pose
from sinref_app.calibration.boards import load_board
from sinref_app.calibration.camera_model import CameraModel, load_camera
from sinref_app.calibration.charuco import detect_board, draw_detection
from sinref_app.calibration.errors import BadGeometryError, NoBoardError, TooFewCornersError, TooFewPosesError
from sinref_app.calibration.intrinsics import calibrate_intrinsics
from sinref_app.calibration.synthetic import RenderSettings, render_board_view
from sinref_app.errors import CalibrationError
from sinref_app.geometry.transforms import look_at, invert_T, make_T, rotation_error_deg, rotvec_to_R
from sinref_app.io.images import read_rgb

PHOTOS = shared_data_root() / "calib" / "charuco_photos"


@pytest.fixture(scope="module")
def tutorial():
    spec = load_board(PHOTOS / "board.json")
    meta = json.loads((PHOTOS / "board.json").read_text())
    cam = load_camera(PHOTOS / "tutorial_camera_charuco.yml")
    dets = {f.name: detect_board(read_rgb(f), spec) for f in sorted(PHOTOS.glob("*.jpg"))}
    return spec, meta, cam, dets


def test_every_corner_found_in_the_four_full_board_photos(tutorial):
    spec, meta, _, dets = tutorial
    assert meta["full_board_images"] == ["img_00.jpg", "img_01.jpg", "img_02.jpg", "img_03.jpg"]
    for name in meta["full_board_images"]:
        d = dets[name]
        assert d.n_corners == 24 and d.n_markers == 17 and d.is_full_board, name
        assert sorted(d.corner_ids.tolist()) == list(range(24))
    occl = dets["chocclusion_original.jpg"]
    assert 0 < occl.n_corners < 24 and not occl.is_full_board


def test_pose_and_reprojection_error_on_real_photos(tutorial):
    spec, meta, cam, dets = tutorial
    for name in meta["full_board_images"]:
        pose = estimate_board_pose(dets[name], cam, what=name)
        assert pose.rms_px < 0.5, (name, pose.rms_px)
        assert pose.errors_px.shape == (24,)
        # SOURCE.md: the board is 0.41-0.46 m from the camera
        assert 0.38 < np.linalg.norm(pose.T_board2cam[:3, 3]) < 0.48
        # board z points into the board, away from the camera: its z axis has a positive camera-z part
        assert pose.T_board2cam[2, 2] > 0.5


def test_intrinsics_from_the_four_photos_match_the_shipped_calibration(tutorial):
    spec, meta, cam, dets = tutorial
    res = calibrate_intrinsics([dets[n] for n in meta["full_board_images"]], names=meta["full_board_images"])
    i, ref = res.camera.intrinsics, cam.intrinsics
    assert res.rms_px < 0.3 and len(res.per_view_rms_px) == 4
    assert i.fx == pytest.approx(ref.fx, rel=0.02) and i.fy == pytest.approx(ref.fy, rel=0.02)
    assert abs(i.cx - ref.cx) < 5 and abs(i.cy - ref.cy) < 5
    with pytest.raises(TooFewPosesError):
        calibrate_intrinsics([dets["img_00.jpg"], dets["img_01.jpg"]])


def test_wrong_dictionary_gives_no_board_error(tutorial):
    with pytest.raises(NoBoardError, match="DICT_5X5_100"):
        detect_board(read_rgb(PHOTOS / "img_00.jpg"), load_board("sinref_a4_5x7"), what="img_00.jpg")
    blank = np.full((480, 640), 200, np.uint8)
    with pytest.raises(NoBoardError, match="no ChArUco board"):
        detect_board(blank, load_board("opencv_tutorial_5x7"))
    assert detect_board(blank, load_board("opencv_tutorial_5x7"), require=False).n_corners == 0


def _subset(det, keep):
    keep = np.asarray(keep)
    return replace(det, corner_ids=det.corner_ids[keep], corners_px=det.corners_px[keep],
                   object_points_m=det.object_points_m[keep])


def test_too_few_and_collinear_corners_are_refused(tutorial):
    spec, _, cam, dets = tutorial
    d = dets["img_00.jpg"]
    order = np.argsort(d.corner_ids)
    with pytest.raises(TooFewCornersError, match="only 4"):
        estimate_board_pose(_subset(d, order[:4]), cam)
    row = [k for k in order if d.corner_ids[k] < 4]  # the first row of corners: collinear
    with pytest.raises(BadGeometryError, match="collinear"):
        check_corner_geometry(_subset(d, row), min_corners=4)
    two_rows = [k for k in order if d.corner_ids[k] < 8]
    check_corner_geometry(_subset(d, two_rows))  # 8 corners in two rows span an area


def test_wrong_image_size_for_intrinsics(tutorial):
    spec, _, cam, dets = tutorial
    other = CameraModel.from_K(cam.K * [[2], [2], [1]], 1280, 960)
    with pytest.raises(CalibrationError, match="intrinsics are for 1280x960"):
        estimate_board_pose(dets["img_00.jpg"], other)


def test_rendered_board_pose_recovered(tmp_path):
    spec = load_board("sinref_a4_5x7")
    cam = CameraModel.from_K([[900, 0, 639.5], [0, 900, 479.5], [0, 0, 1]], 1280, 960)
    rng = np.random.default_rng(7)
    centre = spec.centre_m()
    for k in range(4):
        # camera 0.45 m from the board centre, tilted up to ~30 deg, board frame = world
        eye = centre + np.array([0.12 * np.cos(k), 0.12 * np.sin(k), -0.45])
        T_cam2board = look_at(eye, centre, up=(0, -1, 0)) @ make_T(rotvec_to_R([0, 0, 0.3 * k]), [0, 0, 0])
        T_true = invert_T(T_cam2board)
        img = render_board_view(spec, cam, T_true, rng, RenderSettings(noise_sigma=3.0))
        det = detect_board(img, spec, cam.K)
        assert det.is_full_board
        pose = estimate_board_pose(det, cam)
        assert pose.rms_px < 0.2
        assert np.linalg.norm(pose.T_board2cam[:3, 3] - T_true[:3, 3]) < 1e-3
        assert rotation_error_deg(pose.T_board2cam[:3, :3], T_true[:3, :3]) < 0.1
    drawn = draw_detection(np.dstack([img] * 3), det, pose.T_board2cam, cam.K)
    assert drawn.shape == (960, 1280, 3) and drawn.dtype == np.uint8
    # axes are drawn in colour at the board origin: some pixels are strongly red (x axis)
    r, g, b = drawn[..., 0].astype(int), drawn[..., 1].astype(int), drawn[..., 2].astype(int)
    assert np.count_nonzero((r > 200) & (g < 60) & (b < 60)) > 50


def test_intrinsics_recovered_from_rendered_views():
    spec = load_board("sinref_a4_5x7")
    truth = CameraModel.from_K([[820, 0, 655.0], [0, 815, 470.0], [0, 0, 1]], 1280, 960)
    rng = np.random.default_rng(11)
    centre = spec.centre_m()
    dets = []
    for k in range(8):
        a = 2 * np.pi * k / 8
        eye = centre + np.array([0.2 * np.cos(a), 0.2 * np.sin(a), -0.42 - 0.03 * (k % 3)])
        T_true = invert_T(look_at(eye, centre, up=(0, -1, 0)) @ make_T(rotvec_to_R([0, 0, 0.4 * np.sin(k)]), [0, 0, 0]))
        dets.append(detect_board(render_board_view(spec, truth, T_true, rng), spec))
    res = calibrate_intrinsics(dets, n_dist=0)
    i = res.camera.intrinsics
    assert res.rms_px < 0.2 and res.camera.dist == ()
    assert i.fx == pytest.approx(820, rel=5e-3) and i.fy == pytest.approx(815, rel=5e-3)
    assert abs(i.cx - 655) < 2 and abs(i.cy - 470) < 2
