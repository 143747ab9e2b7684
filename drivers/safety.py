"""Safety layer wrapping any :class:`~sinref_app.drivers.interfaces.Robot`.

App-side checks that mirror (never replace) the controller's safety system and the hardware
E-stop chain (``hardware-facts.md`` §7):

* every target is checked against a workspace box and keep-out boxes (base frame, metres),
  including points sampled along a linear path and optional tool points in the flange frame;
* speed and acceleration caps default to reduced-speed practice (250 mm/s TCP, ISO 10218 T1);
* a target outside the limits raises :class:`SafetyViolation` with the reason — it is never
  clamped;
* a confirmation callback runs before each motion; without one, motion needs ``assume_yes=True``
  (headless runs must opt in explicitly);
* ``dry_run=True`` checks and records motions without sending them;
* a move shorter than :data:`MIN_MOVE_M` (1 mm) and :data:`MIN_MOVE_RAD` (0.5 deg) at the flange is
  checked like any other, then neither confirmed nor sent (nothing for an operator to judge; a
  "move of 0 mm" dialog teaches them to click yes without reading); it is reported as skipped;
* watchdogs: a deadline per move (``move_timeout_s``) stops a move that does not finish; for
  ``wait=False`` moves a monitor thread polls the status and stops the robot on an alarm or when
  the caller stops calling :meth:`SafeRobot.kick` within ``heartbeat_s``;
* on any error during a move the robot is stopped (HOLD), the fault is reported through
  ``on_event`` and the log, and latched: further moves are refused until :meth:`reset_alarms`
  (or :meth:`acknowledge_fault`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from sinref_app.drivers.interfaces import Robot, RobotStatus
from sinref_app.errors import DeviceFaultError, DeviceTimeoutError, DriverError, SafetyViolation, WorkspaceViolation
from sinref_app.geometry.transforms import apply_T, check_T

log = logging.getLogger(__name__)

REDUCED_LINEAR_SPEED = 0.25  # m/s, ISO 10218 manual reduced speed
DEFAULT_LINEAR_ACCEL = 1.0  # m/s^2
DEFAULT_JOINT_SPEED = np.deg2rad(30.0)  # rad/s
DEFAULT_JOINT_ACCEL = np.deg2rad(90.0)  # rad/s^2
#: a move is "tiny" (not asked, not sent) when the flange moves less than both of these
MIN_MOVE_M = 0.001  # m, flange translation
MIN_MOVE_RAD = np.deg2rad(0.5)  # rad, flange rotation
#: without forward kinematics a joint move is tiny only when no joint turns more than this: at
#: 1.2 m of reach 0.045 deg moves the flange by under 1 mm
MIN_JOINT_MOVE_RAD = np.deg2rad(0.045)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the robot base frame (metres)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    name: str = ""

    def __post_init__(self) -> None:
        if not np.all(np.asarray(self.lo) < np.asarray(self.hi)):
            raise ValueError(f"box {self.name!r}: lo {self.lo} must be below hi {self.hi} on every axis")

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        p = np.atleast_2d(np.asarray(points, float))
        return np.all((p >= np.asarray(self.lo)) & (p <= np.asarray(self.hi)), axis=1)


@dataclass(frozen=True)
class SafetyLimits:
    """Limits enforced before and during motion. ``workspace=None`` refuses every cartesian move."""

    workspace: Box | None
    keep_out: tuple[Box, ...] = ()
    max_linear_speed: float = REDUCED_LINEAR_SPEED
    max_linear_accel: float = DEFAULT_LINEAR_ACCEL
    max_joint_speed: float = DEFAULT_JOINT_SPEED
    max_joint_accel: float = DEFAULT_JOINT_ACCEL
    joint_lower: tuple[float, ...] | None = None
    joint_upper: tuple[float, ...] | None = None
    #: points in the flange frame that must stay inside (e.g. the finger tips), metres
    tool_points: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)
    path_step_m: float = 0.005
    #: how far outside the workspace a *reported* position may be before the monitor stops
    monitor_margin_m: float = 0.01


def _rotation_rad(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> float:
    """Angle (rad) of the rotation taking ``R_a`` to ``R_b``."""
    c = (np.trace(np.asarray(R_a, float).T @ np.asarray(R_b, float)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


@dataclass(frozen=True)
class MotionRequest:
    """What the operator is asked to confirm.

    ``target``: T_flange2base (4x4, base frame, metres) for ``"linear"``, joints (rad) for
    ``"joints"``. ``T_target``: the target flange pose in the base frame for either kind (None for a
    joint move without forward kinematics); ``T_start``: a joint move's start pose by the same
    forward kinematics (the length compares model with model, not the model with the reported
    pose, which a stand-in arm model may not match). ``speed``: m/s (linear) or rad/s (joints).
    """

    kind: str  # "linear" or "joints"
    target: NDArray[np.float64]  # T_flange2base (4x4) or joints (rad)
    current: RobotStatus
    speed: float
    accel: float
    T_target: NDArray[np.float64] | None = None
    T_start: NDArray[np.float64] | None = None

    @property
    def T_goal(self) -> NDArray[np.float64] | None:
        """The target flange pose T_flange2base (base frame, m), when known."""
        if self.kind == "linear":
            return np.asarray(self.target, float)
        return None if self.T_target is None else np.asarray(self.T_target, float)

    def length(self) -> tuple[float | None, float | None]:
        """(flange translation in m, flange rotation in rad) of the move; None where unknown."""
        T1 = self.T_goal
        if T1 is None:
            return None, None
        T0 = np.asarray(self.T_start if self.T_start is not None else self.current.T_flange2base, float)
        return float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])), _rotation_rad(T0[:3, :3], T1[:3, :3])

    def max_joint_change_rad(self) -> float | None:
        """The largest joint change (rad) of a joint move (None for a linear move or unknown joints)."""
        if self.kind != "joints" or self.current.joints_rad is None:
            return None
        q0 = np.asarray(self.current.joints_rad, float).ravel()
        q1 = np.asarray(self.target, float).ravel()
        return float(np.max(np.abs(q1 - q0))) if q0.shape == q1.shape and q0.size else None

    def is_tiny(self) -> bool:
        """Shorter than :data:`MIN_MOVE_M` and :data:`MIN_MOVE_RAD` at the flange (a joint move also
        needs every joint to turn less than 0.5 deg; without forward kinematics less than
        :data:`MIN_JOINT_MOVE_RAD`)."""
        d, a = self.length()
        if self.kind == "joints":
            dq = self.max_joint_change_rad()
            if dq is None:
                return False
            if d is None:
                return dq < MIN_JOINT_MOVE_RAD
            if dq >= MIN_MOVE_RAD:
                return False
        return d is not None and a is not None and d < MIN_MOVE_M and a < MIN_MOVE_RAD

    def length_text(self) -> str:
        d, a = self.length()
        if d is None:
            dq = self.max_joint_change_rad()
            return "unknown at the flange" + (f" (largest joint change {np.rad2deg(dq):.1f} deg)" if dq else "")
        return f"{d * 1000:.1f} mm, turning {np.rad2deg(a):.1f} deg"

    def speed_text(self) -> str:
        if self.kind == "linear":
            return f"{self.speed * 1000:.0f} mm/s on a straight line"
        return f"{np.rad2deg(self.speed):.1f} deg/s per joint (a joint move: the path is not a straight line)"

    def describe(self) -> str:
        """One line: the kind, the length at the flange and the speed (logs, the command line)."""
        if self.kind == "linear":
            cur, tgt = self.current.T_flange2base[:3, 3], self.target[:3, 3]
            return (f"linear move of the flange from {np.round(cur, 4).tolist()} to {np.round(tgt, 4).tolist()} m"
                    f" ({np.linalg.norm(tgt - cur) * 1000:.1f} mm) at {self.speed * 1000:.0f} mm/s")
        return f"joint move of {self.length_text()} at {np.rad2deg(self.speed):.1f} deg/s per joint"

    def details(self, T_tcp2flange: ArrayLike | None = None, purpose: str = "") -> str:
        """Several lines for an operator's confirmation: what for, the target TCP (base frame, mm and
        roll/pitch/yaw in deg; the flange where no TCP is given), the length and the speed."""
        lines = [f"What for: {purpose}"] if purpose else []
        T1 = self.T_goal
        what = "TCP"
        if T1 is not None:
            if T_tcp2flange is not None:
                T1 = T1 @ np.asarray(T_tcp2flange, float)
            else:
                what = "flange"
            p = T1[:3, 3] * 1000.0
            rpy = Rotation.from_matrix(T1[:3, :3]).as_euler("xyz", degrees=True)
            lines.append(f"Target {what}: x {p[0]:.1f}, y {p[1]:.1f}, z {p[2]:.1f} mm; roll {rpy[0]:.1f}, "
                         f"pitch {rpy[1]:.1f}, yaw {rpy[2]:.1f} deg (robot base frame)")
        else:
            lines.append("Target TCP: not known (no arm model for this joint move)")
        lines.append(f"Length: {self.length_text()}")
        lines.append(f"Speed: {self.speed_text()}")
        if self.kind == "joints":
            lines.append("Joints (deg): " + ", ".join(f"{v:.1f}" for v in np.rad2deg(np.asarray(self.target).ravel())))
        return "\n".join(lines)


@dataclass
class _Monitor:
    thread: threading.Thread
    stop: threading.Event = field(default_factory=threading.Event)


class SafeRobot:
    """A :class:`Robot` that checks, confirms, supervises and stops; state reads pass through."""

    def __init__(
        self,
        robot: Robot,
        limits: SafetyLimits,
        *,
        confirm: Callable[[MotionRequest], bool] | None = None,
        assume_yes: bool = False,
        dry_run: bool = False,
        move_timeout_s: float = 60.0,
        heartbeat_s: float = 1.0,
        monitor_period_s: float = 0.05,
        on_event: Callable[[str], None] | None = None,
        forward_kinematics: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
    ) -> None:
        self.robot = robot
        self.limits = limits
        self.confirm = confirm
        self.assume_yes = assume_yes
        self.dry_run = dry_run
        self.move_timeout_s = move_timeout_s
        self.heartbeat_s = heartbeat_s
        self.monitor_period_s = monitor_period_s
        self.on_event = on_event
        self.forward_kinematics = forward_kinematics
        self.fault: str | None = None
        self.events: list[str] = []
        self.planned: list[MotionRequest] = []  # dry-run record
        self.skipped: list[MotionRequest] = []  # tiny moves neither confirmed nor sent
        self._monitor: _Monitor | None = None
        self._last_kick = time.monotonic()

    # ------------------------------------------------------------------ reporting
    def _report(self, msg: str, level: int = logging.WARNING) -> None:
        self.events.append(msg)
        log.log(level, "%s", msg)
        if self.on_event is not None:
            try:
                self.on_event(msg)
            except Exception:  # a UI callback must never prevent a stop
                log.exception("safety on_event callback failed")

    def _emergency_stop(self, reason: str) -> None:
        """Stop the robot, latch the fault and report; never raises."""
        self.fault = reason
        self._stop_robot(reason)

    def halt(self, reason: str) -> None:
        """The operator's STOP, safe from any thread, never raises: the fault is latched first (an
        earlier one is kept), so the next move of a running flow is refused, then the robot stops."""
        if self.fault is None:
            self.fault = f"operator stop: {reason}"
        self._stop_robot(reason)

    def _stop_robot(self, reason: str) -> None:
        try:
            self.robot.stop()
            self._report(f"robot stopped: {reason}")
        except Exception as e:  # the stop itself can fail when the link is down
            self._report(f"robot stop FAILED ({e}) after: {reason} — use the hardware E-stop")

    # ------------------------------------------------------------------ state (pass-through)
    def status(self) -> RobotStatus:
        return self.robot.status()

    def T_flange2base(self) -> NDArray[np.float64]:
        return self.robot.T_flange2base()

    def joints(self) -> NDArray[np.float64]:
        return self.robot.joints()

    # ------------------------------------------------------------------ checks
    def _points_inside(self, points: NDArray[np.float64], what: str) -> None:
        ws = self.limits.workspace
        if ws is None:
            raise SafetyViolation("no workspace box is configured; cartesian moves are refused until one is set")
        outside = ~ws.contains(points)
        if outside.any():
            p = points[np.argmax(outside)]
            raise WorkspaceViolation(
                f"{what} leaves the workspace at {np.round(p, 4).tolist()} m (allowed {list(ws.lo)} .. {list(ws.hi)})"
            )
        for zone in self.limits.keep_out:
            inside = zone.contains(points)
            if inside.any():
                p = points[np.argmax(inside)]
                raise WorkspaceViolation(f"{what} enters keep-out zone {zone.name or list(zone.lo)} at "
                                      f"{np.round(p, 4).tolist()} m")

    def _tool_points(self, T: NDArray[np.float64]) -> NDArray[np.float64]:
        return apply_T(T, np.asarray(self.limits.tool_points, float))

    def check_pose(self, T_flange2base: ArrayLike, what: str = "target") -> None:
        """Raise :class:`SafetyViolation` unless the tool points at this flange pose lie inside the
        workspace and outside every keep-out zone (the static part of :meth:`check_linear`)."""
        self._points_inside(self._tool_points(np.asarray(T_flange2base, float)), what)

    def check_linear(self, T_target: ArrayLike, speed: float, accel: float, current: RobotStatus) -> NDArray[np.float64]:
        """Raise :class:`SafetyViolation` unless the linear move is allowed; returns the checked target."""
        try:
            T = check_T(T_target, atol=1e-4)
        except ValueError as e:
            raise SafetyViolation(f"target is not a rigid transform: {e}") from e
        self._check_rate(speed, self.limits.max_linear_speed, "linear speed", "m/s")
        self._check_rate(accel, self.limits.max_linear_accel, "linear acceleration", "m/s^2")
        self._points_inside(self._tool_points(T), "target")
        T0 = np.asarray(current.T_flange2base, float)
        dist = float(np.linalg.norm(T[:3, 3] - T0[:3, 3]))
        n = max(2, int(np.ceil(dist / self.limits.path_step_m)) + 1)
        s = np.linspace(0.0, 1.0, n)
        rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T[:3, :3]])))(s).as_matrix()
        tp = np.asarray(self.limits.tool_points, float)
        pos = T0[:3, 3][None] + s[:, None] * (T[:3, 3] - T0[:3, 3])[None]
        pts = (np.einsum("nij,kj->nki", rots, tp) + pos[:, None, :]).reshape(-1, 3)
        self._points_inside(pts, "the straight path to the target")
        return T

    def check_joints(self, q_target: ArrayLike, speed: float, accel: float) -> NDArray[np.float64]:
        q = np.asarray(q_target, float).ravel()
        if not np.all(np.isfinite(q)):
            raise SafetyViolation("joint target contains NaN/inf")
        self._check_rate(speed, self.limits.max_joint_speed, "joint speed", "rad/s")
        self._check_rate(accel, self.limits.max_joint_accel, "joint acceleration", "rad/s^2")
        lo, hi = self.limits.joint_lower, self.limits.joint_upper
        if lo is None or hi is None:
            raise SafetyViolation("joint moves need joint limits (joint_lower/joint_upper) in the safety limits")
        lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
        if lo_a.shape != q.shape or hi_a.shape != q.shape:
            raise SafetyViolation(f"joint target has {q.size} values but the limits have {lo_a.size}")
        bad = np.flatnonzero((q < lo_a) | (q > hi_a))
        if bad.size:
            j = int(bad[0])
            raise SafetyViolation(f"joint {j + 1} target {np.rad2deg(q[j]):.2f} deg is outside "
                                  f"[{np.rad2deg(lo_a[j]):.2f}, {np.rad2deg(hi_a[j]):.2f}] deg")
        if self.forward_kinematics is not None:
            self._points_inside(self._tool_points(self.forward_kinematics(q)), "joint target (forward kinematics)")
        return q

    @staticmethod
    def _check_rate(value: float, cap: float, what: str, unit: str) -> None:
        if not np.isfinite(value) or value <= 0:
            raise SafetyViolation(f"{what} must be positive, got {value}")
        if value > cap + 1e-12:
            raise SafetyViolation(f"{what} {value:g} {unit} exceeds the cap of {cap:g} {unit}")

    def _preconditions(self) -> RobotStatus:
        if self.fault is not None:
            raise SafetyViolation(f"a previous fault is latched ({self.fault}); inspect the cell, then press "
                                  "Acknowledge (in the window) or reset alarms")
        st = self.robot.status()
        if st.moving:  # the running move (and its monitor) stay as they are
            raise SafetyViolation("the robot is still moving; wait for it (wait_idle) or stop it first")
        self._stop_monitor()
        if st.alarms:
            raise SafetyViolation(f"robot reports alarms {list(st.alarms)}; clear them before moving")
        return st

    def _confirmed(self, req: MotionRequest) -> None:
        if self.confirm is None:
            if not self.assume_yes:
                raise SafetyViolation("no operator confirmation available; headless runs must pass assume_yes=True"
                                      " (CLI: --confirm)")
            # recorded like every event, logged at INFO: one warning per motion flooded stderr
            self._report(f"auto-confirmed (assume_yes): {req.describe()}", logging.INFO)
            return
        if not self.confirm(req):
            raise SafetyViolation(f"operator declined: {req.describe()}")

    # ------------------------------------------------------------------ motion
    def move_linear(self, T_flange2base: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        st = self._preconditions()
        T = self.check_linear(T_flange2base, speed, accel, st)
        req = MotionRequest("linear", T, st, speed, accel)
        self._execute(req, lambda t: self.robot.move_linear(T, speed, accel, wait=wait, timeout_s=t), wait, timeout_s)

    def move_joints(self, joints_rad: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        st = self._preconditions()
        q = self.check_joints(joints_rad, speed, accel)
        T_fk = T_fk0 = None
        if self.forward_kinematics is not None:
            try:
                T_fk = np.asarray(self.forward_kinematics(q), float)
                q0 = np.asarray(st.joints_rad, float).ravel()
                if q0.shape == q.shape:
                    T_fk0 = np.asarray(self.forward_kinematics(q0), float)
            except Exception:  # the poses are only for the operator's dialog and the tiny-move rule
                log.debug("forward kinematics failed for the confirmation", exc_info=True)
                T_fk = T_fk0 = None
        # without the start pose by the same model the length is unknown: not "tiny", asked as before
        req = MotionRequest("joints", q, st, speed, accel, T_fk if T_fk0 is not None else None, T_fk0)
        self._execute(req, lambda t: self.robot.move_joints(q, speed, accel, wait=wait, timeout_s=t), wait, timeout_s)

    def _execute(self, req: MotionRequest, send: Callable[[float], None], wait: bool, timeout_s: float) -> None:
        if req.is_tiny():  # checked already; too short to be worth a question or a command
            self.skipped.append(req)
            self._report(f"not sent, shorter than 1 mm / 0.5 deg: {req.describe()}", logging.INFO)
            return
        if self.dry_run:
            self.planned.append(req)
            self._report(f"dry run, not sent: {req.describe()}")
            return
        self._confirmed(req)
        timeout = min(timeout_s, self.move_timeout_s)
        done = threading.Event()
        timer_fired = threading.Event()

        def deadline() -> None:  # a backend that hangs in its blocking call gets stopped anyway
            if not done.wait(timeout + 1.0):
                timer_fired.set()
                self._emergency_stop(f"move did not return within {timeout + 1.0:.1f} s (deadline watchdog)")

        threading.Thread(target=deadline, name="safety-deadline", daemon=True).start()
        try:
            send(timeout)
        except SafetyViolation:
            done.set()
            raise
        except DriverError as e:
            done.set()
            self._emergency_stop(f"{type(e).__name__} during {req.kind} move: {e}")
            raise
        except BaseException as e:
            done.set()
            self._emergency_stop(f"unexpected {type(e).__name__} during {req.kind} move: {e}")
            raise
        done.set()
        if timer_fired.is_set():
            raise DeviceTimeoutError(f"move exceeded the deadline of {timeout:.1f} s and was stopped")
        if wait:
            self._after_move(req)
        else:
            self._start_monitor(req)

    def _after_move(self, req: MotionRequest) -> None:
        try:
            st = self.robot.status()
        except DriverError as e:
            self._emergency_stop(f"status unreadable after the move: {e}")
            raise
        if st.alarms:
            self._emergency_stop(f"alarm after the move: {list(st.alarms)}")
            raise DeviceFaultError(f"robot reports alarms after the move: {list(st.alarms)}")
        self._check_reported(st)

    def _check_reported(self, st: RobotStatus) -> None:
        ws = self.limits.workspace
        if ws is None:
            return
        m = self.limits.monitor_margin_m
        grown = Box(tuple(np.asarray(ws.lo) - m), tuple(np.asarray(ws.hi) + m))  # type: ignore[arg-type]
        p = np.asarray(st.T_flange2base, float)[:3, 3]
        if not grown.contains(p)[0]:
            reason = f"reported flange position {np.round(p, 4).tolist()} m is outside the workspace"
            self._emergency_stop(reason)
            raise SafetyViolation(reason)

    # ------------------------------------------------------------------ monitor for wait=False moves
    def kick(self) -> None:
        """Heartbeat from the caller's loop during a non-blocking move."""
        self._last_kick = time.monotonic()

    def _start_monitor(self, req: MotionRequest) -> None:
        self._last_kick = time.monotonic()
        deadline = time.monotonic() + self.move_timeout_s
        mon = _Monitor(threading.Thread(target=lambda: None))

        def run() -> None:
            while not mon.stop.wait(self.monitor_period_s):
                try:
                    st = self.robot.status()
                except DriverError as e:
                    self._emergency_stop(f"status unreadable during a non-blocking move: {e}")
                    return
                if st.alarms:
                    self._emergency_stop(f"alarm during a non-blocking move: {list(st.alarms)}")
                    return
                try:
                    self._check_reported(st)
                except SafetyViolation:
                    return
                if time.monotonic() - self._last_kick > self.heartbeat_s:
                    self._emergency_stop(f"no heartbeat (kick) for {self.heartbeat_s:.2f} s during a non-blocking move")
                    return
                if time.monotonic() > deadline:
                    self._emergency_stop(f"non-blocking move exceeded {self.move_timeout_s:.1f} s")
                    return
                if not st.moving:
                    return

        mon.thread = threading.Thread(target=run, name="safety-monitor", daemon=True)
        self._monitor = mon
        mon.thread.start()

    def _stop_monitor(self) -> None:
        mon, self._monitor = self._monitor, None
        if mon is not None:
            mon.stop.set()
            mon.thread.join(2.0)

    def wait_idle(self, timeout_s: float = 60.0) -> None:
        """Block until a non-blocking move's monitor ends; raise if it latched a fault."""
        mon = self._monitor
        if mon is not None:
            mon.thread.join(timeout_s)
        if self.fault is not None:
            raise SafetyViolation(f"the move was stopped: {self.fault}")

    # ------------------------------------------------------------------ stop / power
    def stop(self) -> None:
        self.robot.stop()
        self._report("stop requested")

    def set_servo(self, on: bool) -> None:
        if on and self.fault is not None:
            raise SafetyViolation(f"fault latched ({self.fault}); reset alarms before servo on")
        self.robot.set_servo(on)

    def acknowledge_fault(self) -> None:
        """The operator has inspected the cell; allow motion again (the robot itself is not reset)."""
        if self.fault is not None:
            self._report(f"fault acknowledged: {self.fault}")
        self.fault = None

    def reset_alarms(self) -> None:
        self.robot.reset_alarms()
        self.acknowledge_fault()


__all__: Sequence[str] = ["Box", "SafetyLimits", "MotionRequest", "SafeRobot", "REDUCED_LINEAR_SPEED", "MIN_MOVE_M",
                          "MIN_MOVE_RAD"]
