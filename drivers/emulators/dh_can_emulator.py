"""A DH legacy-CAN gripper emulator on a python-can bus (``virtual`` by default).

It answers the legacy DH frames (see :mod:`sinref_app.drivers.dh_can`) on its node id with
simulated finger motion over time, object caught / dropped, and fault injection: ``silent``
(no replies) and ``corrupt`` = "short" (5-byte frames) | "wrong_register".
"""

from __future__ import annotations

import threading
import time

from sinref_app.drivers import dh_can as proto


class DhCanEmulator:
    def __init__(self, channel: str, node_id: int = 1, *, interface: str = "virtual",
                 full_stroke_s: float = 0.4, init_s: float = 0.1) -> None:
        self.channel, self.node_id, self.interface = channel, node_id, interface
        self.full_stroke_s, self.init_s = full_stroke_s, init_s
        self.silent = False
        self.corrupt: str | None = None
        self.init_state = 0
        self._init_done_at: float | None = None
        self.force = 30
        self.target = 100.0
        self.position = 100.0
        self.grip = 1
        self._from, self._t0 = 100.0, 0.0
        self.object_at: float | None = None
        self.dropped = False
        self.slip = False
        self.motion_started = threading.Event()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus = None

    @property
    def url(self) -> str:
        return f"dh-can://{self.channel}?id={self.node_id}&interface={self.interface}"

    def start(self) -> "DhCanEmulator":
        import can

        # the bus exists (and receives) as soon as it is constructed: no readiness race
        self._bus = can.Bus(interface=self.interface, channel=self.channel)
        self._thread = threading.Thread(target=self._serve, name="dh-can-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2)
        if self._bus is not None:
            self._bus.shutdown()

    def __enter__(self) -> "DhCanEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def place_object(self, at_fraction: float) -> None:
        with self._lock:
            self.object_at, self.dropped = at_fraction * 100.0, False

    def drop_object(self) -> None:
        with self._lock:
            self._advance(time.monotonic())
            if self.grip == 2:
                self.object_at, self.dropped, self.grip = None, True, 3
                self._from, self._t0 = self.position, time.monotonic()

    def _advance(self, now: float) -> None:
        if self.init_state == 2 and self._init_done_at is not None and now >= self._init_done_at:
            self.init_state, self.position, self.target, self.grip, self._from = 1, 100.0, 100.0, 1, 100.0
        if self.init_state != 1 or self.grip == 2:
            return
        rate = 100.0 / self.full_stroke_s
        direction = 1.0 if self.target > self._from else -1.0
        pos = self._from + direction * rate * (now - self._t0)
        if (direction > 0 and pos >= self.target) or (direction < 0 and pos <= self.target):
            self.position, self.grip = self.target, (3 if self.dropped else 1)
        else:
            self.position, self.grip = pos, (3 if self.dropped else 0)
        if direction < 0 and self.object_at is not None and self._from >= self.object_at >= self.position:
            if self.slip:
                self.object_at, self.dropped, self.grip = None, True, 3
            else:
                self.position, self.grip = self.object_at, 2

    def _serve(self) -> None:
        import can

        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.05)
            if msg is None or msg.arbitration_id != self.node_id or len(msg.data) != 8:
                continue
            func, sub, rw, value = proto.decode(bytes(msg.data))
            with self._lock:
                now = time.monotonic()
                self._advance(now)
                reg = (func, sub)
                if rw == proto.WRITE:
                    if reg == proto.REG_INIT:
                        self.init_state, self._init_done_at = 2, now + self.init_s
                    elif reg == proto.REG_FORCE:
                        self.force = max(20, min(100, value))
                    elif reg == proto.REG_POSITION and self.init_state == 1:
                        self.target = float(max(0, min(100, value)))
                        self._from, self._t0, self.dropped = self.position, now, False
                        self.grip = 0 if abs(self.target - self.position) > 0.01 else 1
                        self.motion_started.set()
                    reply_value = value
                else:
                    reply_value = {proto.REG_INIT: self.init_state, proto.REG_FORCE: self.force,
                                   proto.REG_POSITION: int(round(self.position)),
                                   proto.REG_GRIP_STATE: self.grip}.get(reg, 0)
                if self.silent:
                    continue
                data = proto.encode(func, sub, rw, reply_value)
                if self.corrupt == "short":
                    data = data[:5]
                elif self.corrupt == "wrong_register":
                    data = proto.encode(0x13, 0x01, rw, reply_value)
            self._bus.send(can.Message(arbitration_id=self.node_id, is_extended_id=False, data=data))
