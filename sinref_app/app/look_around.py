"""Look around things: fuse the views of one pick cycle and look at what none of them explained.

During one pick cycle (the scene unchanged: the find view, the extra views, the looks again) every
find frame is fused (:class:`sinref_app.geometry.fusion.SceneFusion`). The fused surface

- replaces the single frame in the pose planner's collision checks (what one view hid behind a
  part or a block is there in another);
- proposes parts: when objects are still "not found" after the fixed views, a cluster of the
  fused surface that no estimated object's box explains (:func:`unexplained_parts`) is looked at
  from where the fused scene hides it least (:func:`view_of_part`), and found again from there.

No ground truth is used. Frames: base frame, metres.
"""

from __future__ import annotations

import numpy as np

from sinref_app.app.cell import CellSession
from sinref_app.app.find import FindReport
from sinref_app.geometry.fusion import FusedPart, SceneFusion, best_view_of, fused_parts, voxel_unique
from sinref_app.geometry.transforms import invert_T
from sinref_app.grasping.viewpoint import camera_clearance_ok

#: a fused part is worth a look when it is about the size of a graspable part (m)
PART_EXTENT_M = (0.02, 0.25)
#: ... and at most this fraction of its points lies inside an estimated object's box
EXPLAINED_MAX = 0.4
#: the estimated boxes are grown by this much (m) for the pose's error
BOX_MARGIN_M = 0.015
#: the planner's collision points: one per this voxel (m)
PLANNER_VOXEL_M = 0.006


class CycleFusion:
    """The fusion of one pick cycle; ``reset()`` when the scene changed (a pick was tried)."""

    def __init__(self) -> None:
        self.fusion = SceneFusion()
        self.looked: list[np.ndarray] = []  # centroids already looked at in this cycle

    def reset(self) -> None:
        self.fusion = SceneFusion()
        self.looked = []

    def add(self, report: FindReport) -> None:
        self.fusion.integrate(report.rgb, report.depth_m, report.intrinsics, report.T_cam2base, stride=2)

    def planner_points(self) -> np.ndarray | None:
        """The fused points for the planner's collision checks, None until two views were fused
        (one view: the planner uses that frame itself)."""
        if self.fusion.frames < 2:
            return None
        return voxel_unique(self.fusion.points_base(), PLANNER_VOXEL_M)


def _inside_boxes(P: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    inside = np.zeros(len(P), bool)
    for T_obj2base, size, centre in boxes:
        Q = (P - T_obj2base[:3, 3]) @ T_obj2base[:3, :3] - centre
        inside |= np.all(np.abs(Q) <= size / 2 + BOX_MARGIN_M, axis=1)
    return inside


def unexplained_parts(cycle: CycleFusion, reports: list[FindReport], references: dict) -> list[FusedPart]:
    """Fused parts about a part's size that no estimated object (of any find of this cycle)
    explains and that were not looked at yet in this cycle; the largest first."""
    boxes = []
    for fr in reports:
        for o in fr.objects:
            if o.T_obj2base is not None and o.name in references:
                rec = references[o.name]
                boxes.append((np.asarray(o.T_obj2base, float), np.asarray(rec.box_size_m, float),
                              np.asarray(rec.box_center_m, float)))
    out = []
    for part in fused_parts(cycle.fusion.points_base()):
        if not PART_EXTENT_M[0] <= float(np.max(part.extent)) <= PART_EXTENT_M[1]:
            continue
        if boxes and float(_inside_boxes(part.points_base, boxes).mean()) > EXPLAINED_MAX:
            continue
        if any(np.linalg.norm(part.centroid - c) < 0.03 for c in cycle.looked):
            continue
        out.append(part)
    return out


def view_of_part(session: CellSession, cycle: CycleFusion, part: FusedPart, intrinsics) -> np.ndarray | None:
    """The flange pose (base frame) of a camera looking at ``part`` from where the fused scene hides
    it least, reachable and clear of the scene; None when there is none."""
    T_fl_of_cam = invert_T(session.T_cam2flange)
    scene = cycle.fusion.points_base()

    def acceptable(T_cam2base: np.ndarray) -> bool:
        T_fl = T_cam2base @ T_fl_of_cam
        return camera_clearance_ok(T_cam2base, scene, extra_points=[T_fl[:3, 3]]) and session.reachable(T_fl)

    T_cam = best_view_of(part, scene, acceptable, K=intrinsics)
    cycle.looked.append(part.centroid)
    return None if T_cam is None else T_cam @ T_fl_of_cam


__all__ = ["CycleFusion", "unexplained_parts", "view_of_part"]
