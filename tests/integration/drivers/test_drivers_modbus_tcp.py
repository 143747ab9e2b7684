"""Both ways a DH gripper sits on Ethernet: Modbus TCP (MBAP; a gateway, any Modbus TCP server) and
RTU frames over raw TCP (a transparent serial server), chosen by ``?framing=tcp|rtu``."""

from __future__ import annotations

import asyncio
import json
import socket
import threading

import pytest

from sinref_app.cli.main import main
from sinref_app.drivers import registry
from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator
from sinref_app.drivers.interfaces import GripState
from sinref_app.errors import DeviceTimeoutError, DriverError

# the PGI register map as a plain Modbus TCP server holds it after homing (hardware-facts.md 1.1):
# 0x0100 init, 0x0101 force 30 %, 0x0103 target 1000 permille, 0x0104 speed 50 %; 0x0200 init state 1,
# 0x0201 grip state 1 (arrived), 0x0202 position 1000 permille
PGI_MAP = {0x0100: [0, 30, 0, 1000, 50], 0x0200: [1, 1, 1000]}


class PlainModbusTcpServer:
    """pymodbus's ``StartAsyncTcpServer`` (MBAP framing) holding static PGI registers, in a thread."""

    def __init__(self) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self._loop = asyncio.new_event_loop()
        self._listening = threading.Event()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)

    def __enter__(self) -> "PlainModbusTcpServer":
        from pymodbus.datastore import ModbusDeviceContext, ModbusServerContext, ModbusSparseDataBlock
        from pymodbus.server import StartAsyncTcpServer

        values = {a + i: v for a, regs in PGI_MAP.items() for i, v in enumerate(regs)}
        ctx = ModbusServerContext(devices={1: ModbusDeviceContext(hr=ModbusSparseDataBlock(values))}, single=False)
        self._thread.start()
        asyncio.run_coroutine_threadsafe(StartAsyncTcpServer(ctx, address=("127.0.0.1", self.port)), self._loop)
        self._wait_listening()
        return self

    def _wait_listening(self) -> None:
        # readiness: the port accepts a connection (a bounded number of tries, no sleeps between asserts)
        for _ in range(200):
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.05).close()
                return
            except OSError:
                threading.Event().wait(0.02)
        raise RuntimeError("Modbus TCP server did not start")

    def __exit__(self, *exc) -> None:
        from pymodbus.server import ServerAsyncStop

        asyncio.run_coroutine_threadsafe(ServerAsyncStop(), self._loop).result(5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)

    @property
    def url(self) -> str:
        return f"dh-modbus-tcp://127.0.0.1:{self.port}?id=1&timeout=0.3"


def test_probe_reads_the_register_map_from_a_plain_modbus_tcp_server(capsys):
    with PlainModbusTcpServer() as srv:
        assert main(["device", "probe", srv.url]) == 0  # MBAP is the default framing
    out = json.loads(capsys.readouterr().out)
    assert out["gripper"]["initialized"] is True and out["gripper"]["position"] == 1.0


def test_probe_reads_the_register_map_over_rtu_over_tcp(capsys):
    with DhModbusEmulator(framing="rtu") as emu:
        assert "framing=rtu" in emu.url
        assert main(["device", "probe", emu.url + "&timeout=0.3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gripper"]["initialized"] is False and out["gripper"]["position"] == 1.0


def test_the_gripper_works_through_a_modbus_tcp_gateway():
    with DhModbusEmulator(framing="tcp", full_stroke_s=0.3, init_s=0.05) as emu:
        g = registry.open_gripper(emu.url + "&timeout=0.3")
        try:
            g.initialize(timeout_s=5)
            emu.place_object(0.4)
            st = g.close(force=0.5, speed=1.0, timeout_s=5)
            assert st.state is GripState.OBJECT_CAUGHT
            assert abs(st.position - 0.4) < 0.02
        finally:
            registry.disconnect(g)


@pytest.mark.parametrize("peer, url_framing, hint", [("rtu", "tcp", "framing=rtu"), ("tcp", "rtu", "framing=tcp")])
def test_the_wrong_framing_gets_a_message_naming_the_other(peer, url_framing, hint, capsys):
    with DhModbusEmulator(framing=peer) as emu:
        url = f"dh-modbus-tcp://127.0.0.1:{emu.port}?id=1&timeout=0.2&framing={url_framing}"
        with pytest.raises(DriverError, match=hint):
            registry.open_gripper(url)
        assert main(["device", "probe", url]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and hint in err[0]


def test_a_silent_peer_is_a_timeout_that_suggests_the_other_framing():
    with DhModbusEmulator(framing="tcp") as emu:
        emu.silent = True
        with pytest.raises(DeviceTimeoutError, match="no reply .*framing=rtu"):
            registry.open_gripper(emu.url + "&timeout=0.2")


def test_an_unknown_framing_is_refused():
    with pytest.raises(registry.DeviceUrlError, match="framing='mbap' is not one of tcp"):
        registry.open_gripper("dh-modbus-tcp://127.0.0.1:1502?framing=mbap")
