"""Keyboard nudges of the box: actions, their effect, and the key-binding table the widget shows.

An action is a small value object (``kind``, ``axis``, ``sign``, ``coarse``); :func:`apply_action`
returns the nudged box. Moves and side changes are along the OBJECT's axes (the box's own x/y
after the yaw), so a side key always moves the face the operator sees highlighted.

Steps: fine 1 mm / 0.5 deg, coarse (Shift) 5 mm / 5 deg. With a 5 mm tolerance a fine step
reaches it from anywhere, coarse steps cover the proposal's typical 1-3 cm misses in few presses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.annotation.box import Box, Rz, wrap_angle

FINE_M = 0.001
COARSE_M = 0.005
FINE_YAW = np.radians(0.5)
COARSE_YAW = np.radians(5.0)
#: a box side never shrinks below this (metres)
MIN_SIZE_M = 0.002

AXES = "xyz"


@dataclass(frozen=True)
class Action:
    """``kind``: "move" (centre along axis), "grow" (side ``sign`` of ``axis`` outwards by a step; a
    negative ``amount`` sign shrinks it), "yaw" (about z), "drag" (a mouse drag in the image view:
    :mod:`sinref_app.annotation.drag` computes the box, this only names the step). ``sign`` +1 / -1;
    ``coarse`` picks the step."""

    kind: str
    axis: int = 0
    sign: int = 1
    coarse: bool = False
    shrink: bool = False

    @property
    def name(self) -> str:
        if self.kind == "drag":  # a mouse drag: the step's box is stored, the action only names it
            return "mouse drag"
        step = "coarse" if self.coarse else "fine"
        if self.kind == "move":
            return f"move {'+' if self.sign > 0 else '-'}{AXES[self.axis]} ({step})"
        if self.kind == "grow":
            side = f"{'+' if self.sign > 0 else '-'}{AXES[self.axis]} side"
            return f"{'shrink' if self.shrink else 'grow'} {side} ({step})"
        return f"yaw {'+' if self.sign > 0 else '-'} ({step})"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "axis": self.axis, "sign": self.sign, "coarse": self.coarse, "shrink": self.shrink}

    @classmethod
    def from_dict(cls, d: dict) -> "Action":
        return cls(str(d["kind"]), int(d.get("axis", 0)), int(d.get("sign", 1)), bool(d.get("coarse", False)),
                   bool(d.get("shrink", False)))


def apply_action(box: Box, a: Action) -> Box:
    """The box after action ``a`` (see :class:`Action`)."""
    step = COARSE_M if a.coarse else FINE_M
    c, s, yaw = box.centre, box.size, box.yaw_rad
    R = Rz(yaw)
    if a.kind == "move":
        c = c + R[:, a.axis] * step * a.sign
    elif a.kind == "grow":
        delta = -step if a.shrink else step
        new = max(MIN_SIZE_M, s[a.axis] + delta)
        delta = new - s[a.axis]
        s = s.copy()
        s[a.axis] = new
        c = c + R[:, a.axis] * (delta / 2) * a.sign  # the opposite side stays where it was
    elif a.kind == "yaw":
        yaw = wrap_angle(yaw + (COARSE_YAW if a.coarse else FINE_YAW) * a.sign)
    else:
        raise ValueError(f"unknown action kind {a.kind!r}")
    return Box(tuple(c), tuple(s), yaw)


def all_actions() -> list[Action]:
    """Every nudge (fine and coarse): 6 moves, 12 side changes, 2 yaws, each in 2 step sizes."""
    out = []
    for coarse in (False, True):
        for ax in range(3):
            for sg in (1, -1):
                out.append(Action("move", ax, sg, coarse))
        for ax in range(3):
            for sg in (1, -1):
                out.append(Action("grow", ax, sg, coarse, False))
                out.append(Action("grow", ax, sg, coarse, True))
        out.extend([Action("yaw", 2, 1, coarse), Action("yaw", 2, -1, coarse)])
    return out


@dataclass(frozen=True)
class KeyBinding:
    """A key (Qt key name without ``Key_``, e.g. "Left", "W") + whether Ctrl is held -> command.
    Shift held makes any nudge coarse. ``command`` is an :class:`Action` or "undo" / "redo" / "save"."""

    key: str
    ctrl: bool
    command: object
    help: str


def _b(key, action, help_, ctrl=False):
    return KeyBinding(key, ctrl, action, help_)


#: the key-binding table (data; the widget shows it and maps Qt keys through it). Letters are
#: layout-safe: grow keys on the top row, shrink keys right below them; Shift = coarse step.
KEY_BINDINGS: tuple[KeyBinding, ...] = (
    _b("Right", Action("move", 0, 1), "move +x"), _b("Left", Action("move", 0, -1), "move -x"),
    _b("Up", Action("move", 1, 1), "move +y"), _b("Down", Action("move", 1, -1), "move -y"),
    _b("PageUp", Action("move", 2, 1), "move up"), _b("PageDown", Action("move", 2, -1), "move down"),
    _b("W", Action("grow", 0, 1), "grow +x side"), _b("S", Action("grow", 0, 1, shrink=True), "shrink +x side"),
    _b("Q", Action("grow", 0, -1), "grow -x side"), _b("A", Action("grow", 0, -1, shrink=True), "shrink -x side"),
    _b("R", Action("grow", 1, 1), "grow +y side"), _b("F", Action("grow", 1, 1, shrink=True), "shrink +y side"),
    _b("E", Action("grow", 1, -1), "grow -y side"), _b("D", Action("grow", 1, -1, shrink=True), "shrink -y side"),
    _b("T", Action("grow", 2, 1), "grow top"), _b("G", Action("grow", 2, 1, shrink=True), "shrink top"),
    _b("Y", Action("grow", 2, -1), "grow bottom"), _b("H", Action("grow", 2, -1, shrink=True), "shrink bottom"),
    _b("X", Action("yaw", 2, 1), "turn + (ccw seen from above)"), _b("Z", Action("yaw", 2, -1), "turn - (cw)"),
    _b("Z", "undo", "undo", ctrl=True), _b("Y", "redo", "redo", ctrl=True), _b("Backspace", "undo", "undo"),
    _b("S", "save", "save", ctrl=True),
)


def lookup(key: str, ctrl: bool = False, shift: bool = False):
    """The command for a key press: an :class:`Action` (coarse with Shift), "undo"/"redo"/"save", or None."""
    for b in KEY_BINDINGS:
        if b.key == key and b.ctrl == ctrl:
            if isinstance(b.command, Action):
                c = b.command
                return Action(c.kind, c.axis, c.sign, shift, c.shrink)
            return b.command
    return None


def binding_for(action: Action) -> tuple[str, bool]:
    """(key, shift) that triggers ``action`` (the inverse of :func:`lookup`)."""
    for b in KEY_BINDINGS:
        c = b.command
        if isinstance(c, Action) and not b.ctrl and (c.kind, c.axis, c.sign, c.shrink) == (
                action.kind, action.axis, action.sign, action.shrink):
            return b.key, action.coarse
    raise KeyError(f"no key for {action}")


def bindings_text() -> str:
    """The binding table as lines for display ("Shift = coarse")."""
    lines = [f"{('Ctrl+' if b.ctrl else '') + b.key:>10}  {b.help}" for b in KEY_BINDINGS]
    return "\n".join(lines + [f"{'Shift':>10}  coarse step ({COARSE_M * 1000:.0f} mm / {np.degrees(COARSE_YAW):.0f} deg;"
                              f" fine {FINE_M * 1000:.0f} mm / {np.degrees(FINE_YAW):.1f} deg)"])
