"""Drawing find results and grasp plans onto the camera image (NumPy + OpenCV; no Qt, no domain logic).

Colours (RGB): accepted pose green, pose below the confidence gate orange, found without a pose
(mask outline) red; grasp targets cyan with their pick order.
"""

from __future__ import annotations

import numpy as np

from sinref_app.geometry.transforms import apply_T, invert_T

ACCEPTED = (40, 220, 60)
REJECTED = (255, 160, 0)
NO_POSE = (230, 40, 40)
GRASP = (0, 220, 255)


#: label background (RGB): dark and opaque, so a green label stays readable on the green table
LABEL_BG = (20, 20, 20)
LABEL_PAD_PX = 3


def label_box(img_shape, text: str, xy, scale: float) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` pixel rectangle of a label whose text starts near ``xy`` (its baseline
    left end), moved so the whole rectangle stays inside the image (as far as the image is wide)."""
    import cv2

    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    h, w = img_shape[:2]
    bw, bh = tw + 2 * LABEL_PAD_PX, th + base + 2 * LABEL_PAD_PX
    x0 = int(min(max(int(xy[0]) - LABEL_PAD_PX, 0), max(0, w - bw)))
    y0 = int(min(max(int(xy[1]) - th - LABEL_PAD_PX, 0), max(0, h - bh)))
    return x0, y0, min(w, x0 + bw), min(h, y0 + bh)


def _label(img: np.ndarray, text: str, xy, color) -> None:
    """Coloured text on a dark box, kept inside the image (it used to run off the right edge)."""
    import cv2

    scale = 0.4 if img.shape[1] <= 400 else 0.5
    x0, y0, x1, y1 = label_box(img.shape, text, xy, scale)
    cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), LABEL_BG, -1)
    (_tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.putText(img, text, (x0 + LABEL_PAD_PX, y0 + LABEL_PAD_PX + th), cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1,
                cv2.LINE_AA)


def draw_find_report(report, references: dict, labels: bool = True) -> np.ndarray:
    """The report's frame with every found object's pose (axes + box) and (``labels``) ``name score``."""
    import cv2

    from sinref_app.estimation.overlay import draw_pose_overlay
    from sinref_app.geometry.camera import project_points

    img = np.ascontiguousarray(np.asarray(report.rgb, np.uint8).copy())
    for fo in report.objects:
        rec = references.get(fo.name)
        if fo.T_obj2cam is not None and rec is not None:
            color = ACCEPTED if fo.accepted else REJECTED
            pts, _ = rec.cloud_obj()
            img = draw_pose_overlay(img, report.intrinsics, fo.T_obj2cam, pts[:: max(1, len(pts) // 400)],
                                    rec.box_size_m, rec.box_center_m, color=color)
            uv = project_points(apply_T(fo.T_obj2cam, [np.asarray(rec.box_center_m, float)]), report.intrinsics)[0]
            if labels and np.all(np.isfinite(uv)):
                _label(img, f"{fo.name} {fo.score:.2f}", (uv[0] + 6, uv[1] - 6), color)
        elif fo.found and fo.mask is not None and np.any(fo.mask):
            m = (np.asarray(fo.mask) > 0).astype(np.uint8)
            contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, NO_POSE, 1)
            ys, xs = np.nonzero(m)
            _label(img, f"{fo.name}: {fo.reason[:30]}", (xs.mean(), ys.min() - 4), NO_POSE)
    return img


def draw_grasp_plan(report, plans, T_cam2base: np.ndarray | None = None) -> np.ndarray:
    """The find overlay's image with each planned grasp: the TCP target's axes and its pick order.

    ``plans``: objects with ``name`` and a 4x4 tool target in the base frame (``T_tcp2base`` or
    ``T_grasp2base``); drawn through ``T_cam2base`` (default: the report's).
    """
    import cv2

    from sinref_app.geometry.camera import project_points

    img = np.ascontiguousarray(np.asarray(report.rgb, np.uint8).copy())
    T_c2b = report.T_cam2base if T_cam2base is None else T_cam2base
    T_b2c = invert_T(np.asarray(T_c2b, float))
    for k, plan in enumerate(plans):
        T = grasp_pose_of(plan)
        if T is None:
            continue
        T_c = T_b2c @ T
        axes = apply_T(T_c, np.array([[0, 0, 0], [0.03, 0, 0], [0, 0.03, 0], [0, 0, 0.03]], float))
        uv = project_points(axes, report.intrinsics)
        if not np.all(np.isfinite(uv)):
            continue
        o = tuple(int(v) for v in uv[0])
        for j, col in ((1, (255, 60, 60)), (2, (60, 255, 60)), (3, (80, 120, 255))):
            cv2.line(img, o, tuple(int(v) for v in uv[j]), col, 2, cv2.LINE_AA)
        cv2.circle(img, o, 9, GRASP, 2, cv2.LINE_AA)
        _label(img, f"{k + 1}. {getattr(plan, 'name', '?')} {getattr(plan, 'width_m', 0) * 1000:.0f} mm",
               (o[0] + 12, o[1] + 18), GRASP)
    return img


def grasp_pose_of(plan) -> np.ndarray | None:
    """The plan's grasp (TCP) pose in the base frame, whatever the planner calls it."""
    for attr in ("T_grasp", "T_tcp2base", "T_grasp2base", "T_tool2base"):
        T = getattr(plan, attr, None)
        if T is not None:
            return np.asarray(T, float)
    return None
