"""The annotation model on a simulated frame: an object standing on the sim cell's board.

Half-size images (scale=0.5) keep it fast. Ground truth is used only to score (the true box, the
renderer's segmentation).
"""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.annotation.session import AnnotationSession
from sinref_app.annotation.sim_operator import operator_for_sim_object
from sinref_app.annotation.store import (Autosaver, discard_autosave, load_object_views, open_session, read_autosave,
                                         resume_session, save_annotation, wip_dir)
from sinref_app.annotation.nudges import Action
from sinref_app.errors import (AutosaveMismatchError, BoardNotVisibleError, InvalidDepthError, ObjectNotFoundError,
                               OutputNotWritableError)
from sinref_app.io.reference import load_reference

BOARD = "opencv_tutorial_5x7"
URL = "sim://annot-unit?objects=ycb:009_gelatin_box&scale=0.5"
NAME = "009_gelatin_box"


@pytest.fixture(scope="module")
def cell():
    from sinref_app.drivers.sim.cell import close_cell, get_cell

    c = get_cell(URL)
    yield c
    close_cell(URL)


@pytest.fixture(scope="module")
def frame(cell):
    from sinref_app.drivers.sim import staging

    snap, T = staging.staged_view(cell, NAME, yaw=0.4)
    op = operator_for_sim_object(cell, NAME)
    return snap, op


def _start(snap, **kw):
    return AnnotationSession.start(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, **kw)


def test_proposal_is_close_to_the_true_box(frame):
    snap, op = frame
    s = _start(snap)
    e = op.box_error(s.proposal.box)
    # the hidden far sides and silhouette pixels make the proposal a few mm small; 1.5 cm bounds
    # it with margin (measured ~2 mm / ~6 mm / 0.1 deg at full size)
    assert e.pos_m < 0.010 and e.size_m < 0.015 and e.yaw_deg < 3.0, e
    assert s.observation.rms_px < 1.0


def test_simulated_operator_reaches_tolerance_and_undo_redo_walk_the_history(frame):
    snap, op = frame
    s = _start(snap)
    presses = op(s)
    assert op.box_error(s.box).within() and 0 <= presses <= 25
    final = s.box
    for _ in range(presses):
        s.undo()
    assert s.box == s.proposal.box and not s.can_undo()
    for _ in range(presses):
        s.redo()
    assert s.box == final and not s.can_redo()
    s.undo()
    s.apply(Action("move", 2, 1))  # a new action drops the redo tail
    assert not s.can_redo() and s.presses == presses


def test_mask_is_the_object_and_the_record_is_a_valid_reference(frame, tmp_path):
    snap, op = frame
    s = _start(snap)
    op(s)
    m = s.mask()
    from sinref_app.drivers.sim.cell import get_cell

    truth = snap.seg == get_cell(URL).objects[NAME]
    iou = (m & truth).sum() / (m | truth).sum()
    assert iou > 0.8, iou
    rec = s.to_record()
    assert np.allclose(rec.box_center_m, 0) and np.allclose(rec.box_size_m, s.box.size)
    # the object frame's z is the board normal pointing up (towards the camera on this view)
    z_cam = rec.T_obj2cam[:3, 2]
    assert z_cam @ (-rec.T_obj2cam[:3, 3]) > 0
    out = save_annotation(s, tmp_path / "ref")
    back = load_reference(out)
    assert np.allclose(back.T_obj2cam, rec.T_obj2cam, atol=1e-9)
    hist = __import__("json").loads((out / "annotation.json").read_text())
    assert hist["presses"] == s.presses and len(hist["steps"]) == s.presses + 1
    assert not wip_dir(out).exists()
    assert len(load_object_views(out)) == 1


def test_autosave_reopens_the_same_frame_and_refuses_another(frame, tmp_path, cell):
    snap, _ = frame
    out = tmp_path / "ref"
    s, resumed = open_session(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, out=out)
    assert not resumed
    for a in (Action("move", 0, 1, True), Action("grow", 1, 1), Action("yaw", 2, -1)):
        s.apply(a)
    s.undo()
    saver = next(h for h in s.on_change if isinstance(h, Autosaver))
    assert saver.writes == 5  # the proposal, three nudges, one undo
    s2, resumed = open_session(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, out=out)
    assert resumed and s2.box == s.box and s2.index == 2 and s2.can_redo()
    s3 = resume_session(out)  # from the autosaved frame itself (camera sources)
    assert s3.box == s.box
    from sinref_app.drivers.sim import staging

    other = staging.snapshot(cell, staging.board_camera_pose(cell, azim_deg=170.0), noise_seed=3)
    with pytest.raises(AutosaveMismatchError, match="another frame"):
        open_session(other.rgb, other.depth_m, other.intrinsics, BOARD, name=NAME, out=out)
    assert read_autosave(out)["index"] == 2  # kept
    moved = discard_autosave(out)
    assert moved.exists() and read_autosave(out) is None


def test_errors_are_typed(frame, cell, tmp_path):
    snap, _ = frame
    with pytest.raises(InvalidDepthError):
        _start(type(snap)(snap.rgb, np.zeros_like(snap.depth_m), snap.seg, snap.T_cam2world, snap.intrinsics))
    with pytest.raises(InvalidDepthError):
        AnnotationSession.start(snap.rgb, None, snap.intrinsics, BOARD, name=NAME)
    blank = np.full_like(snap.rgb, 90)
    with pytest.raises(BoardNotVisibleError, match="no ChArUco board"):
        AnnotationSession.start(blank, snap.depth_m, snap.intrinsics, BOARD, name=NAME)
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(OutputNotWritableError):
        open_session(snap.rgb, snap.depth_m, snap.intrinsics, BOARD, name=NAME, out=tmp_path / "a_file" / "ref")


def test_no_object_on_the_board_and_object_beside_it(cell):
    from sinref_app.drivers.sim import staging

    T0 = cell.object_pose(NAME)
    try:
        staging.park(cell, NAME)
        empty = staging.snapshot(cell, staging.board_camera_pose(cell))
        with pytest.raises(ObjectNotFoundError, match="no object"):
            _start(empty)
        staging.place_on_board(cell, NAME, 0.0, offset_m=(0.0, 0.24))  # 5 cm beside the board's side
        beside = staging.snapshot(cell, staging.board_camera_pose(cell))
        with pytest.raises(ObjectNotFoundError, match="near the board but not on it"):
            _start(beside)
    finally:
        staging.restore(cell, NAME, T0)


def test_an_object_overhanging_the_board_is_proposed_whole(cell):
    from sinref_app.drivers.sim import staging

    T0 = cell.object_pose(NAME)
    try:
        # the board spans +-14 cm in world y around its centre: this stands the box across its side edge
        staging.place_on_board(cell, NAME, 0.2, offset_m=(0.03, 0.14))
        snap = staging.snapshot(cell, staging.board_camera_pose(cell))
        op = operator_for_sim_object(cell, NAME)
        e = op.box_error(_start(snap).proposal.box)
        assert e.pos_m < 0.010 and e.size_m < 0.015 and e.yaw_deg < 3.0, e
    finally:
        staging.restore(cell, NAME, T0)
