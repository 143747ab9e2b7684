"""A Yaskawa HSES controller emulator on UDP (127.0.0.1, port 0 by default).

It answers in the real packet format (:mod:`sinref_app.drivers.hses_protocol`), enforces the
real motion preconditions (servo ON, PLAY mode, command remote; no alarm, no command hold),
simulates motion over time and can raise an alarm in the middle of a move. Fault injection for
tests: ``silent`` (receives and logs, never answers), ``silent_for`` (the same for some commands) and ``corrupt`` ("truncated", "bad_magic",
"bad_length") for malformed replies, "stale_first" for a late reply to an earlier request.

Kinematic model (emulator only): six float "pulses"; the cartesian pose on the wire equals
``home_cartesian + pulses`` element-wise (1 pulse = 1 µm for X/Y/Z, 0.0001° for Rx/Ry/Rz), so
pulse and cartesian moves stay consistent. Joint "radians" are ``pulses / pulses_per_rad``.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from sinref_app.drivers import hses_protocol as hp

DEFAULT_PULSES_PER_RAD = (1e5, 1e5, 1e5, 1e5, 1e5, 1e5)


@dataclass
class _Motion:
    start: np.ndarray
    target: np.ndarray
    t0: float
    duration: float
    alarm_at: float | None = None  # absolute time at which the injected alarm fires


@dataclass
class EmulatedAlarm:
    code: int
    name: str
    sub_code: int = 0
    type: int = 0


@dataclass
class HsesEmulator:
    host: str = "127.0.0.1"
    port: int = 0
    home_cartesian: tuple[int, ...] = (500_000, 0, 400_000, 1_700_000, 0, 0)  # µm, 0.0001 deg
    pulses_per_rad: tuple[float, ...] = DEFAULT_PULSES_PER_RAD
    joint_max_speed_rad_s: float = float(np.deg2rad(610.0))
    rot_speed_deg_s: float = 180.0
    play: bool = True
    remote: bool = True
    servo: bool = False
    silent: bool = False
    corrupt: str | None = None
    #: commands that are received and logged but never processed nor answered
    silent_for: set[int] = field(default_factory=set)
    log: list[tuple[int, int, bytes]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._pulses = np.zeros(6)
        self._motion: _Motion | None = None
        self._hold = False
        self._alarms: list[EmulatedAlarm] = []
        self._pending_alarm: tuple[float, EmulatedAlarm] | None = None
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        #: set whenever a move starts (tests wait on it instead of sleeping)
        self.move_started = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 5.0) -> "HsesEmulator":
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((self.host, self.port))
        self.port = self._sock.getsockname()[1]
        self._sock.settimeout(0.05)
        self._thread = threading.Thread(target=self._serve, name="hses-emulator", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError("HSES emulator did not start")
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> "HsesEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def url(self) -> str:
        ppr = ",".join(f"{v:g}" for v in self.pulses_per_rad)
        return f"hses://{self.host}:{self.port}?pulses_per_rad={ppr}"

    # ------------------------------------------------------------------ test controls
    def alarm_during_next_move(self, after_fraction: float = 0.3, code: int = 4107,
                               name: str = "OUT OF RANGE (EMULATED)") -> None:
        """Arm an alarm that fires ``after_fraction`` of the way through the next move."""
        with self._lock:
            self._pending_alarm = (after_fraction, EmulatedAlarm(code, name))

    def raise_alarm(self, code: int = 1000, name: str = "EMULATED ALARM") -> None:
        with self._lock:
            self._fire_alarm(EmulatedAlarm(code, name), time.monotonic())

    def commands(self, command: int | None = None) -> list[tuple[int, int, bytes]]:
        with self._lock:
            return [c for c in self.log if command is None or c[0] == command]

    @property
    def moving(self) -> bool:
        with self._lock:
            self._advance(time.monotonic())
            return self._motion is not None

    @property
    def cartesian(self) -> np.ndarray:
        with self._lock:
            self._advance(time.monotonic())
            return np.asarray(self.home_cartesian, float) + self._pulses

    @property
    def hold_on(self) -> bool:
        return self._hold

    # ------------------------------------------------------------------ simulation
    def _fire_alarm(self, alarm: EmulatedAlarm, now: float) -> None:
        self._freeze(now)
        self._alarms.insert(0, alarm)
        self.servo = False  # a major alarm drops servo power on a real controller

    def _freeze(self, now: float) -> None:
        if self._motion is not None:
            self._pulses = self._interp(self._motion, now)
            self._motion = None

    @staticmethod
    def _interp(m: _Motion, now: float) -> np.ndarray:
        s = 1.0 if m.duration <= 0 else min(1.0, max(0.0, (now - m.t0) / m.duration))
        return m.start + s * (m.target - m.start)

    def _advance(self, now: float) -> None:
        m = self._motion
        if m is None:
            return
        if m.alarm_at is not None and now >= m.alarm_at:
            self._motion = None
            self._pulses = self._interp(m, m.alarm_at)
            self._alarms.insert(0, self._armed_alarm)
            self.servo = False
            return
        if now >= m.t0 + m.duration:
            self._pulses = m.target.copy()
            self._motion = None

    def _begin(self, target_pulses: np.ndarray, duration: float, now: float) -> None:
        self._freeze(now)
        m = _Motion(self._pulses.copy(), target_pulses, now, max(duration, 0.02))
        if self._pending_alarm is not None:
            frac, alarm = self._pending_alarm
            self._pending_alarm = None
            self._armed_alarm = alarm
            m.alarm_at = now + frac * m.duration
        self._motion = m
        self.move_started.set()

    # ------------------------------------------------------------------ serving
    def _serve(self) -> None:
        self._ready.set()
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(2048)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                req = hp.decode_request(data)
            except Exception:
                continue  # a real controller ignores garbage
            with self._lock:
                self.log.append((req.command, req.instance, req.payload))
                if self.silent or req.command in self.silent_for:
                    continue
                rep = self._handle(req, time.monotonic())
            out = hp.encode_reply(rep)
            if self.corrupt == "stale_first":  # a late duplicate of the previous reply arrives first
                # (an error reply without payload, so a client that accepted it would fail loudly)
                stale = hp.Reply((rep.request_id - 1) & 0xFF, rep.service, hp.STATUS_ADDED, hp.ADDED_MOVING, b"")
                try:
                    self._sock.sendto(hp.encode_reply(stale), addr)
                except OSError:
                    pass
            if self.corrupt == "truncated":
                out = out[: hp.HEADER_SIZE - 6]
            elif self.corrupt == "bad_magic":
                out = b"XXXX" + out[4:]
            elif self.corrupt == "bad_length":
                out = out + b"\0\0\0"
            try:
                self._sock.sendto(out, addr)
            except OSError:
                pass

    def _reply(self, req: hp.Request, payload: bytes = b"", status: int = hp.STATUS_OK, added: int = 0) -> hp.Reply:
        return hp.Reply(req.request_id, req.service, status, added, payload)

    def _err(self, req: hp.Request, added: int) -> hp.Reply:
        return self._reply(req, status=hp.STATUS_ADDED, added=added)

    def _status_words(self) -> tuple[int, int]:
        d1 = (hp.D1_PLAY if self.play else hp.D1_TEACH) | (hp.D1_REMOTE if self.remote else 0) | hp.D1_CONTINUOUS
        if self._motion is not None:
            d1 |= hp.D1_RUNNING
        d2 = (hp.D2_HOLD_COMMAND if self._hold else 0) | (hp.D2_SERVO if self.servo else 0)
        if self._alarms:
            d2 |= hp.D2_ALARM
        return d1, d2

    def _motion_refusal(self) -> int | None:
        if self._alarms:
            return hp.ADDED_ALARM
        if not self.play:
            return hp.ADDED_BAD_MODE
        if not self.remote:
            return hp.ADDED_NO_REMOTE
        if self._hold:
            return hp.ADDED_CMD_HOLD
        if not self.servo:
            return hp.ADDED_SERVO_OFF
        return None

    def _handle(self, req: hp.Request, now: float) -> hp.Reply:
        self._advance(now)
        c = req.command
        if c == hp.CMD_STATUS:
            return self._reply(req, hp.pack_ints(*self._status_words()))
        if c == hp.CMD_ALARM_DATA:
            if not 1 <= req.instance <= 4:
                return self._reply(req, status=hp.STATUS_INSTANCE_INVALID)
            i = req.instance - 1
            if i < len(self._alarms):
                a = self._alarms[i]
                return self._reply(req, hp.ALARM_STRUCT.pack(a.code, a.sub_code, a.type, b"2026/01/01 00:00",
                                                              a.name.encode()[:32]))
            return self._reply(req, hp.ALARM_STRUCT.pack(0, 0, 0, b"", b""))
        if c == hp.CMD_POSITION:
            p = np.round(self._pulses).astype(int)
            if req.instance == hp.POS_R1_PULSE:
                return self._reply(req, hp.pack_ints(0, 0, 0, 0, 0, *p, 0, 0))
            if req.instance == hp.POS_R1_CARTESIAN:
                cart = np.round(np.asarray(self.home_cartesian, float) + self._pulses).astype(int)
                return self._reply(req, hp.pack_ints(16, 0, 0, 0, 0, *cart, 0, 0))
            return self._reply(req, status=hp.STATUS_INSTANCE_INVALID)
        if c == hp.CMD_RESET:
            if len(req.payload) != 4:
                return self._err(req, 0x1013)
            if req.instance == hp.INST_ALARM_RESET:
                self._alarms.clear()
            return self._reply(req)
        if c == hp.CMD_HOLD_SERVO:
            if len(req.payload) != 4:
                return self._err(req, 0x1013)
            (val,) = struct.unpack("<i", req.payload)
            if val not in (hp.ON, hp.OFF):
                return self._err(req, 0x1012)
            if req.instance == hp.INST_HOLD:
                if val == hp.ON:
                    self._freeze(now)
                self._hold = val == hp.ON
                return self._reply(req)
            if req.instance == hp.INST_SERVO:
                if val == hp.ON:
                    if not self.remote:
                        return self._err(req, hp.ADDED_NO_REMOTE)
                    if not self.play:
                        return self._err(req, hp.ADDED_BAD_MODE)
                    if self._alarms:
                        return self._err(req, hp.ADDED_ALARM)
                else:
                    self._freeze(now)
                self.servo = val == hp.ON
                return self._reply(req)
            return self._reply(req, status=hp.STATUS_INSTANCE_INVALID)
        if c == hp.CMD_MOVE_CARTESIAN:
            if len(req.payload) != 4 * hp.CART_MOVE_WORDS:
                return self._err(req, 0x1013)
            refusal = self._motion_refusal()
            if refusal:
                return self._err(req, refusal)
            w = struct.unpack(f"<{hp.CART_MOVE_WORDS}i", req.payload)
            _grp, _st, sclass, speed, coord = w[:5]
            if req.instance != hp.MOVE_LINEAR_ABS or coord != hp.COORD_BASE or sclass != hp.SPEED_V or speed <= 0:
                return self._err(req, 0x1012)  # emulator supports the linear-absolute base-frame V move only
            cur = np.asarray(self.home_cartesian, float) + self._pulses
            tgt = np.asarray(w[5:11], float)
            # choose the equivalent angle nearest to the current one (wire angles wrap at ±180°)
            d = tgt[3:] - cur[3:]
            tgt[3:] = cur[3:] + (d + 180e4) % 360e4 - 180e4
            dist_mm = float(np.linalg.norm(tgt[:3] - cur[:3])) * 1e-3
            rot_deg = float(np.max(np.abs(tgt[3:] - cur[3:]))) * 1e-4
            duration = max(dist_mm / (speed * 0.1), rot_deg / self.rot_speed_deg_s)
            self._begin(tgt - np.asarray(self.home_cartesian, float), duration, now)
            return self._reply(req)
        if c == hp.CMD_MOVE_PULSE:
            if len(req.payload) != 4 * hp.PULSE_MOVE_WORDS:
                return self._err(req, 0x1013)
            refusal = self._motion_refusal()
            if refusal:
                return self._err(req, refusal)
            w = struct.unpack(f"<{hp.PULSE_MOVE_WORDS}i", req.payload)
            _grp, _st, sclass, speed = w[:4]
            if sclass != hp.SPEED_LINK_PCT or not 0 < speed <= 10000:
                return self._err(req, 0x1012)
            tgt = np.asarray(w[4:10], float)
            dq = np.abs(tgt - self._pulses) / np.asarray(self.pulses_per_rad, float)
            duration = float(np.max(dq)) / (self.joint_max_speed_rad_s * speed / 1e4)
            self._begin(tgt, duration, now)
            return self._reply(req)
        return self._reply(req, status=hp.STATUS_CMD_NOT_DEFINED)
