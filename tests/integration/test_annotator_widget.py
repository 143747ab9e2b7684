"""The annotator widget driven offscreen with pytest-qt on a simulated frame (object standing on the
sim cell's board): the simulated operator presses keys (qtbot.keyClick) until the box is within
5 mm / 2 deg of the object's true extent, saves, and the geometric estimator then finds the object
in another simulated view with that reference (relative motion within 0.1 d, ADD).

Ground truth is used only to score and to drive the simulated operator; the query mask is the
renderer's segmentation (stand-in for an instance segmenter, as in the demo).
"""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import Qt

from sinref_app.annotation.sim_operator import operator_for_sim_object
from sinref_app.annotation.store import load_object_views, open_session, read_autosave
from sinref_app.geometry.transforms import invert_T, make_T, rotvec_to_R
from sinref_app.io.reference import load_reference
from sinref_app.metrics.pose_errors import add
from sinref_app.ui.annotator_widget import AnnotatorWidget, qt_key_for
from sinref_app.annotation.nudges import binding_for

BOARD = "opencv_tutorial_5x7"
URL = "sim://annot-widget?objects=ycb:004_sugar_box&scale=0.5"
NAME = "004_sugar_box"


@pytest.fixture(scope="module")
def cell():
    from sinref_app.drivers.sim.cell import close_cell, get_cell

    c = get_cell(URL)
    yield c
    close_cell(URL)


def _keys(qtbot, widget):
    def press(session, action):
        key, coarse = binding_for(action)
        qtbot.keyClick(widget, qt_key_for(key), Qt.KeyboardModifier.ShiftModifier if coarse else Qt.KeyboardModifier.NoModifier)
    return press


def _rel_add(T_est_q, T_ref_annot, T_r_true, T_q_true, pts):
    """ADD of the estimated relative motion applied to the true reference pose (frame-independent)."""
    return add(T_est_q @ invert_T(T_ref_annot) @ T_r_true, T_q_true, pts)


def test_widget_reaches_tolerance_saves_and_the_reference_finds_the_object(qtbot, cell, tmp_path):
    from sinref_app.drivers.sim import staging
    from sinref_app.drivers.sim.staging import asset_for
    from sinref_app.app.estimators import make_estimator

    snap, T_r = staging.staged_view(cell, NAME, yaw=0.5)
    out = tmp_path / "sugar"
    session, _ = open_session(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, out=out)
    w = AnnotatorWidget(session, out=out)
    qtbot.addWidget(w)
    w.show()
    op = operator_for_sim_object(cell, NAME, press=_keys(qtbot, w))
    presses = op(session)
    assert op.box_error(session.box).within(), op.box_error(session.box)
    assert 0 < presses <= 25 and session.presses == presses  # every press arrived through the widget's keys
    assert read_autosave(out)["presses"] == presses  # autosaved after every key
    w.render_preview_now()
    assert w.preview_box == session.box and w.preview_view.image is not None
    assert w.preview_view.image.std() > 5  # something was drawn
    with qtbot.waitSignal(w.saved, timeout=10000):
        qtbot.keyClick(w, Qt.Key.Key_S, Qt.KeyboardModifier.ControlModifier)
    ref = load_reference(out)
    assert read_autosave(out) is None

    # the object is put down elsewhere, turned; another view; the estimator with the annotator's reference
    asset = asset_for(cell, NAME)
    R = rotvec_to_R([0.0, 0.0, 1.1]) @ T_r[:3, :3]
    staging.restore(cell, NAME, make_T(R, [0.55, 0.05, T_r[2, 3] + 0.004]), settle_steps=240)
    T_q_obj = cell.object_pose(NAME)
    T_cam_q = staging.camera_pose_looking_at(T_q_obj[:3, 3] + [0, 0, 0.03], 150.0, 60.0, 0.5)
    q = staging.snapshot(cell, T_cam_q, noise_seed=7)
    mask = q.seg == cell.objects[NAME]
    est = make_estimator("geometric").estimate(ref, q.rgb, q.depth_m, q.intrinsics, mask)
    assert est.ok, est.reason
    err = _rel_add(est.T_obj2cam, ref.T_obj2cam, invert_T(snap.T_cam2world) @ T_r, invert_T(T_cam_q) @ T_q_obj,
                   asset.vertices[::20])
    assert err < 0.1 * asset.diameter, (err, asset.diameter)


def test_add_view_registers_a_second_view_in_the_same_object_frame(qtbot, cell, tmp_path):
    from sinref_app.annotation.onboard import onboard_view
    from sinref_app.drivers.sim import staging
    from sinref_app.drivers.sim.staging import asset_for

    snap1, T = staging.staged_view(cell, NAME, yaw=-0.3)
    out = tmp_path / "sugar"
    op = operator_for_sim_object(cell, NAME)
    first = onboard_view(snap1.rgb, snap1.depth_m, snap1.intrinsics, BOARD, name=NAME, operator=op, out=out)
    snap2 = staging.snapshot(cell, staging.board_camera_pose(cell, azim_deg=215.0, elev_deg=55.0), noise_seed=2)
    from sinref_app.annotation.session import AnnotationSession

    s2 = AnnotationSession.start(snap2.rgb, snap2.depth_m, snap2.intrinsics, BOARD, name=NAME)
    w = AnnotatorWidget(s2, object_dir=out, preview=False)
    qtbot.addWidget(w)
    assert w.register_view(), w.status.text()
    assert w.image_view.image is not None and w.accept_btn.isEnabled()
    with qtbot.waitSignal(w.saved, timeout=10000):
        w.accept_btn.click()
    views = load_object_views(out)
    assert len(views) == 2
    # both views in one object frame: the second's pose = the camera motion applied to the first's
    T_motion = invert_T(snap2.T_cam2world) @ snap1.T_cam2world
    asset = asset_for(cell, NAME)
    pts_obj = views[0].cloud_obj()[0][::10]
    err = add(views[1].T_obj2cam, T_motion @ views[0].T_obj2cam, pts_obj)
    assert err < 0.1 * asset.diameter, err


def test_errors_are_shown_in_the_widget_and_the_work_is_kept(qtbot, cell, tmp_path):
    from sinref_app.drivers.sim import staging

    snap, _ = staging.staged_view(cell, NAME, yaw=0.1)
    out = tmp_path / "sugar"
    session, _ = open_session(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, out=out)
    w = AnnotatorWidget(session, out=out, preview=False)
    qtbot.addWidget(w)
    qtbot.keyClick(w, Qt.Key.Key_Right)
    (tmp_path / "a_file").write_text("x")
    w.out = tmp_path / "a_file" / "sugar"  # a folder below a file: not writable, even for root
    with qtbot.waitSignal(w.error, timeout=5000):
        assert not w.save()
    assert "not saved" in w.status.text() and "kept" in w.status.text()
    assert read_autosave(out)["presses"] == 1


def test_a_bad_frame_is_reported_in_the_widget(qtbot, cell, tmp_path):
    from sinref_app.drivers.sim import staging

    snap, _ = staging.staged_view(cell, NAME, yaw=0.2)
    w = AnnotatorWidget(preview=False)
    qtbot.addWidget(w)
    with qtbot.waitSignal(w.error, timeout=5000):
        assert not w.open_frame(np.full_like(snap.rgb, 90), snap.depth_m, snap.intrinsics, BOARD, name=NAME,
                                out=tmp_path / "x")
    assert "no ChArUco board" in w.status.text() and w.session is None
    assert w.open_frame(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, out=tmp_path / "sugar")
    qtbot.keyClick(w, Qt.Key.Key_Up)
    other = staging.snapshot(cell, staging.board_camera_pose(cell, azim_deg=170.0), noise_seed=9)
    w2 = AnnotatorWidget(preview=False)
    qtbot.addWidget(w2)
    assert not w2.open_frame(other.rgb, other.depth_m, other.intrinsics, BOARD, name=NAME, out=tmp_path / "sugar")
    assert "another frame" in w2.status.text()
    assert read_autosave(tmp_path / "sugar")["presses"] == 1
