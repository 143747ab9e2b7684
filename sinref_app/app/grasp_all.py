"""Grasp-all flow: find every onboarded object, pick them one after the other into the bin.

``run_grasp_all(session, references, planner="paper")``:

1. find (:func:`sinref_app.app.find.find_all`): one frame from the find view, poses in the base
   frame, the confidence gate;
2. plan (:func:`plan_grasps`) every accepted pose with the chosen planner
   (:mod:`sinref_app.grasping.planners`) and take the first one in the paper's order (nearest
   centre to the camera first);
3. pick: open, pre-grasp, approach, close, lift (retreat straight up), check that the gripper
   reports the part caught, carry it over the bin (checking again), open; every motion through the
   session's :class:`~sinref_app.drivers.safety.SafeRobot`;
4. re-capture and re-estimate after every pick (the scene changed); a pick that caught nothing,
   dropped the part or was blocked gets one retry from a fresh estimate, and that find looks from
   the next view (the session's ``extra_views``: the pose is estimated again from another side);
5. when nothing can be picked from a view (objects not found, poses rejected, no feasible grasp),
   the camera looks from the other views before the run gives up (a second look, as an operator
   would move the camera);
6. until every object was picked or has failed; each object's outcome and reason in the report.

A STOP (``session.stop``) or a ``cancel`` event ends the run between or during motions; the arm
stays stopped and the report says so (``stopped``). No ground truth is used.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sinref_app.app.cell import APPROACH_SPEED, TRAVEL_SPEED, CellSession
from sinref_app.app.find import FindReport, find_all
from sinref_app.app.look_again import LookAgainPolicy, LookBudget, LookRecord, look_again, why_look_again
from sinref_app.app.look_around import CycleFusion, unexplained_parts, view_of_part
from sinref_app.errors import DeviceFaultError, DeviceTimeoutError, SafetyViolation, SinrefError, UnreachableError
from sinref_app.geometry.transforms import make_T
from sinref_app.grasping.chain import DEFAULT_MIN_SCORE, flange_target, grip_width_check
from sinref_app.grasping.planners import GraspPlan, GripperModel, order_by_depth, plan_paper, plan_pose, support_height

PLANNERS = ("paper", "pose")
GRIP_FORCE = 0.9  # fraction of the PGI's 140 N (a firm grip: parts are carried by friction alone)
HELD_MIN_OPENING_MM = 3.0  # fingers apart by more than this while "moving": something is between them
CARRY_JOINT_SPEED = 0.3  # rad/s while holding a part (slower than empty moves: less swing)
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
    return GripperModel(stroke_m=session.stroke_m, finger_axis_tcp=tuple(float(v) for v in session.finger_axis_tcp))


def _points_base(report: FindReport, mask: np.ndarray | None, stride: int = 2) -> np.ndarray:
    """Depth points (base frame, m) of the frame, or of a mask, subsampled by ``stride``."""
    K = report.intrinsics
    d = report.depth_m
    sel = np.zeros_like(d, dtype=bool)
    sel[::stride, ::stride] = True
    sel &= d > 0
    if mask is not None:
        sel &= mask.astype(bool)
    v, u = np.nonzero(sel)
    z = d[v, u]
    P = np.stack([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z], axis=1)
    return P @ report.T_cam2base[:3, :3].T + report.T_cam2base[:3, 3]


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
                    from sinref_app.grasping.planners import waypoints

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


def _classify(e: BaseException) -> str:
    msg = str(e)
    if isinstance(e, UnreachableError):
        return "unreachable"
    if isinstance(e, SafetyViolation):
        if "stopped by the operator" in msg or "operator stop" in msg:
            return "stopped"
        if "leaves the workspace" in msg or "beyond the reach" in msg or "keep-out" in msg:
            return "unreachable"
        return "stopped"
    if isinstance(e, DeviceFaultError):
        if "inverse-kinematics" in msg or "reachable" in msg:
            return "unreachable"
        if "blocked" in msg or "stopped" in msg:
            return "collision"
        if "dropped" in msg:
            return "dropped"
    if isinstance(e, DeviceTimeoutError):
        return "collision"
    return "error"


def _settled_status(session: CellSession, tries: int = 10):
    """The gripper's status once its fingers have stopped (a part settling in the hand reads as moving)."""
    from sinref_app.drivers.interfaces import GripState

    st = session.gripper.status()
    for _ in range(tries):
        if st.state is not GripState.MOVING:
            break
        time.sleep(0.05)
        st = session.gripper.status()
    return st


def _holding(st) -> bool:
    """Whether the gripper holds a part: "object caught", or still reading "moving" with the fingers
    held apart (a part shifting in the hand), not closed on nothing."""
    from sinref_app.drivers.interfaces import GripState

    if st.state is GripState.OBJECT_CAUGHT:
        return True
    return st.state is GripState.MOVING and (st.position_mm or 0.0) > HELD_MIN_OPENING_MM


def execute_pick(session: CellSession, plan: GraspPlan, info: dict | None = None) -> tuple[str, str]:
    """Run one planned pick through the safety layer; returns (outcome, reason). A motion that
    fails raises its error with the step it failed in (pre-grasp, approach, lift, carry).
    ``info`` (optional) receives ``grip_mm`` (the gripper's opening after the close) and
    ``expected_mm`` (the plan's width across the fingers)."""
    step = ["open"]
    info = {} if info is None else info
    try:
        return _pick_steps(session, plan, step, info)
    except SinrefError as e:
        raise type(e)(f"{step[0]}: {e}") from e


def _level(R_tcp2base: np.ndarray) -> np.ndarray:
    """The hand's orientation turned by the smallest rotation that points its approach (TCP z)
    straight down: a part released from a level hand drops into the bin instead of sliding off
    the tilted fingers (the paper planner carries at its 30-degree grasp tilt)."""
    from sinref_app.geometry.transforms import rotvec_to_R
    from sinref_app.grasping.planners import INWARD

    z = R_tcp2base[:, 2]
    axis = np.cross(z, INWARD)
    s_, c_ = float(np.linalg.norm(axis)), float(z @ INWARD)
    if s_ < 1e-9:
        return R_tcp2base.copy() if c_ > 0 else rotvec_to_R([np.pi, 0.0, 0.0]) @ R_tcp2base
    return rotvec_to_R(axis / s_ * np.arctan2(s_, c_)) @ R_tcp2base


def _pick_steps(session: CellSession, plan: GraspPlan, step: list, info: dict) -> tuple[str, str]:
    from sinref_app.drivers.interfaces import GripState

    fl = (lambda T_tcp: flange_target(T_tcp, session.T_tcp2flange))
    grip = session.gripper
    grip.open()
    step[0] = "pre-grasp"
    try:
        session.move(fl(plan.T_pre), TRAVEL_SPEED)
    except UnreachableError:
        # the straight line from the find view leaves the arm's reach (refused before anything
        # moved): get there as to a view, straight up and a joint move, where the caller lets the
        # flow clear the refusal's latched fault (an unattended run); else the operator decides
        if not session.auto_recover or session.stopped.is_set():
            raise
        session.recover_fault()
        session.go_to_view(fl(plan.T_pre))
    step[0] = "approach"
    session.move(fl(plan.T_grasp), APPROACH_SPEED)
    step[0] = "close"
    grip.close(force=GRIP_FORCE)
    session.check_stopped()
    st = _settled_status(session)
    info["grip_mm"] = None if st.position_mm is None else round(float(st.position_mm), 1)
    info["expected_mm"] = round(float(plan.width_m) * 1000.0, 1)
    # recorded, not acted on beyond an empty close: in the trials parts caught across another side
    # than planned (a turned pose) or narrower than their box (round, tapered) were carried fine
    info["grip_check"] = grip_width_check(st.position_mm, info["expected_mm"])
    if st.state is GripState.ARRIVED and info["grip_check"] == "empty":
        # closed on nothing: back out along the approach instead of lifting an empty hand
        grip.open()
        step[0] = "back out"
        session.move(fl(plan.T_pre), APPROACH_SPEED)
        return "not caught", f"the fingers closed on nothing (opening {st.position_mm or 0:.1f} mm)"
    step[0] = "lift"
    try:
        session.move(fl(plan.T_lift), APPROACH_SPEED)
    except UnreachableError:
        # the lift is out of the arm's reach (refused before it moved): retreat along the approach
        if not session.auto_recover or session.stopped.is_set():
            raise
        session.recover_fault()
        step[0] = "retreat"
        session.move(fl(plan.T_pre), APPROACH_SPEED)
    st = _settled_status(session)
    if not _holding(st):
        grip.open()
        what = "dropped" if st.state is GripState.OBJECT_DROPPED else "not caught"
        return what, f"gripper reports {st.state.value} after the lift (opening {st.position_mm or 0:.1f} mm)"
    if session.bin_drop is None:
        raise SafetyViolation("no bin configured (bin_drop): cannot place the part")
    step[0] = "carry"
    # carry it over the bin (from anywhere: up, then a joint move where the arm model solves it)
    # with the hand level (approach straight down, the same wrist turn), so the part drops into
    # the bin; the hand as it was if level is not reachable, else straight down
    from sinref_app.grasping.planners import INWARD, tcp_pose

    T_here = session.T_flange2base() @ session.T_tcp2flange
    T_place = make_T(_level(T_here[:3, :3]), session.bin_drop)
    if not session.reachable(fl(T_place)):
        T_place = make_T(T_here[:3, :3], session.bin_drop)
    if not session.reachable(fl(T_place)):
        T_place = tcp_pose(session.bin_drop, INWARD, [1.0, 0.0, 0.0], session.finger_axis_tcp)
    session.go_to_view(fl(T_place), joint_speed=CARRY_JOINT_SPEED)
    st = _settled_status(session)
    held = _holding(st)
    grip.open()
    if not held:
        return "dropped", f"the part slipped out on the way to the bin (gripper: {st.state.value})"
    return "placed", ""


def _recover(session: CellSession) -> bool:
    """After a failed pick: open, back off straight up, clear a latched fault where the caller lets
    the flow do so (``session.auto_recover``). False if the run must stop (STOP pressed, or a fault
    that the operator must inspect)."""
    if session.stopped.is_set():
        return False
    robot = session.robot
    if robot.fault is not None:
        if not session.auto_recover:
            return False
        session.recover_fault()
    try:
        session.gripper.open()
        up = session.T_flange2base()
        up[2, 3] = min(up[2, 3] + 0.1, 0.6)
        session.move(up, APPROACH_SPEED)
    except SinrefError:
        if robot.fault is not None and session.auto_recover:
            session.recover_fault()
        return not session.stopped.is_set()
    return True


def run_grasp_all(session: CellSession, references: dict, *, planner: str = "paper", estimator="geometric",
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
    say = progress or (lambda f, m: None)
    est = estimator
    if isinstance(estimator, str):
        from sinref_app.app.find import _estimator

        est = _estimator(estimator)  # built once for every re-estimate
    t0 = time.perf_counter()
    report = GraspAllReport(planner, stand_ins=list(session.stand_ins))
    outcomes = {n: PickOutcome(n) for n in references}
    report.objects = list(outcomes.values())
    done: set[str] = set()
    attempts: dict[str, int] = {n: 0 for n in references}
    n = len(references)

    def cancelled() -> bool:
        return (cancel is not None and cancel.is_set()) or session.stopped.is_set()

    views = len(session.views)
    n_views = views if max_views is None else max(1, min(int(max_views), views))
    view = 0  # where the next find looks from: the find view, or another side after a failed pick
    budget = LookBudget(look_policy) if look_policy is not None else None

    cycle = CycleFusion() if fuse_views else None
    cycle_reports: list[FindReport] = []

    def scene_points():
        return cycle.planner_points() if cycle is not None else None

    def note_find(fr_: FindReport) -> None:
        cycle_reports.append(fr_)
        if cycle is not None:
            cycle.add(fr_)
        report.finds += 1
        if on_find is not None:
            on_find(fr_)
        for s_ in fr_.stand_ins:
            if s_ not in report.stand_ins:
                report.stand_ins.append(s_)

    def look_before_grasping(fr_: FindReport, plan_, todo_: dict):
        """Look again at the object about to be picked when its pose is doubtful, or, when nothing
        can be picked, at a rejected one; returns (plan, find report) to go on with."""
        if budget is None:
            return plan_, fr_
        if plan_ is not None:
            names = [plan_.name]
        else:
            names = [o.name for o in sorted(fr_.objects, key=lambda o: o.centre_depth_m)
                     if o.T_obj2base is not None and not o.accepted]
        for name in names:
            why = why_look_again(fr_.get(name), budget.policy)
            if why is None or not budget.allows(name) or cancelled():
                continue
            budget.spend(name)
            outcomes[name].looks += 1
            say(len(done) / n, f"look again at {name} ({why})")
            try:
                rec_, fr2 = look_again(session, fr_, name, todo_, estimator=est, min_score=min_score,
                                       policy=budget.policy, why=why, cancel=cancel)
            except SinrefError as e:  # the move there was refused or failed: go on with the first estimate
                if cancelled() or session.robot.fault is not None and not session.auto_recover:
                    raise
                if session.robot.fault is not None:
                    session.recover_fault()
                report.looks.append(LookRecord(name, why, gap_before_deg=fr_.get(name).gap_deg,
                                               score_before=fr_.get(name).score, kept="first", reason=f"look failed: {e}"))
                continue
            report.looks.append(rec_)
            if fr2 is None:
                continue
            note_find(fr2)
            if rec_.kept != "second":
                continue
            fo2 = fr2.get(name)
            out_ = outcomes[name]
            out_.score = fo2.score
            p2s = plan_grasps(fr2, {name: todo_[name]}, planner=planner, session=session, scene_points=scene_points())
            if not p2s:
                continue
            p2 = p2s[0]
            if p2.ok:
                return p2, fr2
            if plan_ is None:
                out_.outcome, out_.reason = ("unreachable" if "reachable" in p2.reason else "no grasp"), p2.reason
            rec_.reason = f"the second estimate has no grasp: {p2.reason}"
        return plan_, fr_
    def take_plan(fr_: FindReport, todo_: dict):
        """Plan every accepted pose of a find; the first feasible plan (None if none)."""
        for o in fr_.objects:  # what the latest frame says about every object still to do
            out_ = outcomes[o.name]
            out_.score = o.score
            if not o.found:
                out_.outcome, out_.reason = "not found", o.reason
            elif not o.accepted:
                out_.outcome, out_.reason = "rejected", o.reason
        plans = plan_grasps(fr_, todo_, planner=planner, session=session, scene_points=scene_points())
        for p in plans:  # kept, not final: another view or a changed scene may allow a grasp
            if not p.ok:
                outcomes[p.name].outcome, outcomes[p.name].reason = (
                    "unreachable" if "reachable" in p.reason else "no grasp"), p.reason
        return next((p for p in plans if p.ok), None)

    def look_around(fr_: FindReport, todo_: dict):
        """While objects are not found: look at a fused part no view of this cycle explained."""
        if cycle is None:
            return None, fr_
        for _ in range(looks_around):
            if cancelled() or not any(outcomes[k].outcome == "not found" for k in todo_):
                break
            parts = unexplained_parts(cycle, cycle_reports, todo_)
            if not parts:
                break
            T_fl = view_of_part(session, cycle, parts[0], fr_.intrinsics)
            if T_fl is None:
                continue
            say(len(done) / n, "look around: a part no view explained")
            report.looks_around += 1
            fr_ = find_all(session, todo_, estimator=est, min_score=min_score, cancel=cancel, T_view=T_fl)
            note_find(fr_)
            plan_ = take_plan(fr_, todo_)
            plan_, fr_ = look_before_grasping(fr_, plan_, todo_)
            if plan_ is not None:
                return plan_, fr_
        return None, fr_

    try:
        while len(done) < n:
            if cancelled():
                break
            if cycle is not None:
                cycle.reset()  # a new pick cycle: the scene may have changed
            cycle_reports.clear()
            # re-estimate only what is still to pick (each pose costs about half a second)
            todo = {k: v for k, v in references.items() if k not in done}
            plan, fr, ended = None, None, False
            # look from `view` first, then from the other views, until something can be picked: an
            # object not found, rejected (low score) or without a grasp from one side gets a second look
            for v in [view] + [k for k in range(n_views) if k != view]:
                say(len(done) / n, f"find ({len(done)}/{n} done)" + (f", view {v}" if v else ""))
                try:
                    fr = find_all(session, todo, estimator=est, min_score=min_score, cancel=cancel, view=v)
                except SinrefError as e:  # cannot get to the view / capture: the run ends here
                    if not (cancelled() or isinstance(e, SafetyViolation) and "stopped by the operator" in str(e)):
                        for o in report.objects:
                            if o.name not in done and o.outcome in ("not tried", "not found", "rejected"):
                                o.outcome, o.reason = "error", f"find failed: {e}"
                        report.stop_reason = f"find failed: {e}"
                    ended = True
                    break
                note_find(fr)
                plan = take_plan(fr, todo)
                try:
                    plan, fr = look_before_grasping(fr, plan, todo)
                except SinrefError as e:  # STOP during the look, or a fault left to the operator
                    if not cancelled():
                        report.stop_reason = f"look again failed: {e}"
                    ended = True
                    break
                if plan is not None or cancelled():
                    break
            if not ended and plan is None and not cancelled():
                try:
                    plan, fr = look_around(fr, todo)
                except SinrefError as e:
                    if not cancelled():
                        report.stop_reason = f"look around failed: {e}"
                    ended = True
            if ended or plan is None or cancelled():
                break  # nothing left that can be picked from any view
            out = outcomes[plan.name]
            out.plan = plan.to_json()
            out.T_obj2base = np.round(fr.get(plan.name).T_obj2base, 6).tolist()
            out.view = fr.view
            attempts[plan.name] += 1
            out.attempts = attempts[plan.name]
            say((len(done) + 0.5) / n, f"pick {plan.name} (attempt {out.attempts})")
            grip_info: dict = {}
            try:
                outcome, reason = execute_pick(session, plan, grip_info)
            except SinrefError as e:
                outcome, reason = _classify(e), str(e)
            out.grip_mm, out.expected_mm = grip_info.get("grip_mm"), grip_info.get("expected_mm")
            out.grip_check = grip_info.get("grip_check", "")
            out.outcome, out.reason = outcome, reason
            out.history.append([outcome, reason])
            if outcome == "stopped" or cancelled():
                out.outcome = "stopped" if outcome != "placed" else outcome
                break
            if outcome == "placed" or outcome not in RETRY_OUTCOMES or attempts[plan.name] >= max_attempts:
                done.add(plan.name)
            # after a failed pick the next find looks from the next view: the pose that failed is
            # estimated again from another side (the part may also have moved)
            view = 0 if outcome == "placed" else (fr.view + 1) % n_views
            if outcome != "placed" and not _recover(session):
                break
        # objects never planned keep their last find's outcome ("not found" / "rejected")
    finally:
        report.timings_s["total"] = time.perf_counter() - t0
    if cancelled():
        report.stopped = True
        report.stop_reason = session.stop_reason or "cancelled"
        for o in report.objects:
            if o.outcome == "not tried":
                o.outcome, o.reason = "stopped", report.stop_reason
    say(1.0, f"grasp all: {report.placed}/{n} placed")
    return report


__all__ = ["GraspAllReport", "PLANNERS", "PickOutcome", "execute_pick", "plan_grasps", "run_grasp_all"]
