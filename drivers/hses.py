"""Yaskawa MOTOMAN robot over the High-Speed Ethernet Server (UDP 10040), implemented from the spec.

``HsesRobot`` implements :class:`sinref_app.drivers.interfaces.Robot`. One request gets one
reply; requests carry an incrementing id and replies with another id are discarded (late
replies to a timed-out request). Reads are retried; UDP needs no reconnect, so a robot that
comes back answers the next request. The client is thread-safe (one lock around each exchange),
so a watchdog thread may read the status while another thread waits for a move.

Frames: ``T_flange2base`` is read from 0x75 instance 101 (base frame, tool 0 is assumed to be the
flange). Units on the wire are converted in :mod:`sinref_app.drivers.hses_protocol`.
Joint angles: HSES reports encoder pulses; converting them to radians needs the controller's
pulses-per-degree per axis (``pulses_per_rad``); without it ``joints_rad`` is NaN and joint moves
are refused. ``axes``: the robot group's axis count (6 for the MH12; 7 for a SIA-series arm and
the simulated cell's stand-in arm; the position and pulse-move payloads hold 8 axis slots).
A move the controller refuses as out of range (added status 0x5200) raises
:class:`~sinref_app.errors.UnreachableError`.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.drivers import hses_protocol as hp
from sinref_app.drivers.interfaces import RobotMode, RobotStatus
from sinref_app.errors import (
    CollisionError,
    DeviceConnectionError,
    DeviceFaultError,
    DeviceTimeoutError,
    DriverError,
    ProtocolError,
    UnreachableError,
)

DEFAULT_PORT = 10040
#: alarm codes that mean the arm was stopped by contact: the YRC1000 / DX200 collision-detection
#: ("shock sensor") alarm; a cell whose controller numbers it otherwise passes ``collision_alarms=``
COLLISION_ALARM_CODES: tuple[int, ...] = (4315,)


class HsesCommandError(DeviceFaultError):
    """The controller refused a command (non-zero status); ``added_status`` holds the code."""

    def __init__(self, message: str, status: int, added_status: int) -> None:
        super().__init__(message)
        self.status = status
        self.added_status = added_status


class HsesRobot:
    """A MOTOMAN controller (FS100 / DX200 / YRC1000) spoken to over HSES.

    Parameters
    ----------
    host, port:
        controller address; UDP 10040 is the robot-control port.
    timeout_s:
        seconds to wait for each reply; ``retries`` extra attempts follow a timeout.
    pulses_per_rad:
        per-axis encoder pulses per radian (from the controller's parameters), or ``None``.
    joint_max_speed_rad_s:
        the joint speed that 100 % link speed corresponds to; the default is the fastest MH12 axis
        (T, 610 deg/s) so that a requested rad/s is never exceeded by any axis.
    position_tol_m, angle_tol_rad:
        arrival tolerances when waiting for a move; ``joint_tol_rad`` for joint moves (default two
        encoder pulses).
    axes:
        the robot group's axis count (6; 7 for a SIA-series arm).
    """

    def __init__(
        self,
        host: str,
        port: int = DEFAULT_PORT,
        *,
        timeout_s: float = 0.5,
        retries: int = 2,
        pulses_per_rad: Sequence[float] | None = None,
        joint_max_speed_rad_s: float = np.deg2rad(610.0),
        position_tol_m: float = 1e-3,
        angle_tol_rad: float = np.deg2rad(0.2),
        poll_s: float = 0.02,
        axes: int = 6,
        joint_tol_rad: float | None = None,
        _stop_channel: bool = False,
    ) -> None:
        if not 1 <= int(axes) <= 8:
            raise ValueError(f"an HSES robot group has 1-8 axes, not {axes}")
        self.axes = int(axes)
        #: arrival tolerance of joint moves (rad); None: two encoder pulses
        self.joint_tol_rad = joint_tol_rad
        self.host, self.port = host, int(port)
        self.timeout_s, self.retries = float(timeout_s), int(retries)
        self.pulses_per_rad = None if pulses_per_rad is None else np.asarray(pulses_per_rad, float)
        self.joint_max_speed_rad_s = float(joint_max_speed_rad_s)
        self.position_tol_m, self.angle_tol_rad, self.poll_s = position_tol_m, angle_tol_rad, poll_s
        self._lock = threading.RLock()
        self._rid = 0
        self._sock: socket.socket | None = None
        self._stop_lock = threading.Lock()
        self._stop_client: HsesRobot | None = None
        if self.pulses_per_rad is not None and len(self.pulses_per_rad) != self.axes:
            raise ValueError(f"pulses_per_rad has {len(self.pulses_per_rad)} values for {self.axes} axes")
        self._open_socket()

    # ------------------------------------------------------------------ transport
    def _open_socket(self) -> None:
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((self.host, self.port))  # connected UDP: ICMP "port unreachable" surfaces as an error
        except OSError as e:
            raise DeviceConnectionError(
                f"cannot open UDP to HSES at {self.host}:{self.port}: {e}; check the address and network cable"
            ) from e
        self._sock = sock

    def disconnect(self) -> None:
        if self._stop_client is not None:
            self._stop_client.disconnect()
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> "HsesRobot":
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def _exchange(self, command: int, instance: int, attribute: int, service: int, payload: bytes = b"",
                  *, retries: int | None = None) -> hp.Reply:
        """Send one request and return its reply; raise typed errors for transport problems."""
        with self._lock:
            if self._sock is None:
                self._open_socket()
            assert self._sock is not None
            self._rid = (self._rid + 1) & 0xFF
            rid = self._rid
            packet = hp.encode_request(hp.Request(rid, command, instance, attribute, service, payload))
            attempts = 1 + (self.retries if retries is None else retries)
            for _ in range(attempts):
                try:
                    self._sock.send(packet)
                except OSError as e:
                    raise DeviceConnectionError(f"cannot send to HSES at {self.host}:{self.port}: {e}") from e
                deadline = time.monotonic() + self.timeout_s
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._sock.settimeout(left)
                    try:
                        data = self._sock.recv(2048)
                    except socket.timeout:
                        break
                    except ConnectionRefusedError as e:
                        raise DeviceConnectionError(
                            f"nothing listens on HSES {self.host}:{self.port} (port unreachable); is the controller"
                            " on and the High-Speed Ethernet Server function enabled?"
                        ) from e
                    except OSError as e:
                        raise DeviceConnectionError(f"HSES receive failed from {self.host}:{self.port}: {e}") from e
                    reply = hp.decode_reply(data)  # ProtocolError on malformed / truncated packets
                    if reply.request_id != rid:
                        continue  # a late reply to an earlier, timed-out request
                    if reply.service != service:
                        raise ProtocolError(
                            f"HSES reply service 0x{reply.service:02X} does not match request 0x{service:02X}"
                        )
                    return reply
            raise DeviceTimeoutError(
                f"HSES at {self.host}:{self.port} did not answer command 0x{command:02X} within"
                f" {self.timeout_s:.2f} s ({attempts} attempts); check the network and that the controller is on"
            )

    def _call(self, command: int, instance: int, attribute: int, service: int, payload: bytes = b"",
              **kw: int) -> bytes:
        reply = self._exchange(command, instance, attribute, service, payload, **kw)
        if not reply.ok:
            if reply.added_status == hp.ADDED_OUT_OF_RANGE:
                raise UnreachableError(f"controller refused command 0x{command:02X}/{instance}: "
                                       f"{hp.describe_status(reply.status, reply.added_status)}")
            raise HsesCommandError(
                f"controller refused command 0x{command:02X}/{instance}: "
                f"{hp.describe_status(reply.status, reply.added_status)}",
                reply.status,
                reply.added_status,
            )
        return reply.payload

    # ------------------------------------------------------------------ raw reads
    def read_status_words(self) -> tuple[int, int]:
        d1, d2 = hp.ints(self._call(hp.CMD_STATUS, 1, 0, hp.SVC_GET_ALL), 2, "status")
        return d1, d2

    def read_alarms(self, n: int = 4) -> list[dict]:
        """Active alarms (0x70 instances 1..n, newest first); entries with code 0 are skipped."""
        out = []
        for inst in range(1, n + 1):
            payload = self._call(hp.CMD_ALARM_DATA, inst, 0, hp.SVC_GET_ALL)
            if len(payload) < hp.ALARM_STRUCT.size:
                raise ProtocolError(f"HSES alarm reply has {len(payload)} bytes, expected {hp.ALARM_STRUCT.size}")
            code, sub, typ, t, name = hp.ALARM_STRUCT.unpack_from(payload)
            if code == 0:
                break
            out.append({
                "code": code, "sub_code": sub, "type": typ,
                "time": t.rstrip(b"\0").decode("ascii", "replace"),
                "name": name.rstrip(b"\0").decode("utf-8", "replace"),
            })
        return out

    def read_position_raw(self, instance: int) -> tuple[int, ...]:
        return hp.ints(self._call(hp.CMD_POSITION, instance, 0, hp.SVC_GET_ALL), hp.POSITION_WORDS, "position")

    def read_pulses(self) -> NDArray[np.int64]:
        """Robot-axis encoder pulses (axes 1..``axes``)."""
        w = self.read_position_raw(hp.POS_R1_PULSE)
        return np.asarray(w[5:5 + self.axes], dtype=np.int64)

    # ------------------------------------------------------------------ RobotState
    def T_flange2base(self) -> NDArray[np.float64]:
        w = self.read_position_raw(hp.POS_R1_CARTESIAN)
        if w[0] != 16:
            raise ProtocolError(f"HSES cartesian position has data type {w[0]}, expected 16 (base frame)")
        return hp.cartesian_to_T(w[5:8], w[8:11])

    def joints(self) -> NDArray[np.float64]:
        pulses = self.read_pulses()
        if self.pulses_per_rad is None:
            return np.full(self.axes, np.nan)
        return pulses / self.pulses_per_rad

    def status(self) -> RobotStatus:
        d1, d2 = self.read_status_words()
        alarms: tuple[str, ...] = ()
        if d2 & (hp.D2_ALARM | hp.D2_ERROR):
            al = self.read_alarms()
            alarms = tuple(f"{a['code']}: {a['name']}" for a in al) or ("alarm/error bit set (no alarm text)",)
        pulses = self.read_pulses()
        joints = np.full(self.axes, np.nan) if self.pulses_per_rad is None else pulses / self.pulses_per_rad
        if d1 & hp.D1_TEACH:
            mode = RobotMode.TEACH
        elif d1 & hp.D1_PLAY:
            mode = RobotMode.REMOTE if d1 & hp.D1_REMOTE else RobotMode.PLAY
        else:
            mode = RobotMode.UNKNOWN
        return RobotStatus(
            T_flange2base=self.T_flange2base(),
            joints_rad=joints,
            mode=mode,
            servo_on=bool(d2 & hp.D2_SERVO),
            moving=bool(d1 & hp.D1_RUNNING),
            alarms=alarms,
            extra={
                "pulses": pulses.tolist(),
                "play": bool(d1 & hp.D1_PLAY),
                "command_remote": bool(d1 & hp.D1_REMOTE),
                "hold": bool(d2 & (hp.D2_HOLD_PENDANT | hp.D2_HOLD_EXTERNAL | hp.D2_HOLD_COMMAND)),
                "status_words": [d1, d2],
            },
        )

    # ------------------------------------------------------------------ RobotMotion
    def set_servo(self, on: bool) -> None:
        self._call(hp.CMD_HOLD_SERVO, hp.INST_SERVO, 1, hp.SVC_SET_SINGLE, hp.pack_ints(hp.ON if on else hp.OFF))

    def hold(self, on: bool = True) -> None:
        self._call(hp.CMD_HOLD_SERVO, hp.INST_HOLD, 1, hp.SVC_SET_SINGLE, hp.pack_ints(hp.ON if on else hp.OFF))

    def stop(self) -> None:
        """HOLD the robot (0x83 instance 1 ON) at once; clear it with :meth:`reset_alarms`.

        Uses its own UDP socket and lock, so it is never queued behind a blocked request of
        another thread (e.g. a move waiting for a reply from a controller that went silent).
        """
        with self._stop_lock:
            if self._stop_client is None:
                self._stop_client = HsesRobot(self.host, self.port, timeout_s=self.timeout_s, retries=self.retries,
                                              axes=self.axes, _stop_channel=True)
            self._stop_client.hold(True)

    def reset_alarms(self) -> None:
        """Alarm reset, error cancel and HOLD off (the operator's acknowledgement after a stop)."""
        self._call(hp.CMD_RESET, hp.INST_ALARM_RESET, 1, hp.SVC_SET_SINGLE, hp.pack_ints(1))
        self._call(hp.CMD_RESET, hp.INST_ERROR_CANCEL, 1, hp.SVC_SET_SINGLE, hp.pack_ints(1))
        self.hold(False)

    def _preflight(self) -> None:
        d1, d2 = self.read_status_words()
        if d2 & (hp.D2_ALARM | hp.D2_ERROR):
            raise DeviceFaultError(f"robot has an active alarm ({self._alarm_text()}); clear it and reset alarms first")
        if d2 & hp.D2_HOLD_COMMAND:
            raise DeviceFaultError("robot is held (command HOLD); acknowledge with reset_alarms() before moving")

    def _alarm_text(self) -> str:
        return self._alarms_read()[1]

    def _alarms_read(self) -> tuple[list[dict], str]:
        """(active alarms, their text for a message); no alarms and a note when unreadable."""
        try:
            al = self.read_alarms()
        except DriverError:
            return [], "alarm text unreadable"
        return al, "; ".join(f"{a['code']} {a['name']}" for a in al) or "no alarm text"

    def move_linear(self, T_flange2base: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        """Linear move to ``T_flange2base`` (base frame, tool 0) at ``speed`` m/s.

        HSES has no acceleration field; ``accel`` is accepted for the interface and ignored
        (the controller's own acceleration settings apply).
        """
        T = np.asarray(T_flange2base, float)
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self._preflight()
        xyz, rxyz = hp.T_to_cartesian(T)
        payload = hp.pack_ints(
            1, 0, hp.SPEED_V, hp.linear_speed_to_wire(speed), hp.COORD_BASE, *xyz, *rxyz,
            0, 0, 0, 0, 0, 0, *([0] * 9),
        )
        # retries=0: a duplicated move is harmless for absolute targets, but never resend blindly
        self._call(hp.CMD_MOVE_CARTESIAN, hp.MOVE_LINEAR_ABS, 1, hp.SVC_SET_ALL, payload, retries=0)
        if wait:
            self._wait_arrival(lambda: self._cart_error(T), timeout_s)

    def move_joints(self, joints_rad: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        """Joint (link) move to ``joints_rad`` at ``speed`` rad/s (converted to % of max link speed)."""
        if self.pulses_per_rad is None:
            raise DriverError("joint moves need pulses_per_rad (the controller's pulse parameters); set"
                              " ?pulses_per_rad=a,b,c,d,e,f in the hses:// URL")
        q = np.asarray(joints_rad, float).reshape(self.axes)
        pct = hp.joint_speed_to_wire(min(1.0, speed / self.joint_max_speed_rad_s))
        if pct <= 0:
            raise ValueError(f"joint speed {speed} rad/s rounds to 0 % of the maximum")
        self._preflight()
        pulses = np.round(q * self.pulses_per_rad).astype(int)
        slots = [*pulses, *([0] * (8 - self.axes))]
        # 22 words: group, station, speed class, speed, 8 axis pulses, tool no, 3 base + 6 station axes
        payload = hp.pack_ints(1, 0, hp.SPEED_LINK_PCT, pct, *slots, 0, *([0] * 9))
        self._call(hp.CMD_MOVE_PULSE, 1, 1, hp.SVC_SET_ALL, payload, retries=0)
        if wait:
            tol = self.joint_tol_rad if self.joint_tol_rad is not None else np.max(np.abs(2.0 / self.pulses_per_rad))
            self._wait_arrival(lambda: (float(np.max(np.abs(self.read_pulses() / self.pulses_per_rad - q))) - tol, 0.0),
                               timeout_s)

    def _cart_error(self, T_target: NDArray[np.float64]) -> tuple[float, float]:
        T = self.T_flange2base()
        dp = float(np.linalg.norm(T[:3, 3] - T_target[:3, 3])) - self.position_tol_m
        dR = T[:3, :3].T @ T_target[:3, :3]
        ang = float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) - self.angle_tol_rad
        return dp, ang

    def _wait_arrival(self, error_fn, timeout_s: float, settle_s: float = 0.5) -> None:
        """Poll until stopped at the target; raise on alarm, hold, early stop or timeout."""
        t0 = time.monotonic()
        stopped_since: float | None = None
        while True:
            d1, d2 = self.read_status_words()
            if d2 & (hp.D2_ALARM | hp.D2_ERROR):
                alarms, text = self._alarms_read()
                kind = CollisionError if any(a["code"] in COLLISION_ALARM_CODES for a in alarms) else DeviceFaultError
                raise kind(f"robot alarm during the move: {text}; the controller has stopped"
                           " it — inspect the cell, then reset alarms")
            if d2 & (hp.D2_HOLD_COMMAND | hp.D2_HOLD_PENDANT | hp.D2_HOLD_EXTERNAL):
                raise DeviceFaultError("robot was held during the move (HOLD from command, pendant or external input)")
            if not d2 & hp.D2_SERVO:
                raise DeviceFaultError("servo power went off during the move")
            if not d1 & hp.D1_RUNNING:
                dp, da = error_fn()
                if dp <= 0 and da <= 0:
                    return
                # the running bit can lag the command by a cycle; only a lasting stop off target is an error
                stopped_since = stopped_since or time.monotonic()
                if time.monotonic() - stopped_since > settle_s:
                    # stopped short with no alarm of its own: something blocked it
                    raise CollisionError(f"robot stopped {dp + self.position_tol_m:.4f} m / "
                                           f"{np.rad2deg(da + self.angle_tol_rad):.2f} deg away from the target")
            else:
                stopped_since = None
            if time.monotonic() - t0 > timeout_s:
                try:  # never leave a robot moving after giving up on it
                    self.stop()
                    held = "the robot was held"
                except DriverError as e:
                    held = f"HOLD failed too ({e})"
                raise DeviceTimeoutError(f"move did not finish within {timeout_s:.1f} s; {held}")
            time.sleep(self.poll_s)
