"""Grasp-all flow: find every onboarded object, pick them one after the other into the bin.

``run_grasp_all(session, references, planner="paper")``:

1. find (:func:`sinref_app.app.find.find_all`): one frame from the find view, poses in the base
   frame, the confidence gate;
2. plan (:func:`plan_grasps`) every accepted pose with the chosen planner
   (:mod:`sinref_app.grasping.planners`) and take the first one in the paper's order (nearest
   centre to the camera first);
3. before the pick, **look again** (:mod:`sinref_app.app.look_again`) at an object whose pose is
   doubtful (rejected, low-scored, or seen far off the reference's viewpoint): the camera moves to
   see it as its reference did and the estimate the views agree on is kept;
4. pick (:mod:`sinref_app.app.pick`): open, pre-grasp, approach, close (an empty close backs out;
   the opening is checked against the planned width), lift (retreat straight up; along the
   approach if the lift is out of reach), check that the gripper reports the part caught, carry
   it over the bin with the hand level (checking again), open; every motion through the
   session's :class:`~sinref_app.drivers.safety.SafeRobot`;
5. re-capture and re-estimate after every pick (the scene changed); a pick that caught nothing,
   dropped the part or was blocked gets one retry from a fresh estimate, and that find looks from
   the next view (the session's ``extra_views``: the pose is estimated again from another side);
6. when nothing can be picked from a view (objects not found, poses rejected, no feasible grasp),
   the camera looks from the other views before the run gives up (a second look, as an operator
   would move the camera), then **around** (:mod:`sinref_app.app.look_around`): the views of the
   cycle are fused (also for the pose planner's collision checks) and a fused part no estimate
   explains is looked at from where it is seen;
7. until every object was picked or has failed; each object's outcome and reason in the report.

A STOP (``session.stop``) or a ``cancel`` event ends the run between or during motions; the arm
stays stopped and the report says so (``stopped``). No ground truth is used.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sinref_app.app.cell import CellSession
from sinref_app.app.estimators import DEFAULT_ESTIMATOR
from sinref_app.app.find import FindReport, _estimator, find_all
from sinref_app.app.look_again import LookAgainPolicy, LookBudget, LookRecord, look_again, why_look_again
from sinref_app.app.look_around import CycleFusion, unexplained_parts, view_of_part
from sinref_app.app.pick import classify_error, execute_pick, recover_after_failure
from sinref_app.errors import (
    DeviceFaultError,
    DeviceTimeoutError,
    OperatorStop,
    SafetyViolation,
    SinrefError,
    WorkspaceViolation,
)
from sinref_app.geometry.fusion import backproject
from sinref_app.grasping.chain import DEFAULT_MIN_SCORE, flange_target
from sinref_app.grasping.planners import (
    GraspPlan,
    GripperModel,
    order_by_depth,
    plan_paper,
    plan_pose,
    support_height,
    waypoints,
)

PLANNERS = ("paper", "pose")
#: a pick that ends so is tried again (up to ``max_attempts``) from a fresh estimate, looking from the next view
RETRY_OUTCOMES = ("not caught", "dropped", "collision")


@dataclass
class PickOutcome:
    """One object's result. ``outcome``: placed | not found | rejected | no grasp | unreachable |
    collision | not caught | dropped | stopped | error; ``attempts``: picks tried."""

    name: str
    outcome: str = "not tried"
    reason: str = ""
    attempts: int = 0
    score: float = 0.0
    plan: dict | None = None
    T_obj2base: list | None = None
    view: int = 0  # the view of the find the last pick was planned from (0: the find view, -1: a look again)
    history: list = field(default_factory=list)  # (outcome, reason) of every attempt
    looks: int = 0  # times the camera looked again at it the way it was taught
    #: the gripper's opening after the last close (mm) and the width the plan expected (mm)
    grip_mm: float | None = None
    expected_mm: float | None = None
    grip_check: str = ""  # :func:`~sinref_app.grasping.chain.grip_width_check` of the last close

    @property
    def placed(self) -> bool:
        return self.outcome == "placed"


@dataclass
class GraspAllReport:
    planner: str
    objects: list[PickOutcome] = field(default_factory=list)
    stopped: bool = False
    stop_reason: str = ""
    finds: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)
    stand_ins: list[str] = field(default_factory=list)
    #: every look again (:class:`~sinref_app.app.look_again.LookRecord`), in order
    looks: list = field(default_factory=list)
    #: looks at a fused part no view explained (:mod:`sinref_app.app.look_around`)
    looks_around: int = 0

    @property
    def placed(self) -> int:
        return sum(o.placed for o in self.objects)

    def tally(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for o in self.objects:
            out[o.outcome] = out.get(o.outcome, 0) + 1
        return out

    def to_json(self) -> dict:
        return {"planner": self.planner, "placed": self.placed, "of": len(self.objects), "stopped": self.stopped,
                "stop_reason": self.stop_reason, "finds": self.finds, "tally": self.tally(),
                "objects": [o.__dict__ for o in self.objects], "timings_s": self.timings_s, "stand_ins": self.stand_ins,
                "looks": [r.to_json() for r in self.looks], "looks_around": self.looks_around}


def gripper_model(session: CellSession | None) -> GripperModel:
    if session is None:
        return GripperModel()
    fx, fy, fz = (float(v) for v in session.finger_axis_tcp)
    return GripperModel(stroke_m=session.stroke_m, finger_axis_tcp=(fx, fy, fz))


def _points_base(report: FindReport, mask: np.ndarray | None, stride: int = 2) -> np.ndarray:
    """Depth points (base frame, m) of the frame, or of a mask, subsampled by ``stride``."""
    depth = report.depth_m if mask is None else np.where(np.asarray(mask, bool), report.depth_m, 0.0)
    return backproject(depth, report.intrinsics, report.T_cam2base, stride)


def plan_grasps(find_report: FindReport, references: dict, *, planner: str = "paper",
                session: CellSession | None = None, scene_points: np.ndarray | None = None) -> list[GraspPlan]:
    """A plan for every accepted pose, in the paper's order (nearest estimated centre first).

    ``session`` (optional) supplies the gripper's geometry and, for the pose planner, the arm's
    reachability; without it reachability is not checked. ``scene_points`` (base frame, m): what
    the pose planner's collision checks use (the fused views of the cycle); default the find
    frame's own depth points."""
    if planner not in PLANNERS:
        raise SafetyViolation(f"unknown planner {planner!r}; choose one of {', '.join(PLANNERS)}")
    g = gripper_model(session)
    cam = find_report.T_cam2base[:3, 3]
    todo = [o for o in find_report.accepted if o.name in references]
    scene = None
    if planner == "pose":
        scene = scene_points if scene_points is not None else _points_base(find_report, None, stride=3)
    reach = None
    if session is not None:
        reach = (lambda T_tcp: session.reachable(flange_target(T_tcp, session.T_tcp2flange)))
    plans = []
    for o in order_by_depth(todo, lambda o: o.centre_depth_m):
        rec = references[o.name]
        vis = _points_base(find_report, o.mask, stride=2) if o.mask is not None else None
        support = support_height(o.T_obj2base, rec.box_size_m, rec.box_center_m)  # a block under it, or the table
        if planner == "paper":
            p = plan_paper(o.name, o.T_obj2base, rec.box_size_m, rec.box_center_m, vis, cam, gripper=g, support_z=support)
            if p.ok and reach is not None:  # the paper's grasp, with the wrist turn the arm reaches
                for Tw in p.alternatives:
                    pre, lift = waypoints(Tw)
                    if reach(Tw) and reach(pre) and reach(lift):
                        p.T_grasp, p.T_pre, p.T_lift = Tw, pre, lift
                        break
                else:
                    p.reason = "the paper's grasp is not reachable by the arm"
                    p.T_grasp = None
        else:
            p = plan_pose(o.name, o.T_obj2base, rec.box_size_m, rec.box_center_m, scene, gripper=g, reachable=reach,
                          part_points_base=vis, support_z=support)
        plans.append(p)
    return plans


def run_grasp_all(session: CellSession, references: dict, *, planner: str = "paper", estimator=DEFAULT_ESTIMATOR,
                  min_score: float = DEFAULT_MIN_SCORE, progress: Callable[[float, str], None] | None = None,
                  cancel: threading.Event | None = None, max_attempts: int = 2,
                  on_find: Callable[[FindReport], None] | None = None, max_views: int | None = None,
                  look_policy: LookAgainPolicy | None = LookAgainPolicy(), fuse_views: bool = True,
                  looks_around: int = 2) -> GraspAllReport:
    """Pick every referenced object into the bin (see module docstring). ``on_find(find_report)``
    is called after every find (the window's live view; the benchmark's scoring). ``max_attempts``:
    picks per object (a retry follows "not caught", "dropped" and "collision"); ``max_views``: how
    many of the views (the find view, then the session's ``extra_views``) a find may look from
    (default all; 1 = the find view only); ``look_policy``: when to look again the way an object
    was taught (:mod:`sinref_app.app.look_again`; None: never); ``fuse_views``: fuse the views
    of a pick cycle for the planner and for ``looks_around`` looks per cycle at what no view
    explained while objects are not found (:mod:`sinref_app.app.look_around`)."""
    if planner not in PLANNERS:
        raise SafetyViolation(f"unknown planner {planner!r}; choose one of {', '.join(PLANNERS)}")
    if not references:
        raise SafetyViolation("no onboarded objects to grasp")
    run = _GraspAllRun(session, references, planner=planner, estimator=_estimator(estimator), min_score=min_score,
                       progress=progress, cancel=cancel, on_find=on_find, look_policy=look_policy,
                       fuse_views=fuse_views, looks_around=looks_around)
    views = len(session.views)
    return run.run(max_attempts=max_attempts, n_views=views if max_views is None else max(1, min(int(max_views), views)))


class _NoPlan(Exception):
    """The run ends: nothing can be picked, or a find / look failed (the report says why)."""


class _GraspAllRun:
    """One grasp-all run's state: outcomes, the look budget, the fusion of the current pick cycle."""

    def __init__(self, session: CellSession, references: dict, *, planner: str, estimator, min_score: float,
                 progress, cancel, on_find, look_policy: LookAgainPolicy | None, fuse_views: bool,
                 looks_around: int) -> None:
        self.session, self.references, self.planner, self.est = session, references, planner, estimator
        self.min_score, self.cancel, self.on_find = min_score, cancel, on_find
        self.say = progress or (lambda f, m: None)
        self.report = GraspAllReport(planner, stand_ins=list(session.stand_ins))
        self.outcomes = {n: PickOutcome(n) for n in references}
        self.report.objects = list(self.outcomes.values())
        self.done: set[str] = set()
        self.attempts: dict[str, int] = {n: 0 for n in references}
        self.budget = LookBudget(look_policy) if look_policy is not None else None
        self.cycle = CycleFusion() if fuse_views else None
        self.cycle_reports: list[FindReport] = []
        self.looks_around = int(looks_around)

    # ------------------------------------------------------------------ helpers
    def cancelled(self) -> bool:
        return (self.cancel is not None and self.cancel.is_set()) or self.session.stopped.is_set()

    def fraction(self, extra: float = 0.0) -> float:
        return (len(self.done) + extra) / len(self.references)

    def scene_points(self):
        return self.cycle.planner_points() if self.cycle is not None else None

    def find(self, todo: dict, **where) -> FindReport:
        fr = find_all(self.session, todo, estimator=self.est, min_score=self.min_score, cancel=self.cancel, **where)
        self.note_find(fr)
        return fr

    def note_find(self, fr: FindReport) -> None:
        """A find of this run (also a look again's): into the cycle's fusion, the report, ``on_find``."""
        self.cycle_reports.append(fr)
        if self.cycle is not None:
            self.cycle.add(fr)
        self.report.finds += 1
        if self.on_find is not None:
            self.on_find(fr)
        for s_ in fr.stand_ins:
            if s_ not in self.report.stand_ins:
                self.report.stand_ins.append(s_)

    def take_plan(self, fr: FindReport, todo: dict):
        """Plan every accepted pose of a find; the first feasible plan (None if none)."""
        for o in fr.objects:  # what the latest frame says about every object still to do
            out = self.outcomes[o.name]
            out.score = o.score
            if not o.found:
                out.outcome, out.reason = "not found", o.reason
            elif not o.accepted:
                out.outcome, out.reason = "rejected", o.reason
        plans = plan_grasps(fr, todo, planner=self.planner, session=self.session, scene_points=self.scene_points())
        for p in plans:  # kept, not final: another view or a changed scene may allow a grasp
            if not p.ok:
                self.outcomes[p.name].outcome, self.outcomes[p.name].reason = _no_grasp(p)
        return next((p for p in plans if p.ok), None)

    # ------------------------------------------------------------------ looking again / around
    def look_before_grasping(self, fr: FindReport, plan, todo: dict):
        """Look again at the object about to be picked when its pose is doubtful, or, when nothing
        can be picked, at a rejected one; returns (plan, find report) to go on with."""
        if self.budget is None:
            return plan, fr
        if plan is not None:
            names = [plan.name]
        else:
            names = [o.name for o in sorted(fr.objects, key=lambda o: o.centre_depth_m)
                     if o.T_obj2base is not None and not o.accepted]
        session = self.session
        for name in names:
            why = why_look_again(fr.get(name), self.budget.policy)
            if why is None or not self.budget.allows(name) or self.cancelled():
                continue
            self.budget.spend(name)
            self.outcomes[name].looks += 1
            self.say(self.fraction(), f"look again at {name} ({why})")
            try:
                record, fr2 = look_again(session, fr, name, todo, estimator=self.est, min_score=self.min_score,
                                         policy=self.budget.policy, why=why, cancel=self.cancel)
            except SinrefError as e:  # the move there was refused or failed: go on with the first estimate
                if self.cancelled() or session.robot.fault is not None and not session.auto_recover:
                    raise
                if session.robot.fault is not None:
                    session.recover_fault()
                first = fr.found(name)
                self.report.looks.append(LookRecord(name, why, gap_before_deg=first.gap_deg, score_before=first.score,
                                                    kept="first", reason=f"look failed: {e}"))
                continue
            self.report.looks.append(record)
            if fr2 is None:
                continue
            self.note_find(fr2)
            if record.kept != "second":
                continue
            self.outcomes[name].score = fr2.found(name).score
            p2s = plan_grasps(fr2, {name: todo[name]}, planner=self.planner, session=session,
                              scene_points=self.scene_points())
            if p2s and p2s[0].ok:
                return p2s[0], fr2
            if p2s:
                if plan is None:
                    self.outcomes[name].outcome, self.outcomes[name].reason = _no_grasp(p2s[0])
                record.reason = f"the second estimate has no grasp: {p2s[0].reason}"
        return plan, fr

    def look_around(self, fr: FindReport, todo: dict):
        """While objects are not found: look at a fused part no view of this cycle explained."""
        if self.cycle is None:
            return None, fr
        for _ in range(self.looks_around):
            if self.cancelled() or not any(self.outcomes[k].outcome == "not found" for k in todo):
                break
            parts = unexplained_parts(self.cycle, self.cycle_reports, todo)
            if not parts:
                break
            T_fl = view_of_part(self.session, self.cycle, parts[0], fr.intrinsics)
            if T_fl is None:
                continue
            self.say(self.fraction(), "look around: a part no view explained")
            self.report.looks_around += 1
            fr = self.find(todo, T_view=T_fl)
            plan, fr = self.look_before_grasping(fr, self.take_plan(fr, todo), todo)
            if plan is not None:
                return plan, fr
        return None, fr

    # ------------------------------------------------------------------ one pick cycle
    def find_something_to_pick(self, todo: dict, first_view: int, n_views: int):
        """Look from ``first_view``, then from the other views (then around), until something can
        be picked; (plan, find report). Raises :class:`_NoPlan` when the run ends here."""
        plan, fr = None, None
        for v in [first_view] + [k for k in range(n_views) if k != first_view]:
            self.say(self.fraction(), f"find ({len(self.done)}/{len(self.references)} done)" + (f", view {v}" if v else ""))
            try:
                fr = self.find(todo, view=v)
            except SinrefError as e:  # cannot get to the view / capture
                if self.recovered_from(e):
                    continue  # an unattended run clears the refusal and looks from the next view
                if not (self.cancelled() or isinstance(e, OperatorStop)):
                    for o in self.report.objects:
                        if o.name not in self.done and o.outcome in ("not tried", "not found", "rejected"):
                            o.outcome, o.reason = "error", f"find failed: {e}"
                    self.report.stop_reason = f"find failed: {e}"
                raise _NoPlan from e
            try:
                plan, fr = self.look_before_grasping(fr, self.take_plan(fr, todo), todo)
            except SinrefError as e:  # STOP during the look, or a fault left to the operator
                if not self.cancelled():
                    self.report.stop_reason = f"look again failed: {e}"
                raise _NoPlan from e
            if plan is not None or self.cancelled():
                return plan, fr
        if fr is None:  # no view could be reached at all
            raise _NoPlan
        try:
            return self.look_around(fr, todo)
        except SinrefError as e:
            if self.recovered_from(e):
                return None, fr
            if not self.cancelled():
                self.report.stop_reason = f"look around failed: {e}"
            raise _NoPlan from e

    def recovered_from(self, e: SinrefError) -> bool:
        """Whether a failed move to a view was cleared so the run can go on: only in an unattended
        run (``auto_recover``), never after STOP or a cancel, and only for a device's refusal or
        fault (not for a safety refusal such as a missing confirmation)."""
        session = self.session
        if self.cancelled() or isinstance(e, OperatorStop) or not session.auto_recover:
            return False
        if not isinstance(e, (DeviceFaultError, WorkspaceViolation, DeviceTimeoutError)) and session.robot.fault is None:
            return False
        if isinstance(e, SafetyViolation) and not isinstance(e, WorkspaceViolation) and session.robot.fault is None:
            return False
        session.recover_fault()
        return session.robot.fault is None
    def pick(self, plan, fr: FindReport) -> str:
        """Execute one planned pick and record it; returns the outcome."""
        out = self.outcomes[plan.name]
        out.plan = plan.to_json()
        T_obj2base = fr.found(plan.name).T_obj2base
        out.T_obj2base = None if T_obj2base is None else np.round(T_obj2base, 6).tolist()
        out.view = fr.view
        self.attempts[plan.name] += 1
        out.attempts = self.attempts[plan.name]
        self.say(self.fraction(0.5), f"pick {plan.name} (attempt {out.attempts})")
        grip_info: dict = {}
        try:
            outcome, reason = execute_pick(self.session, plan, grip_info)
        except SinrefError as e:
            outcome, reason = classify_error(e), str(e)
        out.grip_mm, out.expected_mm = grip_info.get("grip_mm"), grip_info.get("expected_mm")
        out.grip_check = grip_info.get("grip_check", "")
        out.outcome, out.reason = outcome, reason
        out.history.append([outcome, reason])
        return outcome

    def run(self, *, max_attempts: int, n_views: int) -> GraspAllReport:
        t0 = time.perf_counter()
        report, n = self.report, len(self.references)
        view = 0  # where the next find looks from: the find view, or another side after a failed pick
        try:
            while len(self.done) < n and not self.cancelled():
                if self.cycle is not None:
                    self.cycle.reset()  # a new pick cycle: the scene may have changed
                self.cycle_reports.clear()
                # re-estimate only what is still to pick (each pose costs about half a second)
                todo = {k: v for k, v in self.references.items() if k not in self.done}
                try:
                    plan, fr = self.find_something_to_pick(todo, view, n_views)
                except _NoPlan:
                    break
                if plan is None or self.cancelled():
                    break  # nothing left that can be picked from any view
                outcome = self.pick(plan, fr)
                if outcome == "stopped" or self.cancelled():
                    out = self.outcomes[plan.name]
                    out.outcome = "stopped" if outcome != "placed" else outcome
                    break
                if outcome == "placed" or outcome not in RETRY_OUTCOMES or self.attempts[plan.name] >= max_attempts:
                    self.done.add(plan.name)
                # after a failed pick the next find looks from the next view: the pose that failed is
                # estimated again from another side (the part may also have moved)
                view = 0 if outcome == "placed" else (max(fr.view, 0) + 1) % n_views
                if outcome != "placed" and not recover_after_failure(self.session):
                    break
            # objects never planned keep their last find's outcome ("not found" / "rejected")
        finally:
            report.timings_s["total"] = time.perf_counter() - t0
        if not self.cancelled() and self.session.auto_recover and self.session.robot.fault is not None:
            self.session.recover_fault()  # an unattended run leaves no latched refusal to the next one
        if self.cancelled():
            report.stopped = True
            report.stop_reason = self.session.stop_reason or "cancelled"
            for o in report.objects:
                if o.outcome == "not tried":
                    o.outcome, o.reason = "stopped", report.stop_reason
        self.say(1.0, f"grasp all: {report.placed}/{n} placed")
        return report


def _no_grasp(plan) -> tuple[str, str]:
    """(outcome, reason) of a plan that found no grasp."""
    return ("unreachable" if "reachable" in plan.reason else "no grasp"), plan.reason


__all__ = ["GraspAllReport", "PLANNERS", "PickOutcome", "execute_pick", "plan_grasps", "run_grasp_all"]
