"""Teach flow: onboard one object from one annotated RGB-D view of it on the board.

``teach_object(session, name, board=..., operator=..., staging=..., out_dir=...)``:

1. where the caller passes a ``staging`` (:class:`TeachStaging`: whoever puts the object on the
   board, e.g. the simulated cell's scene control in a harness), it stands the object on the board
   and the wrist camera is moved over the board through the safety layer (the first of a few
   oblique views the arm can reach); without one the operator has put object and camera there;
   then :func:`frame_whole_object`: when the annotator's proposal in that frame touches the image
   border (a tall object cut off), the camera looks again from higher and farther, aimed at the
   object's estimated box, until the whole object is in view (at most :data:`MAX_LOOKS` views);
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

import logging

import numpy as np

from sinref_app.annotation.store import prepare_for_estimation
from sinref_app.app.cell import CellSession
from sinref_app.errors import DeviceFaultError, SafetyViolation, SinrefError

log = logging.getLogger(__name__)

#: teach views around the board centre (azimuth, elevation in degrees, distance in m), tried in order
TEACH_VIEWS = ((180.0, 60.0, 0.40), (180.0, 50.0, 0.42), (165.0, 60.0, 0.38), (195.0, 60.0, 0.38), (180.0, 70.0, 0.40))
#: looking again when the object is cut off: per step the camera goes this much higher (deg) and
#: this many times farther, at most MAX_LOOKS more views (each costs a move and a proposal)
LOOK_AGAIN_ELEV_STEP_DEG = 8.0
LOOK_AGAIN_DIST_FACTOR = 1.3
MAX_LOOK_ELEV_DEG = 84.0
MAX_LOOKS = 3
#: the object's box should fill at most this share of the narrower field of view
FILL_SHARE = 0.6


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
    #: how many views the camera looked from before the annotator got its frame (1: the first)
    looks: int = 0
    #: what the operator should know (e.g. the object stayed cut off by the image border)
    notes: list[str] = field(default_factory=list)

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


@dataclass
class FramedView:
    """The frame the annotator gets, with how it was chosen: ``checks`` (one
    :class:`~sinref_app.annotation.framing.ViewCheck` per view looked from, in order) and
    ``notes`` (what the log should say, e.g. that the object stayed cut off)."""

    frame: object
    T_flange2base: np.ndarray
    checks: list = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def looks(self) -> int:
        return len(self.checks)


def _fit_distance(size_m, intrinsics) -> float:
    """Camera distance (m) at which a box of ``size_m`` (full sizes, m) fills :data:`FILL_SHARE` of
    the narrower field of view (pinhole: half extent / tan(half angle))."""
    r = 0.5 * float(np.linalg.norm(np.asarray(size_m, float)))
    half = min(np.arctan(0.5 * intrinsics.width / intrinsics.fx), np.arctan(0.5 * intrinsics.height / intrinsics.fy))
    return r / np.tan(half * FILL_SHARE)


def wider_views(staging: TeachStaging, check, T_cam2base: np.ndarray, intrinsics, step: int,
                base_view=TEACH_VIEWS[0]) -> list[np.ndarray]:
    """Flange poses to look again from (step 1, 2, ...): higher and farther than ``base_view``,
    aimed half-way between the board centre and the proposed box's centre (the board must stay in
    view for the annotator), at least as far as the box's size asks for. Base frame, m."""
    from sinref_app.geometry.transforms import apply_T

    az, el, d = base_view
    centre = np.asarray(staging.board_centre(), float)
    target = centre
    dist = d * LOOK_AGAIN_DIST_FACTOR ** step
    if check is not None and check.T_box2cam is not None:
        box_c = apply_T(T_cam2base, check.T_box2cam[:3, 3][None])[0]
        target = 0.5 * (centre + box_c)
        # the estimate comes from a cut-off view: it is too small, so never below the step's distance
        dist = max(dist, _fit_distance(check.size_m, intrinsics))
    elev = min(MAX_LOOK_ELEV_DEG, el + LOOK_AGAIN_ELEV_STEP_DEG * step)
    out = []
    for a in (az, az - 15.0, az + 15.0):  # the same side first, then a little to either side
        out.append(staging.view_pose(target, a, elev, dist, up=(-1.0, 0.0, 0.0)))
    return out


def frame_whole_object(session: CellSession, board, staging: TeachStaging | None,
                       say: Callable[[float, str], None] | None = None, name: str = "") -> FramedView:
    """The camera at a view of the board that shows the whole object (see the module docstring).

    Takes a frame where the camera is; while the annotator's proposal touches the image border and
    a ``staging`` can say where the board is, moves to :func:`wider_views` (through the safety
    layer) and looks again. Returns the best frame seen (the first clear one, else the least cut),
    the camera left where it was taken."""
    from sinref_app.annotation.framing import check_view

    say = say or (lambda f, m: None)
    frame, T_fl = session.capture_posed()
    check = check_view(frame.rgb, frame.depth_m, frame.intrinsics, board)
    views = [(check, frame, T_fl)]
    step = 0
    while not check.ok and staging is not None and step < MAX_LOOKS:
        session.check_stopped()
        step += 1
        say(0.5, f"{name}: cut off by the image border, looking from higher and farther ({step}/{MAX_LOOKS})")
        T_cam2base = T_fl @ np.asarray(session.T_cam2flange, float)
        poses = wider_views(staging, check, T_cam2base, frame.intrinsics, step)
        try:
            move_to_first_reachable(session, poses)
        except DeviceFaultError:
            continue  # none of this step's views reachable: try the next (higher, farther) one
        frame, T_fl = session.capture_posed()
        check = check_view(frame.rgb, frame.depth_m, frame.intrinsics, board)
        views.append((check, frame, T_fl))
    best = next((v for v in views if v[0].ok), None) or min(views, key=lambda v: v[0].badness)
    out = FramedView(best[1], best[2], [v[0] for v in views])
    if not best[0].ok:
        out.notes.append(f"{name}: no view showed the whole object ({best[0].reason or 'no proposal'}); "
                         "check the box's size in the annotator")
    if best is not views[-1]:
        session.go_to_view(best[2])  # back to the view of the frame the annotator gets
    return out


def prepare_teach_view(session: CellSession, name: str,
                       progress: Callable[[float, str], None] | None = None,
                       staging: TeachStaging | None = None, *, yaw: float = 0.0,
                       on_framed: Callable[[FramedView], None] | None = None) -> tuple:
    """The object on the board in the camera's view; returns ``(frame, staged, T_back)`` for
    :func:`finish_teach_view` (``staged`` = ``(staging, token)`` or None).

    With a ``staging`` the object is stood on the board and the camera goes over the board through
    the safety layer (the teach views) and :func:`frame_whole_object` picks the view that shows the
    whole object (``on_framed(view)`` hears how: a benchmark's hook); ``yaw`` (rad) turns the staged
    object about the vertical; without a staging the operator has placed object and camera, and
    the frame is taken as is."""
    say = progress or (lambda f, m: None)
    T_back = session.T_flange2base()
    staged = None
    if staging is not None:
        say(0.2, f"{name}: onto the board")
        staged = (staging, staging.stage_on_board(name, yaw) if yaw else staging.stage_on_board(name))
        try:
            say(0.4, f"{name}: camera over the board")
            move_to_first_reachable(session, teach_views(staging))
            say(0.6, f"{name}: checking the whole object is in view")
            framed = frame_whole_object(session, _default_board(), staging, say, name)
        except BaseException:
            staging.restore(staged[1])
            raise
        for note in framed.notes:
            log.warning("%s", note)
        if on_framed is not None:
            on_framed(framed)
        say(0.9, "captured")
        return framed.frame, staged, T_back
    say(0.8, "capture")
    return session.capture(), staged, T_back


def _default_board():
    from sinref_app.app.calibration_flow import DEFAULT_BOARD
    from sinref_app.calibration.boards import load_board

    return load_board(DEFAULT_BOARD)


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
        board = _default_board()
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
            framed = frame_whole_object(session, board, staging, say, f"teach {name}")
            frame = framed.frame
            result.looks = framed.looks
            result.notes.extend(framed.notes)
        else:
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
        prepare_for_estimation(rec)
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


__all__ = ["FramedView", "MAX_LOOKS", "frame_whole_object", "wider_views", "TEACH_VIEWS", "TeachResult", "TeachStaging", "teach_views", "finish_teach_view", "move_to_first_reachable", "prepare_teach_view", "teach_object"]
