"""The teach view frames the whole object: a proposal touching the image border makes the camera
look again from higher and farther (issue 37)."""

from __future__ import annotations

import threading
from types import SimpleNamespace as NS

import numpy as np
import pytest

from sinref_app.annotation.framing import ViewCheck, border_contact, corners_outside
from sinref_app.geometry.camera import CameraIntrinsics

K = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)


def test_border_contact_counts_only_pixels_near_the_border():
    m = np.zeros((48, 64), bool)
    m[10:20, 10:20] = True
    assert border_contact(m) == 0
    m[40:48, 30:34] = True  # runs off the bottom
    assert border_contact(m, margin_px=3) == 12


def test_corners_outside_the_image_or_behind_the_camera():
    inside = np.array([[0.0, 0.0, 0.5], [0.1, 0.1, 0.5]])
    assert corners_outside(inside, K) == 0
    assert corners_outside(np.array([[0.0, 0.3, 0.5], [0.0, 0.0, -0.2]]), K) == 2  # v = 600 > 480; behind


class FakeStaging:
    def __init__(self) -> None:
        self.asked: list[tuple] = []

    def board_centre(self):
        return np.array([0.5, 0.0, 0.0])

    def view_pose(self, target, azim_deg, elev_deg, dist, up=(0.0, 0.0, 1.0)):
        self.asked.append((np.asarray(target, float), azim_deg, elev_deg, dist))
        T = np.eye(4)
        T[:3, 3] = [float(dist), float(elev_deg), float(azim_deg)]  # a token pose that names the view
        return T


class FakeSession:
    def __init__(self) -> None:
        self.T = np.eye(4)
        self.T_cam2flange = np.eye(4)
        self.moves: list[np.ndarray] = []
        self.stopped = threading.Event()
        self.robot = NS(fault=None)
        self.auto_recover = False

    def capture_posed(self):
        return NS(rgb=None, depth_m=None, intrinsics=K, at=self.T.copy()), self.T.copy()

    def reachable(self, T):
        return True

    def go_to_view(self, T):
        self.moves.append(np.asarray(T).copy())
        self.T = np.asarray(T).copy()

    def check_stopped(self):
        pass


def _checks(monkeypatch, verdicts):
    import sinref_app.annotation.framing as framing

    it = iter(verdicts)
    monkeypatch.setattr(framing, "check_view", lambda *a, **k: next(it))


def _cut(px=500):
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.05, 0.45]
    return ViewCheck(False, px, 2, T, np.array([0.07, 0.156, 0.15]), "the object touches the image border")


def test_a_cut_off_object_makes_the_camera_look_from_higher_and_farther(monkeypatch):
    from sinref_app.app.teach import TEACH_VIEWS, frame_whole_object

    _checks(monkeypatch, [_cut(), ViewCheck(True, 0, 0, np.eye(4), np.ones(3) * 0.1)])
    session, staging = FakeSession(), FakeStaging()
    out = frame_whole_object(session, board=None, staging=staging, name="cracker")
    assert out.looks == 2 and out.checks[-1].ok and not out.notes
    _target, _az, elev, dist = staging.asked[0]
    assert elev > TEACH_VIEWS[0][1] and dist > TEACH_VIEWS[0][2]
    assert len(session.moves) == 1 and np.allclose(out.T_flange2base, session.moves[0])  # the frame of the new view


def test_a_clear_first_view_does_not_move(monkeypatch):
    from sinref_app.app.teach import frame_whole_object

    _checks(monkeypatch, [ViewCheck(True, 0, 0, np.eye(4), np.ones(3) * 0.1)])
    session, staging = FakeSession(), FakeStaging()
    out = frame_whole_object(session, board=None, staging=staging)
    assert out.looks == 1 and session.moves == [] and staging.asked == []


def test_when_every_view_is_cut_the_least_cut_frame_is_kept_and_said(monkeypatch):
    from sinref_app.app.teach import MAX_LOOKS, frame_whole_object

    _checks(monkeypatch, [_cut(900), _cut(100), _cut(400), _cut(700)])
    session, staging = FakeSession(), FakeStaging()
    out = frame_whole_object(session, board=None, staging=staging, name="tall")
    assert out.looks == 1 + MAX_LOOKS
    assert out.checks.index(min(out.checks, key=lambda c: c.badness)) == 1
    assert np.allclose(session.T, session.moves[0])  # back at the least-cut view
    assert out.notes and "no view showed the whole object" in out.notes[0]
    elevs = [a[2] for a in staging.asked[::3]]
    assert elevs == sorted(elevs) and len(set(elevs)) == MAX_LOOKS  # each step higher


@pytest.mark.parametrize("size", [(0.07, 0.156, 0.215), (0.3, 0.3, 0.3)])
def test_the_distance_fits_the_box_in_the_view(size):
    from sinref_app.app.teach import FILL_SHARE, _fit_distance

    d = _fit_distance(size, K)
    r = 0.5 * np.linalg.norm(size)
    half = np.arctan(0.5 * K.height / K.fy)
    assert np.degrees(np.arctan(r / d)) == pytest.approx(np.degrees(half * FILL_SHARE))
