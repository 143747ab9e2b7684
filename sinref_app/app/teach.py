"""Teach flow: onboard one object from one annotated RGB-D view of it on the board.

``teach_object(session, name, board=..., operator=..., staging=..., out_dir=...)``:

1. where the caller passes a ``staging`` (:class:`TeachStaging`: whoever puts the object on the
   board, e.g. the simulated cell's scene control in a harness), it stands the object on the board
   and the wrist camera is moved over the board through the safety layer (the first of a few
   oblique views the arm can reach); without one the operator has put object and camera there;
2. one frame is captured and handed to the annotator
   (:func:`sinref_app.annotation.onboard.onboard_view`): the ``operator`` the caller passes (the
   window's annotator widget, or a harness's simulated operator) confirms or nudges the proposed box;
3. the reference record is written atomically under ``out_dir/<name>``; the staging puts the
   object back where it was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from sinref_app.app.cell import CellSession
from sinref_app.errors import DeviceFaultError, SafetyViolation, SinrefError

#: teach views around the board centre (azimuth, elevation in degrees, distance in m), tried in order
TEACH_VIEWS = ((180.0, 60.0, 0.40), (180.0, 50.0, 0.42), (165.0, 60.0, 0.38), (195.0, 60.0, 0.38), (180.0, 70.0, 0.40))


class TeachStaging(Protocol):
    """Puts an object on the board for teaching and back afterwards (a person at a real cell; the
    simulated cell's scene control in a harness). Frames: base frame, metres."""

    def stage_on_board(self, name: str, yaw: float = 0.0) -> object: ...

    def restore(self, token: object) -> None: ...

    def board_centre(self) -> np.ndarray: ...

    def view_pose(self, target, azim_deg: float, elev_deg: float, dist: float, up=(0.0, 0.0, 1.0)) -> np.ndarray: ...


def teach_views(staging: TeachStaging) -> list[np.ndarray]:
    """The flange poses of :data:`TEACH_VIEWS` over the staging's board."""
    centre = staging.board_centre()
    return [staging.view_pose(centre, az, el, d, up=(-1.0, 0.0, 0.0)) for az, el, d in TEACH_VIEWS]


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
                if not session.auto_recover:
                    raise
                session.recover_fault()
    raise DeviceFaultError(f"none of the {len(poses)} views is reachable: {last}")


def prepare_teach_view(session: CellSession, name: str,
                       progress: Callable[[float, str], None] | None = None,
                       staging: TeachStaging | None = None) -> tuple:
    """The object on the board in the camera's view; returns ``(frame, staged, T_back)`` for
    :func:`finish_teach_view` (``staged`` = ``(staging, token)`` or None).

    With a ``staging`` the object is stood on the board and the camera goes over the board through
    the safety layer (the teach views); without one the operator has placed object and camera, and
    the frame is taken as is."""
    say = progress or (lambda f, m: None)
    T_back = session.T_flange2base()
    staged = None
    if staging is not None:
        say(0.2, f"{name}: onto the board")
        staged = (staging, staging.stage_on_board(name))
        try:
            say(0.4, f"{name}: camera over the board")
            move_to_first_reachable(session, teach_views(staging))
        except BaseException:
            staging.restore(staged[1])
            raise
    say(0.8, "capture")
    return session.capture(), staged, T_back


def finish_teach_view(session: CellSession | None, staged, T_back) -> None:
    """Undo :func:`prepare_teach_view`: the camera back where it was and the staged object back."""
    if session is None or staged is None:
        return
    staging, token = staged
    try:
        session.move(T_back)
    finally:
        staging.restore(token)


def teach_object(session: CellSession, name: str, *, board=None, operator=None, out_dir: str | Path,
                 progress: Callable[[float, str], None] | None = None,
                 staging: TeachStaging | None = None) -> TeachResult:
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
    if operator is None:
        raise SafetyViolation("teaching needs the operator's annotator (operator=...)")
    staged = None
    T_home = session.T_flange2base()
    try:
        if staging is not None:
            say(0.1, f"teach {name}: put it on the board")
            staged = staging.stage_on_board(name)
            say(0.3, f"teach {name}: camera over the board")
            move_to_first_reachable(session, teach_views(staging))
        frame = session.capture()
        session.check_stopped()
        say(0.6, f"teach {name}: annotate")
        if getattr(operator, "stand_in", ""):  # a simulated operator says what it stands in for
            result.stand_ins.append(str(operator.stand_in))
        rec, presses, notes = _annotate(session, name, frame, board, operator, out_dir)
        result.presses = presses
        result.stand_ins.extend(notes)
        if rec is None:
            result.reason = "the annotation was abandoned"
            return result
        result.record = rec
        result.path = save_reference(rec, out_dir / name)
        say(0.9, f"teach {name}: saved")
        if staging is not None:
            session.go_to_view(T_home)
    finally:
        if staged is not None and staging is not None:
            staging.restore(staged)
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


__all__ = ["TEACH_VIEWS", "TeachResult", "TeachStaging", "teach_views", "finish_teach_view", "move_to_first_reachable", "prepare_teach_view", "teach_object"]
