"""Teach flow: onboard one object from one annotated RGB-D view of it on the board.

``teach_object(session, name, board=..., operator=..., out_dir=...)``:

1. on ``sim://`` the object is put on the board (scene set-up by the sim driver, as a person would
   at the cell); at a real cell the operator has put it there;
2. the wrist camera is moved over the board through the safety layer (the first of a few oblique
   views the arm can reach; at a real cell without views: the camera stays where it is);
3. one frame is captured and handed to the annotator
   (:func:`sinref_app.annotation.onboard.onboard_view`): the operator (the window's annotator
   widget, or the simulated operator on ``sim://``) confirms or nudges the proposed box;
4. the reference record is written atomically under ``out_dir/<name>``; on ``sim://`` the object is
   put back where it was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sinref_app.app.cell import CellSession
from sinref_app.errors import DeviceFaultError, SafetyViolation, SinrefError

#: teach views around the board centre (azimuth, elevation in degrees, distance in m), tried in order
TEACH_VIEWS = ((180.0, 60.0, 0.40), (180.0, 50.0, 0.42), (165.0, 60.0, 0.38), (195.0, 60.0, 0.38), (180.0, 70.0, 0.40))


@dataclass
class TeachResult:
    """What teaching one object produced: the record (None on failure) and where it was written."""

    name: str
    record: object | None = None
    path: Path | None = None
    presses: int = 0
    reason: str = ""
    stand_ins: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.record is not None


def move_to_first_reachable(session: CellSession, poses: list[np.ndarray]) -> np.ndarray:
    """Move to the first flange pose the arm reaches (checked before anything moves); returns it."""
    last = "no candidate views"
    for T in poses:
        if not session.reachable(T):
            last = f"pose at {np.round(T[:3, 3], 3).tolist()} is not reachable"
            continue
        try:
            session.go_to_view(T)
            return T
        except DeviceFaultError as e:  # refused before motion (IK on the way) : try the next
            last = str(e)
            if session.robot.fault and not session.stopped.is_set():
                session.robot.acknowledge_fault()
    raise DeviceFaultError(f"none of the {len(poses)} views is reachable: {last}")


def prepare_teach_view(session: CellSession, name: str,
                       progress: Callable[[float, str], None] | None = None) -> tuple:
    """The object on the board in the camera's view; returns ``(frame, staged, T_back)`` for
    :func:`finish_teach_view`.

    On ``sim://`` the simulated cell stands the object on the board (what a person does at the
    cell) and the camera goes over the board through the safety layer (the teach views); at a real
    cell the operator has placed object and camera, and the frame is taken as is."""
    say = progress or (lambda f, m: None)
    T_back = session.T_flange2base()
    staged = None
    sim = session.sim
    if sim is not None:
        say(0.2, f"{name}: onto the board")
        staged = sim.stage_on_board(name)
        try:
            views = [sim.view_pose(sim.board_centre(), az, el, d, up=(-1.0, 0.0, 0.0)) for az, el, d in TEACH_VIEWS]
            say(0.4, f"{name}: camera over the board")
            move_to_first_reachable(session, views)
        except BaseException:
            sim.restore(staged)
            raise
    say(0.8, "capture")
    return session.capture(), staged, T_back


def finish_teach_view(session: CellSession | None, staged, T_back) -> None:
    """Undo :func:`prepare_teach_view`: the camera back where it was and (sim) the object back."""
    if session is None:
        return
    try:
        if session.sim is not None:
            session.move(T_back)
    finally:
        if staged is not None:
            session.sim.restore(staged)


def teach_object(session: CellSession, name: str, *, board=None, operator=None, out_dir: str | Path,
                 progress: Callable[[float, str], None] | None = None) -> TeachResult:
    """Onboard ``name`` (see module docstring). Raises :class:`SinrefError` subclasses on bad
    input or a stop; an annotation the operator abandons comes back as a result with a reason."""
    from sinref_app.io.reference import save_reference

    say = progress or (lambda f, m: None)
    out_dir = Path(out_dir)
    result = TeachResult(name)
    if board is None:
        from sinref_app.app.calibration_flow import DEFAULT_BOARD
        from sinref_app.calibration.boards import load_board

        board = load_board(DEFAULT_BOARD)
    sim = session.sim
    staged = None
    T_home = session.T_flange2base()
    try:
        if sim is not None:
            say(0.1, f"teach {name}: put it on the board")
            staged = sim.stage_on_board(name)
            views = [sim.view_pose(sim.board_centre(), az, el, d, up=(-1.0, 0.0, 0.0)) for az, el, d in TEACH_VIEWS]
            say(0.3, f"teach {name}: camera over the board")
            move_to_first_reachable(session, views)
        elif operator is None:
            raise SafetyViolation("teaching at a real cell needs the operator's annotator (operator=...)")
        frame = session.capture()
        session.check_stopped()
        say(0.6, f"teach {name}: annotate")
        if operator is None and sim is not None:
            # the simulated operator stands in for the person at the keyboard: it knows the
            # simulator's truth and presses, each time, the key that reduces the box error most
            from sinref_app.annotation.sim_operator import operator_for_sim_object

            operator = operator_for_sim_object(sim.cell, name, asset=sim.asset(name))
            result.stand_ins.append("annotator key presses from the simulated operator (it knows the simulator's truth)")
        rec, presses, notes = _annotate(session, name, frame, board, operator, out_dir)
        result.presses = presses
        result.stand_ins.extend(notes)
        if rec is None:
            result.reason = "the annotation was abandoned"
            return result
        result.record = rec
        result.path = save_reference(rec, out_dir / name)
        say(0.9, f"teach {name}: saved")
        if sim is not None:
            session.go_to_view(T_home)
    finally:
        if staged is not None:
            sim.restore(staged)
    return result


def _annotate(session, name, frame, board, operator, out_dir):
    """Run the annotator on the frame; returns (record or None, presses, stand-in notes)."""
    from sinref_app.annotation.onboard import onboard_view

    try:
        res = onboard_view(frame.rgb, frame.depth_m, frame.intrinsics, board, name=name, operator=operator,
                           out=None)
    except SinrefError:
        raise
    return getattr(res, "record", None), int(getattr(res, "presses", 0) or 0), []


__all__ = ["TEACH_VIEWS", "TeachResult", "finish_teach_view", "move_to_first_reachable", "prepare_teach_view", "teach_object"]
