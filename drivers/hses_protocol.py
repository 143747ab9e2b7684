"""Yaskawa High-Speed Ethernet Server (HSES) packet codec: pure functions, no sockets.

Packet layout (little-endian, robot control on UDP 10040; see ``shared/docs/hardware-facts.md`` §2,
after Yaskawa manual 160766-1CD / 178942-1CD)::

    0-3   "YERC"            4-5  header size 0x0020     6-7  payload size
    8     reserved 0x03     9    division (1 robot)     10   ACK (0 request, 1 reply)
    11    request id        12-15 block no (request 0, single reply 0x80000000)
    16-23 "99999999"
    request sub-header: 24-25 command, 26-27 instance, 28 attribute, 29 service, 30-31 padding
    reply   sub-header: 24 service + 0x80, 25 status, 26 added-status size, 27 pad,
                        28-29 added status, 30-31 padding

Units on the wire: cartesian X/Y/Z in micrometres, Rx/Ry/Rz in 0.0001 degree (base frame), joints
in encoder pulses; linear speed in 0.1 mm/s, joint speed in 0.01 % of the maximum.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from sinref_app.errors import ProtocolError

MAGIC = b"YERC"
HEADER_SIZE = 32
MAX_PAYLOAD = 0x1DF  # 479 bytes
RESERVED = b"99999999"
DIVISION_ROBOT = 1
SINGLE_REPLY_BLOCK = 0x80000000

# services
SVC_GET_ALL = 0x01
SVC_SET_ALL = 0x02
SVC_GET_SINGLE = 0x0E
SVC_SET_SINGLE = 0x10

# commands (division 1)
CMD_ALARM_DATA = 0x70
CMD_STATUS = 0x72
CMD_POSITION = 0x75
CMD_RESET = 0x82
CMD_HOLD_SERVO = 0x83
CMD_MOVE_CARTESIAN = 0x8A
CMD_MOVE_PULSE = 0x8B

# 0x83 instances and values
INST_HOLD = 1
INST_SERVO = 2
ON = 1
OFF = 2
# 0x82 instances
INST_ALARM_RESET = 1
INST_ERROR_CANCEL = 2
# 0x8A instances
MOVE_JOINT_ABS = 1
MOVE_LINEAR_ABS = 2
MOVE_LINEAR_INC = 3
# 0x75 instances
POS_R1_PULSE = 1
POS_R1_CARTESIAN = 101
# coordinate system codes in 0x8A
COORD_BASE = 16
# speed classes
SPEED_LINK_PCT = 0  # 0.01 %
SPEED_V = 1  # 0.1 mm/s
SPEED_VR = 2  # 0.1 deg/s

# reply status
STATUS_OK = 0x00
STATUS_CMD_NOT_DEFINED = 0x08
STATUS_INSTANCE_INVALID = 0x28
STATUS_ADDED = 0x1F

# added-status codes (YRC1000 HSES manual, "added status" table; confirm on the controller)
ADDED_STATUS_TEXT = {
    0x1010: "command error",
    0x1011: "wrong number of operands",
    0x1012: "operand out of range",
    0x1013: "operand length error",
    0x2010: "robot is moving",
    0x2020: "held by the programming pendant",
    0x2030: "held by the playback panel",
    0x2040: "external hold",
    0x2050: "command hold is on",
    0x2060: "an alarm or error is active",
    0x2070: "servo power is off",
    0x2080: "incorrect mode (pendant must be in PLAY/REMOTE)",
    0x2100: "command remote is not set",
    0x5200: "data out of range",
}
ADDED_MOVING = 0x2010
ADDED_CMD_HOLD = 0x2050
ADDED_ALARM = 0x2060
ADDED_SERVO_OFF = 0x2070
ADDED_BAD_MODE = 0x2080
ADDED_NO_REMOTE = 0x2100
ADDED_OUT_OF_RANGE = 0x5200

# 0x72 status bits
D1_STEP, D1_ONE_CYCLE, D1_CONTINUOUS, D1_RUNNING, D1_SAFE_OP, D1_TEACH, D1_PLAY, D1_REMOTE = (1 << i for i in range(8))
D2_HOLD_PENDANT, D2_HOLD_EXTERNAL, D2_HOLD_COMMAND, D2_ALARM, D2_ERROR, D2_SERVO = (1 << i for i in range(1, 7))

POSITION_WORDS = 13
CART_MOVE_WORDS = 26
PULSE_MOVE_WORDS = 22
ALARM_STRUCT = struct.Struct("<iii16s32s")  # code, sub-data, type, time "YYYY/MM/DD HH:MM", name


@dataclass(frozen=True)
class Request:
    request_id: int
    command: int
    instance: int
    attribute: int
    service: int
    payload: bytes = b""
    division: int = DIVISION_ROBOT


@dataclass(frozen=True)
class Reply:
    request_id: int
    service: int  # the request's service (reply byte 24 minus 0x80)
    status: int
    added_status: int
    payload: bytes = b""
    division: int = DIVISION_ROBOT

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK


def _header(payload_len: int, division: int, ack: int, request_id: int, block: int) -> bytes:
    return (
        MAGIC
        + struct.pack("<HHBBBBI", HEADER_SIZE, payload_len, 0x03, division, ack, request_id & 0xFF, block)
        + RESERVED
    )


def encode_request(req: Request) -> bytes:
    if len(req.payload) > MAX_PAYLOAD:
        raise ValueError(f"HSES payload of {len(req.payload)} bytes exceeds {MAX_PAYLOAD}")
    return (
        _header(len(req.payload), req.division, 0, req.request_id, 0)
        + struct.pack("<HHBBH", req.command, req.instance, req.attribute, req.service, 0)
        + req.payload
    )


def encode_reply(rep: Reply) -> bytes:
    size = 1 if rep.status == STATUS_ADDED or rep.added_status else 0
    return (
        _header(len(rep.payload), rep.division, 1, rep.request_id, SINGLE_REPLY_BLOCK)
        + struct.pack("<BBBBHH", (rep.service + 0x80) & 0xFF, rep.status, size, 0, rep.added_status, 0)
        + rep.payload
    )


def _check_header(data: bytes, ack: int) -> tuple[int, int, int]:
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"HSES packet truncated: {len(data)} bytes, a header needs {HEADER_SIZE}")
    if data[:4] != MAGIC:
        raise ProtocolError(f"HSES packet does not start with 'YERC' (got {data[:4]!r}); is this the HSES port?")
    hsize, psize, _res, division, got_ack, rid, _block = struct.unpack_from("<HHBBBBI", data, 4)
    if hsize != HEADER_SIZE:
        raise ProtocolError(f"HSES header size field is {hsize}, expected {HEADER_SIZE}")
    if got_ack != ack:
        raise ProtocolError(f"HSES ACK field is {got_ack}, expected {ack}")
    if len(data) != HEADER_SIZE + psize:
        raise ProtocolError(
            f"HSES packet length {len(data)} does not match header ({HEADER_SIZE} + {psize} payload bytes): truncated?"
        )
    return division, rid, psize


def decode_request(data: bytes) -> Request:
    division, rid, _ = _check_header(data, 0)
    cmd, inst, attr, svc, _pad = struct.unpack_from("<HHBBH", data, 24)
    return Request(rid, cmd, inst, attr, svc, bytes(data[HEADER_SIZE:]), division)


def decode_reply(data: bytes) -> Reply:
    division, rid, _ = _check_header(data, 1)
    svc, status, _size, _pad, added, _pad2 = struct.unpack_from("<BBBBHH", data, 24)
    if not svc & 0x80:
        raise ProtocolError(f"HSES reply service byte 0x{svc:02X} lacks the 0x80 reply flag")
    return Reply(rid, svc - 0x80, status, added, bytes(data[HEADER_SIZE:]), division)


def describe_status(status: int, added: int) -> str:
    if status == STATUS_ADDED or added:
        text = ADDED_STATUS_TEXT.get(added, "see the controller manual's added-status table")
        return f"status 0x{status:02X}, added status 0x{added:04X} ({text})"
    names = {STATUS_CMD_NOT_DEFINED: "command not defined", STATUS_INSTANCE_INVALID: "instance invalid"}
    return f"status 0x{status:02X} ({names.get(status, 'error')})"


def ints(payload: bytes, n: int, what: str) -> tuple[int, ...]:
    """Unpack ``n`` little-endian int32 words, raising :class:`ProtocolError` if too short."""
    if len(payload) < 4 * n:
        raise ProtocolError(f"HSES {what} reply has {len(payload)} bytes, expected {4 * n}")
    return struct.unpack_from(f"<{n}i", payload)


def pack_ints(*values: int) -> bytes:
    return struct.pack(f"<{len(values)}i", *[int(v) for v in values])


# ----------------------------------------------------------------------------- unit conversion
def cartesian_to_T(xyz_um: tuple[int, int, int], rxyz_e4deg: tuple[int, int, int]) -> NDArray[np.float64]:
    """HSES base-frame pose (X,Y,Z µm; Rx,Ry,Rz 0.0001°) to a 4x4 ``T_tcp2base`` in metres.

    Convention: Yaskawa's Rx, Ry, Rz are rotations about the *fixed* base axes X, then Y, then Z,
    i.e. ``R = Rz @ Ry @ Rx`` (scipy extrinsic ``"xyz"``). With tool 0 (an all-zero tool file) the
    tool point is the flange, so this is ``T_flange2base``.
    """
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", np.asarray(rxyz_e4deg, float) * 1e-4, degrees=True).as_matrix()
    T[:3, 3] = np.asarray(xyz_um, float) * 1e-6
    return T


def T_to_cartesian(T: NDArray[np.float64]) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Inverse of :func:`cartesian_to_T`: (X,Y,Z µm), (Rx,Ry,Rz 0.0001°) rounded to wire integers."""
    T = np.asarray(T, float)
    xyz = tuple(int(round(v * 1e6)) for v in T[:3, 3])
    rxyz = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    return xyz, tuple(int(round(v * 1e4)) for v in rxyz)  # type: ignore[return-value]


def linear_speed_to_wire(speed_m_s: float) -> int:
    """m/s to the V speed field (0.1 mm/s units)."""
    return int(round(speed_m_s * 1e4))


def joint_speed_to_wire(fraction: float) -> int:
    """Fraction of maximum joint speed (0..1) to the link speed field (0.01 % units)."""
    return int(round(fraction * 1e4))
