"""DH-Robotics grippers over CAN 2.0A using DH's documented *legacy* frame format (python-can).

Frame (``hardware-facts.md`` §1.2, DH-3 / AG-95-CAN manuals, DH's ``dh_lagacy_gripper.cpp``):
standard 11-bit id = gripper id (default 1), 8 data bytes
``[func, subfunc, rw (0 read / 1 write), 0x00, int32 little-endian value]``; the gripper answers
with the same id, function and sub-function, a write is echoed, a read carries the value.
Registers (func/sub): init 0x08/0x02, force 0x05/0x02 (20-100 %), position 0x06/0x02 (0-100 %,
read = current position), grip feedback 0x0F/0x01 (0 moving, 1 arrived, 2 caught, 3 dropped).
This map has no speed register; ``speed`` is accepted and ignored. A PGI with the CAN option may
use another map (not documented) — confirm with DH before relying on it.
"""

from __future__ import annotations

import struct
import threading
import time

from sinref_app.drivers import dh_common as dh
from sinref_app.drivers.interfaces import GripperStatus
from sinref_app.errors import DeviceConnectionError, DeviceTimeoutError, ProtocolError

REG_INIT = (0x08, 0x02)
REG_FORCE = (0x05, 0x02)
REG_POSITION = (0x06, 0x02)
REG_GRIP_STATE = (0x0F, 0x01)
READ, WRITE = 0, 1


def encode(func: int, sub: int, rw: int, value: int = 0) -> bytes:
    return bytes([func & 0xFF, sub & 0xFF, rw & 0xFF, 0]) + struct.pack("<i", int(value))


def decode(data: bytes) -> tuple[int, int, int, int]:
    """(func, sub, rw, value) from an 8-byte payload; :class:`ProtocolError` otherwise."""
    if len(data) != 8:
        raise ProtocolError(f"DH CAN frame has {len(data)} data bytes, expected 8")
    if data[3] != 0:
        raise ProtocolError(f"DH CAN frame byte 3 is 0x{data[3]:02X}, expected 0x00")
    (value,) = struct.unpack_from("<i", data, 4)
    return data[0], data[1], data[2], value


class DhCanGripper:
    """A DH gripper on a CAN bus (socketcan, virtual, …), legacy DH frames."""

    def __init__(self, bus, node_id: int = 1, *, timeout_s: float = 0.3, retries: int = 2,
                 stroke_mm: float = 80.0, describe: str = "", owns_bus: bool = True) -> None:
        if not 1 <= node_id <= 254:
            raise ValueError(f"DH CAN gripper id must be 1-254, got {node_id}")
        self._bus = bus
        self.node_id = node_id
        self.timeout_s, self.retries = timeout_s, retries
        self.stroke_mm = stroke_mm
        self.describe = describe or f"DH CAN gripper id {node_id}"
        self._owns_bus = owns_bus
        self._lock = threading.RLock()

    @classmethod
    def connect(cls, channel: str, node_id: int = 1, interface: str = "socketcan", bitrate: int = 500_000,
             **kw) -> "DhCanGripper":
        try:
            import can
        except ImportError as e:  # pragma: no cover - python-can is a core dependency
            from sinref_app.errors import MissingExtraError

            raise MissingExtraError("python-can is missing; pip install python-can") from e
        try:
            extra = {} if interface == "virtual" else {"bitrate": bitrate}
            bus = can.Bus(interface=interface, channel=channel, **extra)
        except (can.CanError, OSError, ValueError) as e:
            raise DeviceConnectionError(
                f"cannot open CAN {interface}:{channel}: {e}; is the interface up (ip link set {channel} up type can"
                f" bitrate {bitrate})?"
            ) from e
        return cls(bus, node_id, describe=f"DH CAN gripper id {node_id} on {interface}:{channel}", **kw)

    def disconnect(self) -> None:
        if self._owns_bus:
            self._bus.shutdown()

    def __enter__(self) -> "DhCanGripper":
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    # ------------------------------------------------------------------ transport
    def _request(self, reg: tuple[int, int], rw: int, value: int = 0) -> int:
        import can

        func, sub = reg
        msg = can.Message(arbitration_id=self.node_id, is_extended_id=False, data=encode(func, sub, rw, value))
        with self._lock:
            for _ in range(1 + self.retries):
                try:
                    self._bus.send(msg)
                except can.CanError as e:
                    raise DeviceConnectionError(f"{self.describe}: send failed: {e}; check the bus and termination") from e
                deadline = time.monotonic() + self.timeout_s
                while (left := deadline - time.monotonic()) > 0:
                    reply = self._bus.recv(timeout=left)
                    if reply is None:
                        break
                    if reply.arbitration_id != self.node_id or reply.is_extended_id or reply.is_error_frame:
                        continue  # other nodes' traffic
                    f, s, r, v = decode(bytes(reply.data))
                    if (f, s) != (func, sub):
                        raise ProtocolError(
                            f"{self.describe}: reply for register 0x{f:02X}/0x{s:02X}, expected 0x{func:02X}/0x{sub:02X}"
                        )
                    if rw == WRITE and v != value:
                        raise ProtocolError(f"{self.describe}: write of {value} echoed as {v}")
                    return v
            raise DeviceTimeoutError(
                f"{self.describe}: no reply to 0x{func:02X}/0x{sub:02X} within {self.timeout_s:.2f} s; check power,"
                " CAN id, bit rate (500 kbit/s default) and termination"
            )

    # ------------------------------------------------------------------ Gripper
    def status(self) -> GripperStatus:
        init = self._request(REG_INIT, READ)
        grip = self._request(REG_GRIP_STATE, READ)
        pos = self._request(REG_POSITION, READ)
        return GripperStatus(initialized=init == 1, position=pos / 100.0, state=dh.grip_state(grip),
                             position_mm=pos / 100.0 * self.stroke_mm)

    def initialize(self, timeout_s: float = 10.0) -> None:
        self._request(REG_INIT, WRITE, 0)  # DH's driver writes 0 to 0x0802 to start initialisation
        dh.wait_for_init(lambda: self._request(REG_INIT, READ), timeout_s)

    def move_to(self, position: float, force: float = 0.3, speed: float = 0.5, *, wait: bool = True,
                timeout_s: float = 5.0) -> GripperStatus:
        dh.check_fraction(position, "position")
        dh.check_fraction(speed, "speed")  # no speed register in the legacy map
        force_pct = dh.fraction_to_percent(force, 20, 100, "force")
        dh.require_initialized(self._request(REG_INIT, READ) == 1)
        target = int(round(position * 100))
        self._request(REG_FORCE, WRITE, force_pct)
        self._request(REG_POSITION, WRITE, target)
        if not wait:
            return self.status()
        return dh.wait_for_grip(self.status, target / 100.0, timeout_s, tol=0.015)

    def open(self, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0) -> GripperStatus:
        return self.move_to(1.0, 0.3, speed, wait=wait, timeout_s=timeout_s)

    def close(self, force: float = 0.3, speed: float = 0.5, *, wait: bool = True,
              timeout_s: float = 5.0) -> GripperStatus:
        return self.move_to(0.0, force, speed, wait=wait, timeout_s=timeout_s)


__all__ = ["DhCanGripper", "encode", "decode"]
