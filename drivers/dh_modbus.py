"""DH-Robotics PGI/PGE/CGC grippers over Modbus-RTU (pymodbus client).

Register map (holding registers, FC 03 read / FC 06 write; ``hardware-facts.md`` §1.1):
0x0100 init (1 home, 0xA5 full calibration), 0x0101 force 20-100 %, 0x0103 target 0-1000 ‰,
0x0104 speed 1-100 %; read-only 0x0200 init state, 0x0201 grip state, 0x0202 position ‰.
Several English DH manuals name 0x0102 as the speed register; DH's own driver uses 0x0104, so on
connect the speed register is written and read back (``verify_speed_register``).

Transports: a serial port (RS-485 adapter: ``/dev/ttyUSB0``, 115200 8N1) or any pyserial URL
(``socket://host:port``), or TCP in one of the two ways a gripper sits on Ethernet
(``DhModbusGripper.tcp(framing=...)``, URL ``dh-modbus-tcp://HOST:PORT?framing=tcp|rtu``):

- ``tcp`` (default): Modbus TCP, MBAP framing (7-byte header, no CRC) — what an RS-485-to-Ethernet
  gateway speaks in its usual "Modbus TCP to RTU" mode, and any Modbus TCP server; port 502 usually.
- ``rtu``: RTU frames (with CRC) over raw TCP — a transparent serial server ("TCP server" /
  "raw socket" mode of the converter), often on port 4001 or 8899.

A peer that answers nothing in one framing is often speaking the other: the "no reply" error says
which ``framing=`` to try. pymodbus reconnects a dropped TCP link on the next request; after a
failed request the client is closed and reopened on the next call.
"""

from __future__ import annotations

import threading

from sinref_app.drivers import dh_common as dh
from sinref_app.drivers.interfaces import GripperStatus
from sinref_app.errors import DeviceConnectionError, DeviceTimeoutError, ProtocolError

REG_INIT = 0x0100
REG_FORCE = 0x0101
REG_POSITION_TARGET = 0x0103
REG_SPEED = 0x0104
REG_INIT_STATE = 0x0200
REG_GRIP_STATE = 0x0201
REG_POSITION = 0x0202
INIT_HOME = 0x01
INIT_FULL = 0xA5

PGI_140_80_STROKE_MM = 80.0

#: framings of ``DhModbusGripper.tcp``: URL value -> what it is
TCP_FRAMINGS = {"tcp": "Modbus TCP (MBAP)", "rtu": "RTU over raw TCP"}


class DhModbusGripper:
    """A DH gripper on a Modbus line (RTU serial, RTU over TCP, or Modbus TCP). Fractions: position 0 closed … 1 open (= 0…1000 ‰).

    Parameters
    ----------
    client:
        a connected-or-not pymodbus sync client using the RTU framer.
    device_id:
        the gripper's slave id (default 1).
    stroke_mm:
        nominal stroke for ``position_mm`` (PGI-140-80: 80 mm).
    verify_speed_register:
        write and read back 0x0104 on connect (recommended on first use of a gripper).
    """

    def __init__(self, client, device_id: int = 1, *, stroke_mm: float = PGI_140_80_STROKE_MM,
                 verify_speed_register: bool = True, describe: str = "") -> None:
        self._client = client
        self.device_id = int(device_id)
        self.stroke_mm = stroke_mm
        self.describe = describe or "DH Modbus gripper"
        self._lock = threading.RLock()
        self._rx: list[bytes] = getattr(self, "_rx", [])
        self._connect()
        if verify_speed_register:
            self.verify_speed_register()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def serial(cls, port: str, baudrate: int = 115200, device_id: int = 1, timeout_s: float = 0.5, **kw) -> "DhModbusGripper":
        """Open a serial port or pyserial URL (``socket://…``) with 8N1 RTU framing."""
        from pymodbus import FramerType
        from pymodbus.client import ModbusSerialClient

        g = cls.__new__(cls)  # the client's packet trace needs the instance (to tell timeouts from garbage)
        g._rx = []
        client = ModbusSerialClient(port, framer=FramerType.RTU, baudrate=int(baudrate), bytesize=8, parity="N",
                                    stopbits=1, timeout=timeout_s, retries=1, trace_packet=g._trace)
        cls.__init__(g, client, device_id, describe=f"DH gripper on {port} ({baudrate} 8N1, id {device_id})", **kw)
        return g

    @classmethod
    def tcp(cls, host: str, port: int, device_id: int = 1, timeout_s: float = 0.5, *, framing: str = "tcp",
            **kw) -> "DhModbusGripper":
        """A gripper behind TCP: ``framing="tcp"`` Modbus TCP (MBAP: a gateway or any Modbus TCP
        server), ``"rtu"`` RTU frames over raw TCP (a transparent serial server)."""
        from pymodbus import FramerType
        from pymodbus.client import ModbusTcpClient

        if framing not in TCP_FRAMINGS:
            raise ValueError(f"framing must be one of {', '.join(TCP_FRAMINGS)}, not {framing!r}")
        g = cls.__new__(cls)
        g._rx = []
        other = "rtu" if framing == "tcp" else "tcp"
        peer = "a transparent serial server (RTU frames over raw TCP)" if other == "rtu" else \
            "a Modbus TCP gateway or server (MBAP framing)"
        g._no_reply_hint = f"; if {host}:{port} is {peer}, add ?framing={other} to the URL"
        client = ModbusTcpClient(host, port=int(port), framer=FramerType.SOCKET if framing == "tcp" else FramerType.RTU,
                                 timeout=timeout_s, retries=1, trace_packet=g._trace)
        cls.__init__(g, client, device_id, describe=f"DH gripper via {TCP_FRAMINGS[framing]} {host}:{port} (id {device_id})",
                     **kw)
        return g

    # ------------------------------------------------------------------ transport
    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending and data:
            self._rx.append(bytes(data))
        return data

    def _connect(self) -> None:
        try:
            ok = self._client.connect()
        except Exception as e:  # pyserial / socket errors
            raise DeviceConnectionError(f"cannot open {self.describe}: {e}; check cable, port and power") from e
        if not ok:
            raise DeviceConnectionError(f"cannot open {self.describe}; check the port name, cable and power")

    def disconnect(self) -> None:
        """Close the serial port / socket (``close()`` closes the fingers)."""
        self._client.close()

    def __enter__(self) -> "DhModbusGripper":
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def _io(self, fn, what: str):
        from pymodbus.exceptions import ConnectionException, ModbusException

        with self._lock:
            if not self._client.connected:
                self._connect()  # reconnect after a dropped link
            self._rx.clear()
            try:
                result = fn()
            except ConnectionException as e:
                self._client.close()
                raise DeviceConnectionError(f"{self.describe}: connection lost during {what}: {e}") from e
            except ModbusException as e:
                got = b"".join(self._rx)
                self._client.close()
                hint = getattr(self, "_no_reply_hint", "")
                if got:
                    raise ProtocolError(
                        f"{self.describe}: malformed or truncated reply to {what} ({got.hex(' ')}); check baud"
                        f" rate, parity and slave id, and for a second master on the line{hint}"
                    ) from e
                raise DeviceTimeoutError(
                    f"{self.describe}: no reply to {what}; check power, wiring (A/B), baud rate and slave id{hint}"
                ) from e
            if result.isError():
                code = getattr(result, "exception_code", None)
                if code in (0x0A, 0x0B):  # gateway path unavailable / target device failed to respond
                    raise DeviceTimeoutError(
                        f"{self.describe}: the Modbus gateway reports no answer from id {self.device_id} to {what}"
                        " (exception 0x%02X); check the gateway's serial settings (115200 8N1), the wiring and the id" % code)
                raise ProtocolError(f"{self.describe}: device refused {what}: {result}; is this the right register map?")
            return result

    def read(self, address: int, count: int = 1) -> list[int]:
        r = self._io(lambda: self._client.read_holding_registers(address, count=count, device_id=self.device_id),
                     f"read 0x{address:04X}")
        if len(r.registers) != count:
            raise ProtocolError(f"{self.describe}: read 0x{address:04X} returned {len(r.registers)} registers, not {count}")
        return list(r.registers)

    def write(self, address: int, value: int) -> None:
        r = self._io(lambda: self._client.write_register(address, int(value), device_id=self.device_id),
                     f"write 0x{address:04X}={value}")
        if r.registers and r.registers[0] != int(value):
            raise ProtocolError(f"{self.describe}: write 0x{address:04X} echoed {r.registers[0]}, not {value}")

    # ------------------------------------------------------------------ checks
    def verify_speed_register(self, value: int | None = None) -> None:
        """Write 0x0104 and read it back; raise :class:`ProtocolError` if the map is not DH's."""
        current = self.read(REG_SPEED)[0]
        probe = value if value is not None else (current if 1 <= current <= 100 else 50)
        self.write(REG_SPEED, probe)
        back = self.read(REG_SPEED)[0]
        if back != probe:
            raise ProtocolError(
                f"{self.describe}: speed register 0x0104 read back {back} after writing {probe}; this gripper's map"
                " differs (some manuals say 0x0102) — check the model's manual before use"
            )

    # ------------------------------------------------------------------ Gripper
    def status(self) -> GripperStatus:
        init, grip, pos = self.read(REG_INIT_STATE, 3)
        return GripperStatus(initialized=init == 1, position=pos / 1000.0, state=dh.grip_state(grip),
                             position_mm=pos / 1000.0 * self.stroke_mm)

    def initialize(self, timeout_s: float = 10.0, *, full: bool = False) -> None:
        """Home the fingers (``full=True``: 0xA5 re-calibration of the stroke, needed after new fingertips)."""
        self.write(REG_INIT, INIT_FULL if full else INIT_HOME)
        dh.wait_for_init(lambda: self.read(REG_INIT_STATE)[0], timeout_s)

    def move_to(self, position: float, force: float = 0.3, speed: float = 0.5, *, wait: bool = True,
                timeout_s: float = 5.0) -> GripperStatus:
        dh.check_fraction(position, "position")
        force_pct = dh.fraction_to_percent(force, 20, 100, "force")
        speed_pct = dh.fraction_to_percent(speed, 1, 100, "speed")
        dh.require_initialized(self.read(REG_INIT_STATE)[0] == 1)
        target = int(round(position * 1000))
        self.write(REG_FORCE, force_pct)
        self.write(REG_SPEED, speed_pct)
        self.write(REG_POSITION_TARGET, target)  # moves immediately
        if not wait:
            return self.status()
        return dh.wait_for_grip(self.status, target / 1000.0, timeout_s, tol=0.01)

    def open(self, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0) -> GripperStatus:
        return self.move_to(1.0, 0.3, speed, wait=wait, timeout_s=timeout_s)

    def close(self, force: float = 0.3, speed: float = 0.5, *, wait: bool = True,
              timeout_s: float = 5.0) -> GripperStatus:
        """Close the fingers fully with ``force``; returns on "object caught" or on arrival (no object)."""
        return self.move_to(0.0, force, speed, wait=wait, timeout_s=timeout_s)
