"""HSES packet codec and unit conversions (pure)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sinref_app.drivers import hses_protocol as hp
from sinref_app.errors import ProtocolError


def test_request_layout_matches_the_spec():
    pkt = hp.encode_request(hp.Request(7, hp.CMD_STATUS, 1, 0, hp.SVC_GET_ALL))
    assert len(pkt) == 32
    assert pkt[:4] == b"YERC"
    assert struct.unpack_from("<HH", pkt, 4) == (0x20, 0)
    assert pkt[8] == 0x03 and pkt[9] == 1 and pkt[10] == 0 and pkt[11] == 7
    assert struct.unpack_from("<I", pkt, 12) == (0,)
    assert pkt[16:24] == b"99999999"
    assert struct.unpack_from("<HHBB", pkt, 24) == (0x72, 1, 0, 0x01)


def test_reply_layout_and_round_trip():
    rep = hp.Reply(9, hp.SVC_SET_ALL, hp.STATUS_ADDED, 0x2070, b"")
    pkt = hp.encode_reply(rep)
    assert pkt[10] == 1 and struct.unpack_from("<I", pkt, 12) == (0x80000000,)
    assert pkt[24] == 0x82 and pkt[25] == 0x1F and pkt[26] == 1 and struct.unpack_from("<H", pkt, 28) == (0x2070,)
    back = hp.decode_reply(pkt)
    assert back == rep and not back.ok
    assert "servo power is off" in hp.describe_status(back.status, back.added_status)


def test_request_round_trip_with_payload():
    req = hp.Request(200, hp.CMD_MOVE_CARTESIAN, 2, 1, hp.SVC_SET_ALL, hp.pack_ints(*range(26)))
    pkt = hp.encode_request(req)
    assert struct.unpack_from("<H", pkt, 6) == (104,)
    assert hp.decode_request(pkt) == req


@pytest.mark.parametrize("bad, msg", [
    (lambda p: p[:20], "truncated"),
    (lambda p: b"ABCD" + p[4:], "YERC"),
    (lambda p: p + b"\0", "does not match header"),
    (lambda p: p[:10] + b"\0" + p[11:], "ACK"),
])
def test_malformed_replies_raise_protocol_error(bad, msg):
    pkt = hp.encode_reply(hp.Reply(1, hp.SVC_GET_ALL, 0, 0, hp.pack_ints(1, 2)))
    with pytest.raises(ProtocolError, match=msg):
        hp.decode_reply(bad(pkt))


def test_short_payload_raises():
    with pytest.raises(ProtocolError, match="expected 52"):
        hp.ints(b"\0" * 8, 13, "position")


def test_cartesian_units_and_euler_convention():
    T = hp.cartesian_to_T((500_000, -20_000, 300_000), (1_800_000, 0, 0))  # Rx = 180°: tool pointing down
    assert np.allclose(T[:3, 3], [0.5, -0.02, 0.3])
    assert np.allclose(T[:3, :3], np.diag([1, -1, -1]), atol=1e-9)
    # fixed-axis X then Y then Z: R = Rz(90°) @ Rx(90°)
    T = hp.cartesian_to_T((0, 0, 0), (900_000, 0, 900_000))
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert np.allclose(T[:3, :3], Rz @ Rx, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(-1_000_000, 1_000_000), min_size=3, max_size=3),
       st.lists(st.integers(-1_790_000, 1_790_000), min_size=3, max_size=3))
def test_cartesian_round_trip(xyz, rxyz):
    rxyz[1] = int(rxyz[1] / 2)  # keep Ry away from the ±90° singularity
    xyz2, rxyz2 = hp.T_to_cartesian(hp.cartesian_to_T(xyz, rxyz))
    assert np.allclose(xyz2, xyz, atol=1)
    assert np.allclose(hp.cartesian_to_T(xyz2, rxyz2), hp.cartesian_to_T(xyz, rxyz), atol=1e-6)


def test_speed_units():
    assert hp.linear_speed_to_wire(0.25) == 2500  # 250 mm/s in 0.1 mm/s
    assert hp.joint_speed_to_wire(0.1) == 1000  # 10 % in 0.01 %
