"""Typed device interfaces (``typing.Protocol``): RGB-D camera, robot (state + motion), gripper.

Backends need no inheritance; they are chosen by URL (see ``sinref_app.drivers.registry``).
Conventions: metres, radians, seconds; ``T_flange2base`` maps flange-frame points into the robot
base frame; speeds in m/s (linear) or rad/s (joint); accelerations in m/s^2 or rad/s^2; gripper
position/force/speed as fractions in [0, 1] of the device's range unless a name says otherwise
(``_mm``, ``_n``). Every call may raise :class:`sinref_app.errors.DriverError` subclasses.
Backends that hold a connection also offer ``disconnect()`` (see ``registry.disconnect``); note
that a gripper's ``close()`` closes its *fingers*.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics


@dataclass(frozen=True)
class RGBDFrame:
    """One aligned RGB-D frame.

    ``rgb``: (H, W, 3) uint8 RGB; ``depth_raw``: (H, W) uint16 (or float) raw depth aligned to the
    colour camera, ``depth_m = depth_raw * depth_scale_m``; ``intrinsics``: the colour camera's;
    ``timestamp``: seconds (device or host clock); ``serial``: the device's serial number.
    """

    rgb: np.ndarray
    depth_raw: np.ndarray
    depth_scale_m: float
    intrinsics: CameraIntrinsics
    timestamp: float
    serial: str

    @property
    def depth_m(self) -> np.ndarray:
        from sinref_app.geometry.camera import depth_to_metres

        return depth_to_metres(self.depth_raw, self.depth_scale_m)


@runtime_checkable
class RGBDCamera(Protocol):
    """An RGB-D camera delivering depth aligned to colour."""

    @property
    def serial(self) -> str: ...

    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    def start(self) -> None: ...

    def get_frame(self, timeout_s: float = 2.0) -> RGBDFrame: ...

    def stop(self) -> None: ...


class RobotMode(enum.Enum):
    """Controller mode: TEACH (pendant), PLAY (program/remote execution), REMOTE, UNKNOWN."""

    TEACH = "teach"
    PLAY = "play"
    REMOTE = "remote"
    UNKNOWN = "unknown"


@dataclass(frozen=True)
class RobotStatus:
    """Snapshot of the robot's state."""

    T_flange2base: np.ndarray
    joints_rad: np.ndarray
    mode: RobotMode
    servo_on: bool
    moving: bool
    alarms: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)


@runtime_checkable
class RobotState(Protocol):
    """Read-only robot state (never interferes with motion)."""

    def status(self) -> RobotStatus: ...

    def T_flange2base(self) -> np.ndarray: ...

    def joints(self) -> np.ndarray: ...


@runtime_checkable
class RobotMotion(Protocol):
    """Robot motion commands. Moves block until arrival or ``timeout_s`` unless ``wait=False``."""

    def move_linear(
        self, T_flange2base: np.ndarray, speed: float, accel: float, *, wait: bool = True, timeout_s: float = 60.0
    ) -> None: ...

    def move_joints(
        self, joints_rad: np.ndarray, speed: float, accel: float, *, wait: bool = True, timeout_s: float = 60.0
    ) -> None: ...

    def stop(self) -> None:
        """Stop / hold immediately (safe to call at any time, from any thread)."""
        ...

    def set_servo(self, on: bool) -> None: ...

    def reset_alarms(self) -> None: ...


@runtime_checkable
class Robot(RobotState, RobotMotion, Protocol):
    """A robot offering both state and motion."""


class GripState(enum.Enum):
    """Gripper motion / grip state (DH-Robotics naming)."""

    MOVING = "moving"
    ARRIVED = "arrived"  # reached the target position without touching anything
    OBJECT_CAUGHT = "object_caught"
    OBJECT_DROPPED = "object_dropped"


@dataclass(frozen=True)
class GripperStatus:
    initialized: bool
    position: float  # 0 = closed, 1 = fully open (fraction of stroke)
    state: GripState
    position_mm: float | None = None


@runtime_checkable
class Gripper(Protocol):
    """A parallel gripper. ``force``/``speed``/``position`` are fractions in [0, 1]; values outside
    [0, 1] raise ``ValueError``. ``close``/``move_to`` with ``wait`` return on arrival or "object
    caught" and raise :class:`~sinref_app.errors.DeviceFaultError` on "object dropped"."""

    def initialize(self, timeout_s: float = 10.0) -> None: ...

    def open(self, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0) -> GripperStatus: ...

    def close(
        self, force: float = 0.3, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0
    ) -> GripperStatus: ...

    def move_to(
        self, position: float, force: float = 0.3, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0
    ) -> GripperStatus: ...

    def status(self) -> GripperStatus: ...


def require_object(gripper: Gripper) -> GripperStatus:
    """The status of a gripper that must be holding a part.

    Raises :class:`sinref_app.errors.ObjectDroppedError` when the gripper reports "object dropped",
    :class:`sinref_app.errors.DeviceFaultError` when it is not holding anything (call it before
    and during a transfer).
    """
    from sinref_app.errors import DeviceFaultError, ObjectDroppedError

    st = gripper.status()
    if st.state is GripState.OBJECT_DROPPED:
        raise ObjectDroppedError("gripper reports 'object dropped': the part slipped out; stop and check the grasp")
    if st.state is not GripState.OBJECT_CAUGHT:
        raise DeviceFaultError(f"gripper is not holding an object (state {st.state.value}, position {st.position:.3f})")
    return st


@runtime_checkable
class ArmModel(Protocol):
    """The arm's kinematic model: what the planners and the flows ask before anything moves.
    ``T_flange2base`` in metres, joint angles in radians."""

    def reachable(self, T_flange2base: np.ndarray) -> bool: ...

    def view_joints(self, T_flange2base: np.ndarray) -> np.ndarray | None:
        """Joint angles that put the flange at the pose, solved from the arm's home posture (a joint
        move gets there from anywhere), or None."""
        ...

    def fk(self, joints_rad: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class CellFacts:
    """What a cell's provider knows about it when no calibration file says otherwise (the simulated
    cell: its camera mount, its hand's TCP, views, bin and limits). Each value given from a file at
    a real cell takes precedence; each one used is listed as a stand-in."""

    T_cam2flange: np.ndarray
    T_tcp2flange: np.ndarray
    finger_axis_tcp: np.ndarray
    find_view: np.ndarray | None
    extra_views: tuple
    bin_drop: np.ndarray | None
    limits: object  # drivers.safety.SafetyLimits
    stand_in: str = ""
