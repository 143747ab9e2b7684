"""A DH PGI-140-80 emulator: a real pymodbus server on 127.0.0.1 (port 0), RTU framing over TCP
(a transparent serial server; default) or Modbus TCP MBAP framing (``framing="tcp"``, a gateway).

The register map (0x0100-0x0104, 0x0200-0x0202, 0x0300-0x0305; everything else answers
"illegal address") follows ``hardware-facts.md`` §1.1. Finger motion is simulated over time:
position moves toward the target at ``full_stroke_s`` per stroke at 100 % speed; an object placed
with :meth:`place_object` stops closing fingers ("object caught"); :meth:`drop_object` makes a
caught object fall ("object dropped"). Commands are ignored until the gripper is initialised, as
on the device. Fault injection: ``silent`` (no replies), ``corrupt`` = "truncated" | "bad_crc".

Connect with :attr:`DhModbusEmulator.url` (``dh-modbus-tcp://127.0.0.1:PORT?...&framing=rtu|tcp``)
or, for RTU framing, :attr:`serial_url` (``dh-modbus://socket://127.0.0.1:PORT``).
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass


@dataclass
class _State:
    init_state: int = 0
    init_done_at: float | None = None
    force: int = 30
    speed: int = 50
    target: int = 1000
    position: float = 1000.0
    grip: int = 1
    moving_from: float = 1000.0
    t0: float = 0.0
    object_at: float | None = None  # ‰ position where the fingers touch an object
    dropped: bool = False


class DhModbusEmulator:
    def __init__(self, device_id: int = 1, *, full_stroke_s: float = 0.4, init_s: float = 0.1,
                 host: str = "127.0.0.1", port: int = 0, speed_register: int = 0x0104, framing: str = "rtu") -> None:
        """``speed_register=0x0102`` emulates the variant map some manuals describe (0x0104 then holds 0);
        ``framing`` "rtu" (RTU frames over raw TCP) or "tcp" (Modbus TCP, MBAP)."""
        if framing not in ("rtu", "tcp"):
            raise ValueError(f"framing must be 'rtu' or 'tcp', not {framing!r}")
        self.framing = framing
        self.device_id = device_id
        self.speed_register = speed_register
        self.full_stroke_s = full_stroke_s
        self.init_s = init_s
        self.host, self.port = host, port
        self.silent = False
        self.corrupt: str | None = None
        self.writes: list[tuple[int, int]] = []
        self.rx_frames: list[bytes] = []  # raw RTU request frames as received
        #: the object slips out as soon as the fingers touch it ("object dropped")
        self.slip = False
        #: set whenever a new position target starts a motion
        self.motion_started = threading.Event()
        self.s = _State()
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 10.0) -> "DhModbusEmulator":
        self._thread = threading.Thread(target=self._run, name="dh-modbus-emulator", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError("DH Modbus emulator did not start")
        if self._error is not None:
            raise RuntimeError(f"DH Modbus emulator failed: {self._error}")
        return self

    def close(self) -> None:
        if self._loop is not None and self._server is not None:
            fut = asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop)
            try:
                fut.result(5)
            except Exception:
                pass
        if self._thread is not None:
            self._thread.join(5)

    def __enter__(self) -> "DhModbusEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def url(self) -> str:
        return f"dh-modbus-tcp://{self.host}:{self.port}?id={self.device_id}&framing={self.framing}"

    @property
    def serial_url(self) -> str:
        if self.framing != "rtu":
            raise ValueError("a serial URL needs the RTU framing")
        return f"dh-modbus://socket://{self.host}:{self.port}?baud=115200&id={self.device_id}"

    def _run(self) -> None:
        from pymodbus import FramerType
        from pymodbus.server import ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)

        async def main() -> None:
            dev = SimDevice(
                id=self.device_id,
                simdata=[
                    SimData(0x0100, count=5, datatype=DataType.REGISTERS),
                    SimData(0x0200, count=3, datatype=DataType.REGISTERS),
                    SimData(0x0300, count=6, datatype=DataType.REGISTERS),
                ],
                action=self._action,
            )
            self._server = ModbusTcpServer(dev, framer=FramerType.RTU if self.framing == "rtu" else FramerType.SOCKET, address=(self.host, self.port),
                                           trace_packet=self._trace)
            await self._server.serve_forever(background=True)
            self.port = self._server.transport.sockets[0].getsockname()[1]
            self._ready.set()
            await self._server.serving

        try:
            loop.run_until_complete(main())
        except BaseException as e:  # surface start-up failures to start()
            self._error = e
            self._ready.set()
        finally:
            loop.close()

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self.rx_frames.append(bytes(data))
            return data
        if self.silent:
            return b""
        if self.corrupt == "truncated":
            return data[: max(1, len(data) - 3)]
        if self.corrupt == "bad_crc":
            return data[:-1] + bytes([data[-1] ^ 0xFF])
        return data

    # ------------------------------------------------------------------ test controls
    def place_object(self, at_fraction: float) -> None:
        """An object whose faces the fingers touch at ``at_fraction`` of the stroke."""
        with self._lock:
            self.s.object_at = at_fraction * 1000.0
            self.s.dropped = False

    def drop_object(self) -> None:
        """The caught object falls out: grip state becomes 3 and the fingers close on."""
        with self._lock:
            self._advance(time.monotonic())
            if self.s.grip == 2:
                self.s.object_at = None
                self.s.dropped = True
                self.s.grip = 3
                self.s.moving_from, self.s.t0 = self.s.position, time.monotonic()

    # ------------------------------------------------------------------ simulation
    def _advance(self, now: float) -> None:
        s = self.s
        if s.init_state == 2 and s.init_done_at is not None and now >= s.init_done_at:
            s.init_state, s.position, s.target, s.grip = 1, 1000.0, 1000, 1
            s.moving_from = 1000.0
        if s.init_state != 1 or s.grip == 2:
            return
        rate = 1000.0 / self.full_stroke_s * s.speed / 100.0  # ‰ per second
        direction = 1.0 if s.target > s.moving_from else -1.0
        pos = s.moving_from + direction * rate * (now - s.t0)
        if (direction > 0 and pos >= s.target) or (direction < 0 and pos <= s.target):
            s.position = float(s.target)
            if not s.dropped:
                s.grip = 1
            else:
                s.grip = 3
        else:
            s.position = pos
            s.grip = 3 if s.dropped else 0
        if direction < 0 and s.object_at is not None and s.moving_from >= s.object_at and s.position <= s.object_at:
            if self.slip:
                s.object_at, s.dropped, s.grip = None, True, 3
            else:
                s.position, s.grip = s.object_at, 2

    async def _action(self, fc, start, address, count, regs, set_values):
        with self._lock:
            now = time.monotonic()
            self._advance(now)
            s = self.s
            if set_values is not None and fc == 6:
                value = int(set_values[0])
                self.writes.append((address, value))
                if address == 0x0100 and value in (0x01, 0xA5):
                    s.init_state, s.init_done_at = 2, now + self.init_s * (3 if value == 0xA5 else 1)
                elif address == 0x0101:
                    s.force = max(20, min(100, value))
                elif address == self.speed_register:
                    s.speed = max(1, min(100, value))
                elif address == 0x0103 and s.init_state == 1:  # ignored until initialised
                    s.target = max(0, min(1000, value))
                    s.moving_from, s.t0, s.dropped = s.position, now, False
                    s.grip = 0 if abs(s.target - s.position) > 0.5 else 1
                    self.motion_started.set()
            # reflect the simulated state into the served registers
            vals = {0x0200: s.init_state, 0x0201: s.grip, 0x0202: int(round(s.position)),
                    0x0101: s.force, 0x0103: s.target, 0x0102: 0, 0x0104: 0}
            vals[self.speed_register] = s.speed
            for addr, v in vals.items():
                i = addr - start
                if 0 <= i < len(regs) and not (fc == 6 and addr == address):  # a write reply echoes the request
                    regs[i] = v
        return None
