"""Mouse drags in the annotator widget move the box by the expected millimetres (issue 37): a
simulated frame of an object on the board, the widget offscreen, press-move-release on its image."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt

URL = "sim://annot-drag?objects=ycb:004_sugar_box&scale=0.5"
NAME = "004_sugar_box"


@pytest.fixture(scope="module")
def frame():
    from sinref_app.drivers.sim import staging
    from sinref_app.drivers.sim.cell import close_cell, get_cell

    cell = get_cell(URL)
    try:
        snap, _ = staging.staged_view(cell, NAME, yaw=0.5)
        yield snap
    finally:
        close_cell(URL)


def _widget(qtbot, frame, tmp_path):
    from sinref_app.annotation.store import open_session
    from sinref_app.ui.annotator_widget import AnnotatorWidget

    session, _ = open_session(frame.rgb, frame.depth_m, frame.intrinsics, "opencv_tutorial_5x7", name=NAME,
                              out=tmp_path / "sugar")
    w = AnnotatorWidget(session, out=tmp_path / "sugar", preview=False)
    qtbot.addWidget(w)
    w.resize(1200, 620)
    w.show()
    qtbot.waitExposed(w)
    w.refresh()
    return w


def _drag(qtbot, w, p_from_up, p_to_up):
    """Press on the projection of ``p_from_up``, move, release on that of ``p_to_up`` (up frame, m);
    returns the image pixels the widget saw (integer widget positions)."""
    from sinref_app.annotation.drag import project_up

    s = w.session
    a, b = project_up(np.array([p_from_up, p_to_up]), s.observation.T_board2cam, s.intrinsics)
    view = w.image_view
    pa = QPoint(*[round(v) for v in view.to_widget(*a)])
    pb = QPoint(*[round(v) for v in view.to_widget(*b)])
    qtbot.mousePress(view, Qt.MouseButton.LeftButton, pos=pa)
    qtbot.mouseMove(view, pos=(pa + pb) / 2)
    qtbot.mouseMove(view, pos=pb)
    qtbot.mouseRelease(view, Qt.MouseButton.LeftButton, pos=pb)
    return view.to_image(pa.x(), pa.y()), view.to_image(pb.x(), pb.y())


def test_dragging_the_centre_moves_the_box_by_the_dragged_millimetres(qtbot, frame, tmp_path):
    from sinref_app.annotation.drag import Handle, drag_box

    w = _widget(qtbot, frame, tmp_path)
    s = w.session
    box0, presses0 = s.box, s.presses
    target = box0.centre + [0.02, 0.0, 0.0]
    uv0, uv1 = _drag(qtbot, w, box0.centre, target)
    assert s.presses == presses0 + 1  # one undoable step
    assert s.box == drag_box(box0, s.observation.T_board2cam, s.intrinsics, Handle("centre"), uv0, uv1)
    moved = s.box.centre - box0.centre
    assert abs(moved[0] - 0.02) < 0.004 and abs(moved[1]) < 0.004 and moved[2] == 0.0  # to a pixel's size
    assert s.box.size_m == box0.size_m
    w.session.undo()
    assert s.box == box0


def test_dragging_the_top_face_raises_the_box(qtbot, frame, tmp_path):
    w = _widget(qtbot, frame, tmp_path)
    s = w.session
    box0 = s.box
    from sinref_app.annotation.drag import TOP_OFFSET_M

    top = box0.centre + [0.0, 0.0, box0.size[2] / 2 + TOP_OFFSET_M]  # the top handle
    _drag(qtbot, w, top, top + [0.0, 0.0, 0.02])
    grown = s.box.size[2] - box0.size[2]
    assert 0.015 < grown < 0.025
    assert s.box.centre[2] - s.box.size[2] / 2 == pytest.approx(box0.centre[2] - box0.size[2] / 2, abs=1e-9)
