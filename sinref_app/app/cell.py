"""A connected robot cell: camera, robot (behind the safety layer), gripper and their calibrations.

:class:`CellSession` is what every flow (teach, find, grasp all), the window and the command line
hold. It resolves the device URLs through :func:`sinref_app.drivers.registry.resolve_cell` and opens
them with the drivers of a real cell: for ``sim://`` the simulated cell runs as its own process
and serves its arm over HSES, its gripper over Modbus TCP and its wrist camera as an RGB-D stream,
so the session (and everything above it) runs exactly the code a real cell runs. The robot is
wrapped in :class:`~sinref_app.drivers.safety.SafeRobot`. The session carries:

- ``T_cam2flange``: from a hand-eye calibration file (``kind = hand_eye``, eye-in-hand), or the
  cell provider's facts (the simulated camera mount: a stand-in, listed in :attr:`CellSession.stand_ins`);
- ``T_tcp2flange``: from a TCP calibration file (``T_flange2tool`` inverted), or the provider's;
- ``arm_model``: the arm's kinematic model (:class:`~sinref_app.drivers.interfaces.ArmModel`:
  reachability, view joints) where the cell has one; without one, reachability is the workspace box;
- ``auto_recover``: the caller's choice whether a latched fault after a refused or failed move is
  cleared by the flow (unattended harnesses) or left for the operator to inspect (the default).

Threads: :meth:`CellSession.stop` may be called from any thread (the window's STOP button): it
latches a fault in the safety layer first (every later move is refused) and then halts the robot
and the gripper, so a flow running on a worker thread stops at its current motion.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import dataclasses

from sinref_app.calibration.store import load_calibration
from sinref_app.drivers import registry
from sinref_app.drivers.interfaces import ArmModel, CellFacts, Gripper, RGBDCamera, Robot
from sinref_app.drivers.safety import SafeRobot, SafetyLimits
from sinref_app.errors import OperatorStop, SafetyViolation, SinrefError
from sinref_app.geometry.transforms import check_T, invert_T

log = logging.getLogger(__name__)

#: motion speeds used by the flows (m/s): below the safety layer's reduced-speed cap (0.25 m/s)
TRAVEL_SPEED = 0.2
APPROACH_SPEED = 0.1
ACCEL = 1.0
JOINT_SPEED = 0.5  # rad/s, below the safety layer's 30 deg/s cap
JOINT_ACCEL = 1.5  # rad/s^2
#: height (m, base frame) the flange rises to before travelling to a view
CLEAR_Z_M = 0.35


@dataclass
class CellSession:
    """An open cell (see module docstring). Build it with :meth:`open`."""

    camera: RGBDCamera
    robot: SafeRobot
    gripper: Gripper
    T_cam2flange: np.ndarray
    T_tcp2flange: np.ndarray
    #: the URLs the devices were opened with (what the drivers speak to)
    urls: dict[str, str]
    #: the URLs the caller asked for (``sim://`` resolves to the simulated cell's served protocols)
    requested_urls: dict[str, str] = field(default_factory=dict)
    stand_ins: list[str] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    #: the arm's kinematic model (IK reachability, view joints) or None (workspace box only)
    arm_model: ArmModel | None = None
    #: clear latched faults after a refused or failed move without asking (unattended runs only)
    auto_recover: bool = False
    #: flange pose for the find view (None: capture from wherever the robot is)
    find_view: np.ndarray | None = None
    #: further flange poses the camera looks from when the find view leaves an object unpicked
    #: (not found, pose rejected, no grasp) or a pick failed: a second look from another side
    extra_views: list = field(default_factory=list)
    #: TCP position (base frame, m) above which a picked part is released (None: no bin configured)
    bin_drop: np.ndarray | None = None
    #: unit vector between the fingertips in the TCP frame (what the fingers close along)
    finger_axis_tcp: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    #: the gripper's full stroke (m); the DH PGI-140-80 opens 80 mm
    stroke_m: float = 0.080
    stopped: threading.Event = field(default_factory=threading.Event)
    stop_reason: str = ""
    _raw_robot: Robot | None = None
    _on_event: Callable[[str], None] | None = None

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, camera_url: str = "sim://", robot_url: str = "sim://", gripper_url: str = "sim://", *,
             limits: SafetyLimits | None = None, confirm: Callable | None = None,
             on_event: Callable[[str], None] | None = None, assume_yes: bool = False,
             handeye: str | Path | None = None, tcp: str | Path | None = None,
             bin_drop=None, find_view=None, extra_views=None, auto_recover: bool = False) -> "CellSession":
        """Open the three devices and the safety layer.

        ``limits``: :class:`~sinref_app.drivers.safety.SafetyLimits` (default: the cell provider's,
        e.g. the simulated cell's workspace; required at a real robot). ``confirm(MotionRequest) ->
        bool`` asks the operator before every motion; without it motion needs ``assume_yes=True``.
        ``handeye`` / ``tcp``: calibration files (:mod:`sinref_app.calibration.store`). ``bin_drop``:
        TCP position (x, y, z in m, base frame) over the bin. ``find_view``: 4x4 flange pose of the
        find view; ``extra_views``: further view poses for a second look. ``auto_recover``: see the
        module docstring.
        """
        registry.check_cell_urls(camera_url, robot_url, gripper_url)
        # every refusal that needs no device comes first: nothing is opened for a cell that is refused
        provided = registry.cell_has_provider(robot_url)  # the cell's provider knows its facts
        if limits is None and not provided:
            raise SafetyViolation("a real robot needs safety limits (workspace box); none were given")
        T_cam2flange = T_tcp2flange = None
        if handeye is not None:
            rec = load_calibration(handeye, "hand_eye")
            if "T_cam2flange" not in rec["result"]:
                raise SafetyViolation(f"{handeye}: is an eye-to-hand calibration; the grasp flows need eye-in-hand T_cam2flange")
            T_cam2flange = check_T(rec["result"]["T_cam2flange"], atol=1e-4)
        elif not provided:
            raise SafetyViolation("a real cell needs a hand-eye calibration file (--handeye) for T_cam2flange")
        if tcp is not None:
            rec = load_calibration(tcp, "tcp")
            T_tcp2flange = invert_T(check_T(rec["result"]["T_flange2tool"], atol=1e-4))
        elif not provided:
            raise SafetyViolation("a real cell needs a TCP calibration file (--tcp) for T_tcp2flange")
        if find_view is not None:
            find_view = check_T(find_view, atol=1e-4)
        if extra_views is not None:
            extra_views = [check_T(T, atol=1e-4) for T in extra_views]
        if bin_drop is not None:
            bin_drop = np.asarray(bin_drop, float).reshape(3)
        resolved = registry.resolve_cell(camera_url, robot_url, gripper_url)
        facts: CellFacts | None = resolved.facts  # type: ignore[assignment]
        stand_ins: list[str] = []
        events: list[str] = []
        camera = raw_robot = gripper = None  # released again if anything below fails (no device is left connected)
        try:
            camera = registry.open_camera(resolved.urls["camera"])
            raw_robot = registry.open_robot(resolved.urls["robot"])
            gripper = registry.open_gripper(resolved.urls["gripper"])
            if facts is not None:
                if limits is None:
                    limits = facts.limits
                elif limits.joint_lower is None:
                    # the arm's joint limits, so views are reached by joint moves
                    limits = dataclasses.replace(limits, joint_lower=facts.limits.joint_lower,
                                                 joint_upper=facts.limits.joint_upper)
            assert limits is not None

            def event(msg: str) -> None:
                events.append(msg)
                if on_event is not None:
                    on_event(msg)

            arm_model: ArmModel | None = resolved.arm_model  # type: ignore[assignment]
            safe = SafeRobot(raw_robot, limits, confirm=confirm, assume_yes=assume_yes, on_event=event,
                             forward_kinematics=arm_model.fk if arm_model is not None else None)
            if T_cam2flange is None:  # the provider's (checked above)
                assert facts is not None
                T_cam2flange = np.asarray(facts.T_cam2flange, float)
                stand_ins.append("T_cam2flange = the simulated camera mount (no hand-eye file given; "
                                 "`sinref calib hand-eye` recovers it at a real cell)")
            if T_tcp2flange is None:
                assert facts is not None
                T_tcp2flange = np.asarray(facts.T_tcp2flange, float)
            if facts is not None and facts.stand_in:
                stand_ins.append(f"arm: {facts.stand_in}")
            session = cls(camera=camera, robot=safe, gripper=gripper, T_cam2flange=T_cam2flange,
                          T_tcp2flange=T_tcp2flange, urls=dict(resolved.urls), requested_urls=dict(resolved.requested),
                          stand_ins=stand_ins, events=events, arm_model=arm_model, auto_recover=auto_recover,
                          _raw_robot=raw_robot, _on_event=on_event)
            if facts is not None:
                session.finger_axis_tcp = np.asarray(facts.finger_axis_tcp, float)
                session.find_view = facts.find_view
                session.extra_views = list(facts.extra_views)
                session.bin_drop = facts.bin_drop
            if find_view is not None:
                session.find_view = find_view
            if extra_views is not None:
                session.extra_views = list(extra_views)
            if bin_drop is not None:
                session.bin_drop = bin_drop
            camera.start()
            gripper.initialize()
        except BaseException:
            _release(camera, raw_robot, gripper)
            raise
        return session

    # ------------------------------------------------------------------ state
    @property
    def views(self) -> list:
        """Every flange pose a find may look from: the find view (index 0, None = where the robot
        is), then the extra views (``find_all(view=k)``)."""
        return [self.find_view] + list(self.extra_views)

    def T_flange2base(self) -> np.ndarray:
        return self.robot.T_flange2base()

    def capture(self):
        """One RGB-D frame (:class:`~sinref_app.drivers.interfaces.RGBDFrame`) from the camera."""
        return self.camera.get_frame()

    def capture_posed(self):
        """``(frame, T_flange2base)``: a frame and the flange pose it was taken from."""
        T = self.robot.T_flange2base()
        return self.camera.get_frame(), T

    def reachable(self, T_flange2base: np.ndarray) -> bool:
        """Whether the arm can reach this flange pose (the arm model's IK where the cell has one, and
        always inside the safety layer's workspace)."""
        if self.arm_model is not None and not self.arm_model.reachable(T_flange2base):
            return False
        try:
            self.robot.check_pose(T_flange2base)
            return True
        except SinrefError:
            return False

    # ------------------------------------------------------------------ motion helpers used by the flows
    def check_stopped(self) -> None:
        """Raise :class:`~sinref_app.errors.OperatorStop` if STOP was pressed (the flows call it
        between steps)."""
        if self.stopped.is_set():
            raise OperatorStop(f"stopped by the operator: {self.stop_reason or 'STOP'}; press Acknowledge when the cell is safe")

    def move(self, T_flange2base: np.ndarray, speed: float = TRAVEL_SPEED) -> None:
        """One straight-line flange move through the safety layer (refused after STOP)."""
        self.check_stopped()
        self.robot.move_linear(T_flange2base, speed, ACCEL)
        self.check_stopped()

    def go_to_view(self, T_view: np.ndarray, *, joint_speed: float | None = None) -> None:
        """Move to a view pose from anywhere: first straight up (clear of the parts), then, where the
        arm model solves the view's joints, by a joint move (a straight line between far-apart wrist
        orientations can leave the arm's reachable set), else on a straight line."""
        self.check_stopped()
        T = self.T_flange2base()
        if T[2, 3] < CLEAR_Z_M - 0.01:
            up = T.copy()
            up[2, 3] = CLEAR_Z_M
            try:
                self.move(up, APPROACH_SPEED)
            except SinrefError:
                self.check_stopped()
                if self.robot.fault is not None and not self.auto_recover:
                    raise
                self.recover_fault()
        q = self.arm_model.view_joints(T_view) if self.arm_model is not None else None
        if q is not None and self.robot.limits.joint_lower is not None:
            self.check_stopped()
            self.robot.move_joints(q, joint_speed or JOINT_SPEED, JOINT_ACCEL)
            self.check_stopped()
        else:
            self.move(T_view)

    def recover_fault(self) -> None:
        """Clear a latched fault and the controller's alarms and HOLD after a refused or failed move
        (what the operator's Acknowledge does; the unattended flows call it when ``auto_recover``)."""
        try:
            self.robot.reset_alarms()
        except SinrefError as e:
            log.warning("reset alarms failed: %s", e)
            self.robot.acknowledge_fault()

    # ------------------------------------------------------------------ stop / acknowledge / close
    def stop(self, reason: str = "STOP pressed") -> None:
        """Halt robot and gripper through the safety layer; safe from any thread, never raises."""
        self.stop_reason = reason
        self.stopped.set()
        self.robot.halt(reason)  # latches the fault first: the flow's next move is refused
        try:
            st = self.gripper.status()
            self.gripper.move_to(float(np.clip(st.position, 0.0, 1.0)), 0.3, 0.5, wait=False)  # hold where it is
        except Exception as e:
            log.warning("gripper hold after STOP failed: %s", e)

    def acknowledge(self) -> None:
        """The operator has inspected the cell: clear STOP and latched faults, allow motion again."""
        self.stopped.clear()
        self.stop_reason = ""
        try:
            self.robot.reset_alarms()
        except SinrefError as e:
            log.warning("reset alarms failed: %s", e)
        self.robot.acknowledge_fault()

    def close(self) -> None:
        """Stop the camera and release the devices (a simulated cell's process stays for other sessions)."""
        _release(self.camera, self._raw_robot, self.gripper)


def _release(camera, robot, gripper) -> None:
    """Stop the camera and disconnect the robot and the gripper, skipping any not opened (None);
    never raises: on close, and after a failed open, where the original error matters more."""
    if camera is not None:
        try:
            camera.stop()
        except Exception as e:
            log.warning("camera stop failed: %s", e)
    for dev in (camera, robot, gripper):
        if dev is None:
            continue
        try:
            registry.disconnect(dev)
        except Exception as e:
            log.warning("disconnecting %s failed: %s", type(dev).__name__, e)


__all__ = ["ACCEL", "APPROACH_SPEED", "CellSession", "TRAVEL_SPEED"]
