"""The annotator warns when the object touches the image border (issue 37)."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np

from sinref_app.annotation.box import Box
from sinref_app.geometry.camera import CameraIntrinsics


def _fake_session(mask):
    K = CameraIntrinsics(fx=300.0, fy=300.0, cx=31.5, cy=23.5, width=64, height=48)
    T_board2cam = np.eye(4)
    T_board2cam[2, 3] = 1.0  # the board 1 m in front: a 5 cm box projects well inside the image
    box = Box((0.0, 0.0, 0.025), (0.05, 0.05, 0.05), 0.0)
    return NS(observation=NS(T_board2cam=T_board2cam), box=box, mask=lambda: mask, intrinsics=K)


def test_the_annotator_warns_when_the_mask_touches_the_border(qtbot):
    from sinref_app.ui.annotator_widget import AnnotatorWidget

    w = AnnotatorWidget(preview=False)
    qtbot.addWidget(w)
    clear = np.zeros((48, 64), bool)
    clear[20:28, 28:36] = True
    w.session = _fake_session(clear)
    assert w.warn_if_cut_off() is None and w.border_warning is None
    cut = clear.copy()
    cut[28:48, 30:34] = True  # runs off the bottom of the image
    w.session = _fake_session(cut)
    text = w.warn_if_cut_off()
    assert text is not None and "image border" in text and text == w.status.text()
    w.session = None
