"""The annotation of one frame: board pose, proposal, nudges with undo/redo, mask and record.

:class:`AnnotationSession` is the small state object the widget, the CLI and the simulated
operator share. Every change calls the ``on_change`` hooks (the store's autosave is one). The box
history is a list of boxes with the action that produced each one; ``index`` points at the current
box, so undo/redo move the index and a new action after an undo drops the redo tail.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sinref_app.annotation.board import BoardObservation, observe_board
from sinref_app.annotation.box import Box
from sinref_app.annotation.nudges import Action, apply_action
from sinref_app.annotation.proposal import FrameGeometry, Proposal, frame_geometry, object_mask, propose_box
from sinref_app.calibration.boards import BoardSpec, load_board
from sinref_app.errors import IntrinsicsError, InvalidDepthError, InvalidMaskError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import DEPTH_SCALE_M, ReferenceRecord


def frame_fingerprint(rgb: np.ndarray, depth_m: np.ndarray) -> str:
    """SHA-1 of the RGB bytes and the depth quantised as a reference stores it (0.1 mm), so a frame
    reloaded from the autosave has the fingerprint of the frame it was taken from."""
    h = hashlib.sha1()
    rgb = np.ascontiguousarray(np.asarray(rgb, np.uint8))
    h.update(str(rgb.shape).encode())
    h.update(rgb.tobytes())
    d = np.clip(np.round(np.nan_to_num(np.asarray(depth_m, float)) / DEPTH_SCALE_M), 0, 65535).astype(np.uint16)
    h.update(np.ascontiguousarray(d).tobytes())
    return h.hexdigest()


def check_frame(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Validated (rgb uint8 (H, W, 3), depth float64 metres) or a typed error."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise IntrinsicsError(f"the annotated image must be (H, W, 3) RGB, got shape {rgb.shape}")
    if depth_m is None:
        raise InvalidDepthError("the annotated frame has no depth image; the annotator needs RGB-D")
    depth = np.asarray(depth_m, dtype=np.float64)
    intrinsics.check_image(rgb, "annotated rgb")
    intrinsics.check_image(depth, "annotated depth")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    if not np.any(depth > 0):
        raise InvalidDepthError("the annotated frame's depth is missing (all zero / NaN); check the depth file and its scale")
    return rgb.astype(np.uint8), depth


@dataclass
class AnnotationSession:
    """State of one annotation (see module docstring). Build it with :meth:`start`."""

    name: str
    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    board: BoardSpec
    observation: BoardObservation
    geometry: FrameGeometry
    proposal: Proposal
    fingerprint: str
    boxes: list[Box] = field(default_factory=list)
    actions: list[Action | None] = field(default_factory=list)  # actions[k] made boxes[k]; None for the proposal
    index: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)
    on_change: list[Callable[["AnnotationSession"], None]] = field(default_factory=list)
    _mask_cache: tuple[Box, np.ndarray] | None = None

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def start(cls, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, board: BoardSpec | str, *,
              name: str, dist: tuple[float, ...] = ()) -> "AnnotationSession":
        """Board pose and proposed box of a frame.

        Raises
        ------
        InvalidDepthError, IntrinsicsError, BoardNotVisibleError, ObjectNotFoundError
        """
        spec = board if isinstance(board, BoardSpec) else load_board(board)
        rgb, depth = check_frame(rgb, depth_m, intrinsics)
        t0 = time.perf_counter()
        obs = observe_board(rgb, intrinsics, spec, dist)
        t1 = time.perf_counter()
        geo = frame_geometry(depth, intrinsics, obs.T_board2cam, spec)
        prop = propose_box(geo, depth, spec)
        t2 = time.perf_counter()
        s = cls(name, rgb, depth, intrinsics, spec, obs, geo, prop, frame_fingerprint(rgb, depth),
                [prop.box], [None], 0, {"board_s": t1 - t0, "proposal_s": t2 - t1})
        return s

    # -- the box and its history ------------------------------------------------------------------

    @property
    def box(self) -> Box:
        return self.boxes[self.index]

    @property
    def presses(self) -> int:
        """Nudges in the current history (undone ones excluded)."""
        return self.index

    def _changed(self) -> None:
        for f in list(self.on_change):
            f(self)

    def apply(self, action: Action) -> Box:
        """Nudge the current box; drops any redo tail."""
        return self.set_box(apply_action(self.box, action), action)

    def set_box(self, box: Box, action: Action | None = None) -> Box:
        """Replace the current box by ``box`` as one history step (e.g. restoring a state)."""
        del self.boxes[self.index + 1:]
        del self.actions[self.index + 1:]
        self.boxes.append(box)
        self.actions.append(action)
        self.index += 1
        self._changed()
        return box

    def can_undo(self) -> bool:
        return self.index > 0

    def can_redo(self) -> bool:
        return self.index < len(self.boxes) - 1

    def undo(self) -> Box:
        if self.can_undo():
            self.index -= 1
            self._changed()
        return self.box

    def redo(self) -> Box:
        if self.can_redo():
            self.index += 1
            self._changed()
        return self.box

    def reset(self) -> Box:
        """Back to the proposal (as one undoable step)."""
        return self.set_box(self.proposal.box)

    # -- outputs ------------------------------------------------------------------------------------

    def T_obj2cam(self, box: Box | None = None) -> np.ndarray:
        return (box or self.box).T_obj2cam(self.observation.T_board2cam)

    def mask(self) -> np.ndarray:
        """(H, W) bool object mask of the current box (cached per box)."""
        if self._mask_cache is None or self._mask_cache[0] != self.box:
            self._mask_cache = (self.box, object_mask(self.geometry, self.box))
        return self._mask_cache[1]

    def to_record(self, notes: str = "") -> ReferenceRecord:
        """The reference record of the current box: object frame origin = box centre.

        Raises
        ------
        InvalidMaskError
            the box holds no (or too few) object points.
        """
        m = self.mask()
        if not m.any():
            raise InvalidMaskError("the box holds no object points; move it onto the object")
        rec = ReferenceRecord(
            name=self.name, rgb=self.rgb, depth_m=self.depth_m, mask=m, intrinsics=self.intrinsics,
            T_obj2cam=self.T_obj2cam(), box_size_m=self.box.size, box_center_m=np.zeros(3),
            notes=notes or f"annotated on board {self.board.name} with {self.presses} key presses",
        )
        rec.validate()
        return rec

    def history(self) -> dict:
        """The annotation's own history (board pose, proposal, each nudge) for ``annotation.json``."""
        return {
            "schema": "sinref.annotation", "version": 1, "name": self.name, "fingerprint": self.fingerprint,
            "board": self.observation.to_dict(), "plane_up": self.proposal.plane.to_dict(),
            "proposal": self.proposal.box.to_dict(), "proposal_stats": self.proposal.stats,
            "steps": [{"action": None if a is None else a.to_dict(), "name": "proposal" if a is None else a.name,
                       "box": b.to_dict()} for a, b in zip(self.actions, self.boxes)],
            "index": self.index, "presses": self.presses,
            "frames": "up = board frame turned 180 deg about x (z up out of the table); boxes in the up frame, metres",
        }

    def restore_history(self, h: dict) -> None:
        """Restore boxes/actions/index from :meth:`history` output (same frame, checked by the caller)."""
        steps = h.get("steps") or []
        if not steps:
            return
        self.boxes = [Box.from_dict(s["box"]) for s in steps]
        self.actions = [None if s.get("action") is None else Action.from_dict(s["action"]) for s in steps]
        self.index = int(min(max(0, h.get("index", len(steps) - 1)), len(steps) - 1))
        self._mask_cache = None
