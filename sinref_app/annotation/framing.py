"""Is the whole object in the picture? The proposal's mask against the image border.

A tall object seen from the teach view can run off the image (the cracker box's lower part): the
proposal then fits the visible part only (7 x 156 x 152 mm for a 71 x 156 x 215 mm box) and the
operator needs dozens of presses. :func:`border_contact` counts the object's pixels within
``margin_px`` of the image border, and the box corners that project outside the image;
:func:`check_view` runs the annotator's proposal on a frame and says whether the view frames the
whole object. Pixel coordinates: OpenCV's (u right, v down, pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: object pixels closer than this to the image border count as touching it
BORDER_MARGIN_PX = 3


def border_contact(mask: np.ndarray, margin_px: int = BORDER_MARGIN_PX) -> int:
    """How many ``mask`` pixels lie within ``margin_px`` of the image border (0: clear of it)."""
    m = np.asarray(mask, bool)
    if m.ndim != 2 or m.size == 0:
        return 0
    k = max(1, int(margin_px))
    edge = np.zeros_like(m)
    edge[:k, :] = edge[-k:, :] = True
    edge[:, :k] = edge[:, -k:] = True
    return int(np.count_nonzero(m & edge))


def corners_outside(corners_cam: np.ndarray, intrinsics) -> int:
    """How many (N, 3) camera-frame points (m) project outside the image or lie behind the camera."""
    P = np.asarray(corners_cam, float).reshape(-1, 3)
    z = P[:, 2]
    behind = z <= 1e-6
    zs = np.where(behind, 1.0, z)
    u = intrinsics.fx * P[:, 0] / zs + intrinsics.cx
    v = intrinsics.fy * P[:, 1] / zs + intrinsics.cy
    out = behind | (u < -0.5) | (v < -0.5) | (u > intrinsics.width - 0.5) | (v > intrinsics.height - 0.5)
    return int(np.count_nonzero(out))


@dataclass(frozen=True)
class ViewCheck:
    """One frame's verdict. ``ok``: the proposal exists and neither its mask touches the border nor
    a box corner leaves the image. ``border_px`` / ``corners_out``: how badly it is cut;
    ``T_box2cam`` and ``size_m``: the proposed box (camera frame, m), None without a proposal;
    ``reason``: why not ok."""

    ok: bool
    border_px: int = 0
    corners_out: int = 0
    T_box2cam: np.ndarray | None = None
    size_m: np.ndarray | None = None
    reason: str = ""

    @property
    def badness(self) -> tuple[int, int, int]:
        """Sort key: a frame without a proposal is worst, then the more cut one."""
        return (0 if self.T_box2cam is not None else 1, self.border_px, self.corners_out)


def check_session(session, margin_px: int = BORDER_MARGIN_PX) -> ViewCheck:
    """:class:`ViewCheck` of an :class:`~sinref_app.annotation.session.AnnotationSession`'s current box."""
    from sinref_app.geometry.transforms import apply_T

    T_b2c = session.observation.T_board2cam
    box = session.box
    T_box2cam = box.T_obj2cam(T_b2c)
    n_border = border_contact(session.mask(), margin_px)
    n_out = corners_outside(apply_T(T_box2cam, box.corners_obj()), session.intrinsics)
    ok = n_border == 0 and n_out == 0
    reason = "" if ok else (f"the object touches the image border ({n_border} px"
                            + (f", {n_out} box corners outside the image" if n_out else "") + ")")
    return ViewCheck(ok, n_border, n_out, T_box2cam, np.asarray(box.size_m, float), reason)


def check_view(rgb: np.ndarray, depth_m: np.ndarray, intrinsics, board, margin_px: int = BORDER_MARGIN_PX) -> ViewCheck:
    """Run the annotator's proposal on a frame and check it (:func:`check_session`); a frame the
    annotator cannot use (no board, nothing on it) is not ok, with the annotator's reason."""
    from sinref_app.annotation.session import AnnotationSession
    from sinref_app.errors import SinrefError

    try:
        s = AnnotationSession.start(rgb, depth_m, intrinsics, board, name="view-check")
    except SinrefError as e:
        return ViewCheck(False, reason=str(e))
    return check_session(s, margin_px)


__all__ = ["BORDER_MARGIN_PX", "ViewCheck", "border_contact", "check_session", "check_view", "corners_outside"]
