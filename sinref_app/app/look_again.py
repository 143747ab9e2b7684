"""Look again the way it was taught: move the wrist camera to see one object as its reference did,
find it again there, and keep the estimate the two views agree on.

Used by grasp all (:mod:`sinref_app.app.grasp_all`) before an object is grasped when its first pose
was rejected, scored low, or was seen from far off the reference's viewpoint (the viewpoint gap,
:func:`sinref_app.grasping.viewpoint.viewpoint_gap_deg`). The view is the exact matching camera
pose ``T_cam2base = T_obj2base · inv(T_obj2cam_ref)`` when the arm reaches it and it keeps clear of
the scene, else the nearest acceptable pose on the viewing sphere around the object. A budget of
looks per object and per scene bounds the time it may cost. No ground truth is used.

Frames: ``T_a2b`` maps frame-a points into frame b; metres, degrees.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from sinref_app.app.cell import CellSession
from sinref_app.app.find import FindReport, FoundPose, find_all
from sinref_app.geometry.fusion import backproject
from sinref_app.geometry.transforms import invert_T, rotation_error_deg
from sinref_app.grasping.viewpoint import (
    SphereView,
    camera_clearance_ok,
    nearest_acceptable_view,
    viewing_sphere_poses,
)


@dataclass
class LookAgainPolicy:
    """When and how often to look again. ``gap_deg``: look again when the query's viewing
    direction is further than this from the reference's (object frame); ``low_score``: ... or the
    pose scored below this (the grasp gate itself is lower); ``per_object`` / ``per_scene``: looks
    allowed; ``max_checks``: viewing-sphere candidates whose reachability is asked for one look
    (each an IK query; the clearance check before it is cheap and not counted)."""

    gap_deg: float = 40.0
    low_score: float = 0.3
    per_object: int = 1
    per_scene: int = 6
    max_checks: int = 60
    #: a look must see the object at least this much nearer the reference's viewpoint (degrees)
    min_gain_deg: float = 20.0
    #: two estimates agree when their box centres are this close and their rotations this similar
    agree_m: float = 0.02
    agree_deg: float = 20.0


@dataclass
class LookRecord:
    """One look again, for the report: why, from where (``off_deg`` from the exact matching view,
    ``roll_deg`` about the optical axis; None when no acceptable view was found), the gap and
    score before and after, how far the two estimates are apart, and which one was kept
    (``kept``: "second" | "first" | "none")."""

    name: str
    why: str
    off_deg: float | None = None
    roll_deg: float | None = None
    gap_before_deg: float | None = None
    gap_after_deg: float | None = None
    score_before: float = 0.0
    score_after: float = 0.0
    apart_mm: float | None = None
    apart_deg: float | None = None
    kept: str = "none"
    reason: str = ""

    def to_json(self) -> dict:
        r = (lambda v, n=1: None if v is None else round(float(v), n))
        return {"name": self.name, "why": self.why, "off_deg": r(self.off_deg), "roll_deg": r(self.roll_deg),
                "gap_before_deg": r(self.gap_before_deg), "gap_after_deg": r(self.gap_after_deg),
                "score_before": r(self.score_before, 3), "score_after": r(self.score_after, 3),
                "apart_mm": r(self.apart_mm), "apart_deg": r(self.apart_deg), "kept": self.kept, "reason": self.reason}


@dataclass
class LookBudget:
    """Looks spent, per object and in all (one grasp-all run)."""

    policy: LookAgainPolicy
    per_object: dict[str, int] = field(default_factory=dict)
    records: list[LookRecord] = field(default_factory=list)

    @property
    def spent(self) -> int:
        return sum(self.per_object.values())

    def allows(self, name: str) -> bool:
        return self.spent < self.policy.per_scene and self.per_object.get(name, 0) < self.policy.per_object

    def spend(self, name: str) -> None:
        self.per_object[name] = self.per_object.get(name, 0) + 1


def why_look_again(fo: FoundPose | None, policy: LookAgainPolicy) -> str | None:
    """Why this object's first estimate deserves a second look (None: it does not, or it has no
    pose to look from)."""
    if fo is None or fo.T_obj2base is None:
        return None
    if not fo.accepted:
        return f"pose rejected (score {fo.score:.2f})"
    if fo.score < policy.low_score:
        return f"low score {fo.score:.2f}"
    if fo.gap_deg is not None and fo.gap_deg > policy.gap_deg:
        return f"seen {fo.gap_deg:.0f} deg off the reference's viewpoint"
    return None


def scene_points_base(report: FindReport, stride: int = 4) -> np.ndarray:
    """Depth points of the find frame in the base frame (m), subsampled."""
    return backproject(report.depth_m, report.intrinsics, report.T_cam2base, stride)


def choose_view(session: CellSession, fo: FoundPose, rec, scene_points: np.ndarray | None,
                policy: LookAgainPolicy) -> tuple[SphereView, np.ndarray] | None:
    """The camera pose to look again from (the nearest acceptable one on the viewing sphere) and
    its flange pose; None when none is reachable and clear."""
    T_cam2flange = session.T_cam2flange
    T_flange_of_cam = invert_T(T_cam2flange)

    def clear(T_cam2base: np.ndarray) -> bool:
        return camera_clearance_ok(T_cam2base, scene_points, extra_points=[(T_cam2base @ T_flange_of_cam)[:3, 3]])

    def reachable(T_cam2base: np.ndarray) -> bool:
        return session.reachable(T_cam2base @ T_flange_of_cam)

    # only views nearer the reference's viewpoint than the one the object was seen from are worth the move
    gap_now = fo.gap_deg if fo.gap_deg is not None else 180.0
    cands = [c for c in viewing_sphere_poses(fo.T_obj2base, np.asarray(rec.T_obj2cam, float),
                                             np.asarray(rec.box_center_m, float))
             if c.off_deg <= gap_now - policy.min_gain_deg]
    best = nearest_acceptable_view(cands, reachable, max_checks=policy.max_checks, prefilter=clear)
    if best is None:
        return None
    return best, best.T_cam2base @ T_flange_of_cam


def _apart(T_a: np.ndarray, T_b: np.ndarray, rec) -> tuple[float, float]:
    """How far two estimates of one object are apart: box centres (mm) and rotation (deg)."""
    c = np.asarray(rec.box_center_m, float)
    pa = T_a[:3, :3] @ c + T_a[:3, 3]
    pb = T_b[:3, :3] @ c + T_b[:3, 3]
    return float(np.linalg.norm(pa - pb)) * 1000.0, rotation_error_deg(T_a[:3, :3], T_b[:3, :3])


def pick_estimate(first: FoundPose, second: FoundPose | None, rec, policy: LookAgainPolicy, record: LookRecord) -> str:
    """Which estimate to grasp from: "second" (the look-again view's), "first", or "none".

    The second view was chosen to match the reference's, so an accepted second estimate that sees
    the object closer to the reference's viewpoint than the first did is preferred; when the two
    agree either is fine (the second, being the nearer view); the first is kept when the second
    is missing, rejected, or seen from even further off."""
    apart = None
    if second is not None and second.T_obj2base is not None and first.T_obj2base is not None:
        record.gap_after_deg, record.score_after = second.gap_deg, second.score
        apart = record.apart_mm, record.apart_deg = _apart(first.T_obj2base, second.T_obj2base, rec)
    if second is None or not second.accepted:
        return "first" if first.accepted else "none"
    if not first.accepted:
        return "second"
    if apart is not None and apart[0] <= policy.agree_m * 1000 and apart[1] <= policy.agree_deg:
        return "second"
    g1 = first.gap_deg if first.gap_deg is not None else 180.0
    g2 = second.gap_deg if second.gap_deg is not None else 180.0
    if g2 + 5.0 < g1 or second.score >= first.score:
        return "second"
    return "first"


def look_again(session: CellSession, first_report: FindReport, name: str, references: dict, *, estimator,
               min_score: float, policy: LookAgainPolicy, why: str, cancel: threading.Event | None = None
               ) -> tuple[LookRecord, FindReport | None]:
    """Look again at ``name`` (see module docstring): returns the record and the new find report
    (None when no view was acceptable). ``references``: what the new find looks for (every object
    still to pick: the one-to-one assignment keeps a neighbour from being taken for this one)."""
    fo = first_report.found(name)
    rec = references[name]
    record = LookRecord(name, why, gap_before_deg=fo.gap_deg, score_before=fo.score)
    chosen = choose_view(session, fo, rec, scene_points_base(first_report), policy)
    if chosen is None:
        record.kept = "first" if fo.accepted else "none"
        record.reason = "no reachable, clear view nearer the reference's viewpoint"
        return record, None
    view, T_flange = chosen
    record.off_deg, record.roll_deg = view.off_deg, view.roll_deg
    fr = find_all(session, references, estimator=estimator, min_score=min_score, cancel=cancel, T_view=T_flange)
    record.kept = pick_estimate(fo, fr.get(name), rec, policy, record)
    if record.kept == "none":
        second = fr.get(name)
        record.reason = (second.reason if second is not None else "") or "no estimate from the second view"
    return record, fr


__all__ = ["LookAgainPolicy", "LookBudget", "LookRecord", "choose_view", "look_again", "pick_estimate",
           "scene_points_base", "why_look_again"]
