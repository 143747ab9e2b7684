"""Find flow: capture one frame, find every onboarded object in it, map the poses into the robot base.

``find_all(session, references)``: the camera is moved to the session's find view (if it has one;
``view=`` another flange pose, e.g. one of the session's ``extra_views`` for a second look), one
frame is captured together with the flange pose, perception
(:func:`sinref_app.perception.find.find_objects`: class-agnostic proposals, identification against
the references, a pose per identified object) runs on it, and each pose goes through the chain
``T_obj2base = T_flange2base . T_cam2flange . T_obj2cam`` (:mod:`sinref_app.grasping.chain`) and
the confidence gate. No ground truth is used.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sinref_app.app.cell import CellSession
from sinref_app.app.estimators import DEFAULT_ESTIMATOR
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import apply_T
from sinref_app.grasping.chain import DEFAULT_MIN_SCORE, confidence_gate, obj2base


@dataclass
class FoundPose:
    """One onboarded object in the find frame.

    ``found``: perception identified it in the frame; ``T_obj2cam`` / ``T_obj2base`` (metres) when
    a pose was estimated; ``accepted``: the pose passed the confidence gate (only accepted poses
    are grasped); ``reason`` says why not otherwise. ``centre_depth_m``: camera depth of the
    estimated box centre (the paper's grasp order).
    """

    name: str
    found: bool = False
    mask: np.ndarray | None = None
    identity_score: float = 0.0
    score: float = 0.0
    T_obj2cam: np.ndarray | None = None
    T_obj2base: np.ndarray | None = None
    accepted: bool = False
    reason: str = ""
    centre_depth_m: float = float("inf")
    #: angle (degrees) between this view's and the reference's viewing directions in the object's
    #: frame (:func:`sinref_app.grasping.viewpoint.viewpoint_gap_deg`); None without a pose
    gap_deg: float | None = None

    def to_json(self) -> dict:
        return {"name": self.name, "found": self.found, "identity_score": float(self.identity_score),
                "score": float(self.score), "accepted": self.accepted, "reason": self.reason,
                "gap_deg": None if self.gap_deg is None else round(float(self.gap_deg), 1),
                "T_obj2base": None if self.T_obj2base is None else np.round(self.T_obj2base, 6).tolist()}


@dataclass
class FindReport:
    """The find frame, where it was taken from, and every reference's outcome."""

    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    T_flange2base: np.ndarray
    T_cam2base: np.ndarray
    objects: list[FoundPose] = field(default_factory=list)
    #: which view the frame came from: 0 the find view, k > 0 the session's ``extra_views[k - 1]``,
    #: ``LOOK_AGAIN_VIEW`` a pose chosen for one object (looking again the way it was taught)
    view: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)
    stand_ins: list[str] = field(default_factory=list)

    def get(self, name: str) -> FoundPose | None:
        return next((o for o in self.objects if o.name == name), None)

    def found(self, name: str) -> FoundPose:
        """The outcome of reference ``name`` (every reference asked for has one; KeyError if not asked for)."""
        fo = self.get(name)
        if fo is None:
            raise KeyError(f"{name!r} was not among this find's references")
        return fo

    @property
    def accepted(self) -> list[FoundPose]:
        return [o for o in self.objects if o.accepted]


#: ``FindReport.view`` of a find from a pose given by the caller (``find_all(T_view=...)``)
LOOK_AGAIN_VIEW = -1


def _estimator(name_or_obj):
    if not isinstance(name_or_obj, str):
        return name_or_obj
    from sinref_app.app.estimators import make_estimator

    return make_estimator(name_or_obj)


def find_all(session: CellSession, references: dict, *, estimator=DEFAULT_ESTIMATOR, min_score: float = DEFAULT_MIN_SCORE,
             progress: Callable[[float, str], None] | None = None, cancel: threading.Event | None = None,
             move_to_view: bool = True, view: int = 0, T_view: np.ndarray | None = None) -> FindReport:
    """Find every reference (``{name: ReferenceRecord}``) in one new frame (see module docstring).
    ``view``: 0 the session's find view, k > 0 its ``extra_views[k - 1]``; ``T_view`` (a flange
    pose, base frame, m) looks from there instead (the report's view is ``LOOK_AGAIN_VIEW``)."""
    say = progress or (lambda f, m: None)
    t0 = time.perf_counter()
    if T_view is not None:
        view = LOOK_AGAIN_VIEW
        label = "find: camera to look again"
    else:
        views = session.views
        if not 0 <= view < len(views):
            from sinref_app.errors import InputError

            raise InputError(f"find view {view} does not exist (the session has {len(views)})")
        T_view = views[view]
        label = "find: camera to the find view" if view == 0 else f"find: camera to the extra view {view}"
    if move_to_view and T_view is not None:
        say(0.05, label)
        session.go_to_view(T_view)
    frame, T_flange2base = session.capture_posed()
    session.check_stopped()
    T_cam2base = T_flange2base @ session.T_cam2flange
    report = FindReport(frame.rgb, frame.depth_m, frame.intrinsics, T_flange2base, T_cam2base, view=view)
    report.timings_s["capture"] = time.perf_counter() - t0
    est = _estimator(estimator)
    t1 = time.perf_counter()
    results = _find_objects(session, report, references, est, say, cancel)
    report.timings_s["perception"] = time.perf_counter() - t1
    for name, rec in references.items():
        fo = FoundPose(name)
        report.objects.append(fo)
        r = results.get(name)
        if r is None:
            fo.reason = "not found in the frame"
            continue
        fo.found = True
        fo.mask = getattr(r, "mask", None)
        fo.identity_score = float(getattr(r, "identity_score", 0.0) or 0.0)
        pe = getattr(r, "estimate", None)
        if pe is None or not pe.ok:
            fo.reason = getattr(r, "reason", "") or (pe.reason if pe is not None else "no pose estimate")
            continue
        fo.score = float(pe.score)
        fo.T_obj2cam = np.asarray(pe.T_obj2cam, float)
        fo.T_obj2base = obj2base(T_flange2base, session.T_cam2flange, fo.T_obj2cam)
        fo.centre_depth_m = float(apply_T(fo.T_obj2cam, [np.asarray(rec.box_center_m, float)])[0, 2])
        fo.gap_deg = _gap(rec, fo.T_obj2cam)
        gate = confidence_gate(fo.score, min_score)
        fo.accepted, fo.reason = gate.accepted, gate.reason
    report.timings_s["total"] = time.perf_counter() - t0
    return report


def _gap(rec, T_obj2cam: np.ndarray) -> float | None:
    """The viewpoint gap (degrees) between the reference's view and this one, None if undefined."""
    from sinref_app.grasping.viewpoint import viewpoint_gap_deg

    try:
        return viewpoint_gap_deg(np.asarray(rec.T_obj2cam, float), T_obj2cam, np.asarray(rec.box_center_m, float))
    except ValueError:
        return None


def _find_objects(session, report: FindReport, references: dict, est, say, cancel) -> dict:
    """``{name: FoundObject-like}`` from perception (identified objects only)."""
    from sinref_app.perception.find import find_objects

    res = find_objects(references, report.rgb, report.depth_m, report.intrinsics, est,
                       progress=(lambda m, f: say(0.1 + 0.8 * float(f), m)),
                       cancel=(cancel.is_set if cancel is not None else None))
    report.timings_s.update({f"find_{k}": float(v) for k, v in res.timings.items()})
    # an object perception did not see in the frame has no mask: "not found"
    return {fo.name: fo for fo in res.objects if fo.name in references and fo.mask is not None}


__all__ = ["FindReport", "FoundPose", "LOOK_AGAIN_VIEW", "find_all"]
