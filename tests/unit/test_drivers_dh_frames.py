"""DH gripper wire formats: legacy CAN frames (pure) and Modbus-RTU frames as sent by our client
(captured by the emulator's pymodbus server), checked against the manual's example frames."""

from __future__ import annotations

import pytest

from sinref_app.drivers import dh_can
from sinref_app.drivers import dh_common as dh
from sinref_app.drivers.dh_modbus import DhModbusGripper
from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator
from sinref_app.drivers.interfaces import GripState
from sinref_app.errors import ProtocolError


def test_can_init_frame_matches_the_manual():
    # manual (converter form): FF FE FD FC 01 | 08 02 01 00 00 00 00 00 | FB
    assert dh_can.encode(0x08, 0x02, 1, 0) == bytes.fromhex("0802010000000000")
    assert dh_can.encode(0x06, 0x02, 1, 50) == bytes.fromhex("0602010032000000")
    assert dh_can.decode(bytes.fromhex("0F01000002000000")) == (0x0F, 0x01, 0, 2)


def test_can_decode_rejects_bad_frames():
    with pytest.raises(ProtocolError, match="5 data bytes"):
        dh_can.decode(b"\x0f\x01\x00\x00\x02")
    with pytest.raises(ProtocolError, match="byte 3"):
        dh_can.decode(bytes.fromhex("0F01000102000000"))


def test_grip_state_codes():
    assert [dh.grip_state(i) for i in range(4)] == [GripState.MOVING, GripState.ARRIVED, GripState.OBJECT_CAUGHT,
                                                   GripState.OBJECT_DROPPED]
    with pytest.raises(ProtocolError):
        dh.grip_state(7)


def test_fraction_mapping_refuses_out_of_range():
    assert dh.fraction_to_percent(0.3, 20, 100, "force") == 30
    with pytest.raises(ValueError, match="20-100"):
        dh.fraction_to_percent(0.1, 20, 100, "force")


def test_modbus_frames_match_the_manual():
    with DhModbusEmulator(full_stroke_s=0.2, init_s=0.02) as emu:
        g = DhModbusGripper.tcp("127.0.0.1", emu.port, timeout_s=0.3, framing="rtu")  # RTU frames, as the manual shows
        try:
            assert emu.writes[:1] and emu.writes[0][0] == 0x0104  # speed register write-and-read-back on connect
            emu.rx_frames.clear()
            g.initialize(timeout_s=2)
            g.move_to(0.5, force=0.3, speed=0.5)
        finally:
            g.disconnect()
        frames = [f.hex(" ").upper() for f in emu.rx_frames]
    assert "01 06 01 00 00 01 49 F6" in frames  # init
    assert "01 03 02 00 00 01 85 B2" in frames  # read init state
    assert "01 06 01 01 00 1E 59 FE" in frames  # force 30 %
    assert "01 06 01 04 00 32 48 22" in frames  # speed 50 %
    assert "01 06 01 03 01 F4 78 21" in frames  # position 500 ‰


def test_speed_register_read_back_detects_a_different_map():
    with DhModbusEmulator(speed_register=0x0102, framing="tcp") as emu:
        with pytest.raises(ProtocolError, match="0x0104 read back 0"):
            DhModbusGripper.tcp("127.0.0.1", emu.port, timeout_s=0.3)
        g = DhModbusGripper.tcp("127.0.0.1", emu.port, timeout_s=0.3, verify_speed_register=False)
        g.disconnect()
