"""One pick, through the safety layer: open, pre-grasp, approach, close, check, lift, carry, release.

:func:`execute_pick` runs a :class:`~sinref_app.grasping.planners.GraspPlan` (TCP poses in the base
frame, metres) on a :class:`~sinref_app.app.cell.CellSession` and returns ``(outcome, reason)``:
"placed", "not caught" (nothing between the fingers, after the close or the lift), "dropped" (the
part slipped out on the way). A motion that fails raises its error with the step it failed in;
:func:`classify_error` turns it into an outcome ("unreachable", "collision", "stopped", ...).
:func:`recover_after_failure` opens, backs off and clears a latched fault where the caller lets
the flow do so. The gripper's opening after the close is checked against the planned width
(:func:`~sinref_app.grasping.chain.grip_width_check`) and handed back in ``info``.
"""

from __future__ import annotations

import time

import numpy as np

from sinref_app.app.cell import APPROACH_SPEED, TRAVEL_SPEED, CellSession
from sinref_app.drivers.interfaces import GripState
from sinref_app.errors import (
    CollisionError,
    DeviceTimeoutError,
    ObjectDroppedError,
    SafetyViolation,
    SinrefError,
    UnreachableError,
    WorkspaceViolation,
)
from sinref_app.geometry.transforms import make_T, rotvec_to_R
from sinref_app.grasping.chain import flange_target, grip_width_check
from sinref_app.grasping.planners import INWARD, GraspPlan, tcp_pose

GRIP_FORCE = 0.9  # fraction of the PGI's 140 N (a firm grip: parts are carried by friction alone)
HELD_MIN_OPENING_MM = 3.0  # fingers apart by more than this while "moving": something is between them
CARRY_JOINT_SPEED = 0.3  # rad/s while holding a part (slower than empty moves: less swing)


def classify_error(e: BaseException) -> str:
    """The outcome a failed pick's error stands for, by its type: "unreachable" (refused before
    motion, or outside the safety layer's workspace), "collision" (stopped short by contact, or a
    motion that never finished), "dropped", "stopped" (STOP or a safety refusal), else "error"."""
    if isinstance(e, UnreachableError):
        return "unreachable"
    if isinstance(e, WorkspaceViolation):
        return "unreachable"
    if isinstance(e, SafetyViolation):
        return "stopped"
    if isinstance(e, (CollisionError, DeviceTimeoutError)):
        return "collision"
    if isinstance(e, ObjectDroppedError):
        return "dropped"
    return "error"


def _settled_status(session: CellSession, tries: int = 10):
    """The gripper's status once its fingers have stopped (a part settling in the hand reads as moving)."""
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
    z = R_tcp2base[:, 2]
    axis = np.cross(z, INWARD)
    s_, c_ = float(np.linalg.norm(axis)), float(z @ INWARD)
    if s_ < 1e-9:
        return R_tcp2base.copy() if c_ > 0 else rotvec_to_R([np.pi, 0.0, 0.0]) @ R_tcp2base
    return rotvec_to_R(axis / s_ * np.arctan2(s_, c_)) @ R_tcp2base


def _pick_steps(session: CellSession, plan: GraspPlan, step: list, info: dict) -> tuple[str, str]:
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


def recover_after_failure(session: CellSession) -> bool:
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


__all__ = ["CARRY_JOINT_SPEED", "GRIP_FORCE", "classify_error", "execute_pick", "recover_after_failure"]
