"""``rgbd-stream://HOST:PORT``: an RGB-D camera served over a local TCP frame stream.

The simulated cell's process (:mod:`sinref_app.drivers.sim.server`) serves its wrist camera this
way; any other process that has aligned RGB-D frames (a recorder, a camera on another machine
behind a tunnel) can serve the same protocol.

Protocol (one TCP connection, requests answered in order, little-endian):

- request: one line of JSON ending in ``\\n``: ``{"op": "info"}`` or ``{"op": "frame"}``;
- reply: the 4 bytes ``RGBD``, a ``uint32`` header length N, N bytes of JSON header, then the
  payload the header announces. ``info``: header ``{"ok": true, "serial", "fx", "fy", "cx", "cy",
  "width", "height", "depth_scale_m"}``, no payload. ``frame``: the info fields plus
  ``"timestamp"`` (s), ``"rgb_bytes"`` and ``"depth_bytes"``; payload = ``height*width*3`` uint8
  RGB then ``height*width`` uint16 raw depth (``depth_m = raw * depth_scale_m``), row-major.
  A refusal is a header ``{"ok": false, "error": "..."}`` with no payload.

Conventions as :class:`~sinref_app.drivers.interfaces.RGBDFrame`: depth aligned to colour, the
intrinsics are the colour camera's, in pixels.
"""

from __future__ import annotations

import json
import socket
import struct
import threading

import numpy as np

from sinref_app.drivers.interfaces import RGBDFrame
from sinref_app.errors import DeviceConnectionError, DeviceTimeoutError, ProtocolError
from sinref_app.geometry.camera import CameraIntrinsics

MAGIC = b"RGBD"
_LEN = struct.Struct("<I")
#: the largest header a client accepts (bytes): anything longer is not this protocol
MAX_HEADER = 1 << 16


def send_message(sock: socket.socket, header: dict, payload: bytes = b"") -> None:
    """Write one reply (magic, header length, JSON header, payload)."""
    h = json.dumps(header).encode()
    sock.sendall(MAGIC + _LEN.pack(len(h)) + h + payload)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(min(n - len(buf), 1 << 20))
        if not chunk:
            raise DeviceConnectionError("the RGB-D stream closed the connection")
        buf += chunk
    return bytes(buf)


def recv_message(sock: socket.socket) -> tuple[dict, bytes]:
    """Read one reply; returns (header, payload)."""
    head = _recv_exact(sock, 8)
    if head[:4] != MAGIC:
        raise ProtocolError(f"RGB-D stream reply starts with {head[:4]!r}, expected {MAGIC!r}")
    (n,) = _LEN.unpack(head[4:])
    if n > MAX_HEADER:
        raise ProtocolError(f"RGB-D stream header of {n} bytes is too long")
    try:
        header = json.loads(_recv_exact(sock, n))
    except ValueError as e:
        raise ProtocolError(f"RGB-D stream header is not JSON: {e}") from None
    size = int(header.get("rgb_bytes", 0)) + int(header.get("depth_bytes", 0))
    return header, _recv_exact(sock, size) if size else b""


def intrinsics_of(header: dict) -> CameraIntrinsics:
    return CameraIntrinsics(float(header["fx"]), float(header["fy"]), float(header["cx"]), float(header["cy"]),
                            int(header["width"]), int(header["height"]))


class StreamCamera:
    """:class:`~sinref_app.drivers.interfaces.RGBDCamera` reading frames from an RGB-D stream."""

    def __init__(self, host: str, port: int, *, timeout_s: float = 10.0) -> None:
        self.host, self.port, self.timeout_s = host, int(port), float(timeout_s)
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        info = self._request("info")
        self._serial = str(info.get("serial", f"stream-{host}:{port}"))
        self._intr = intrinsics_of(info)
        self._depth_scale_m = float(info["depth_scale_m"])
        self._started = False

    def _connect(self) -> socket.socket:
        try:
            s = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as e:
            raise DeviceConnectionError(f"cannot connect to the RGB-D stream at {self.host}:{self.port}: {e}") from e
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return s

    def _request(self, op: str) -> dict:
        with self._lock:
            if self._sock is None:
                self._sock = self._connect()
            try:
                self._sock.sendall(json.dumps({"op": op}).encode() + b"\n")
                header, payload = recv_message(self._sock)
            except socket.timeout:
                self._drop()
                raise DeviceTimeoutError(f"the RGB-D stream at {self.host}:{self.port} sent no {op} within"
                                         f" {self.timeout_s:.1f} s") from None
            except OSError as e:
                self._drop()
                raise DeviceConnectionError(f"RGB-D stream at {self.host}:{self.port}: {e}") from e
            except (DeviceConnectionError, ProtocolError):
                self._drop()
                raise
        if not header.get("ok", False):
            raise DeviceConnectionError(f"the RGB-D stream refused {op!r}: {header.get('error', 'no reason given')}")
        header["_payload"] = payload
        return header

    def _drop(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    @property
    def serial(self) -> str:
        return self._serial

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intr

    def start(self) -> None:
        self._started = True

    def stop(self) -> None:
        self._started = False

    def disconnect(self) -> None:
        with self._lock:
            self._drop()

    def get_frame(self, timeout_s: float = 2.0) -> RGBDFrame:
        if not self._started:
            raise DeviceConnectionError(f"camera {self.serial} is not started; call start() first")
        h = self._request("frame")
        w, hh = int(h["width"]), int(h["height"])
        payload = h["_payload"]
        nr, nd = int(h["rgb_bytes"]), int(h["depth_bytes"])
        if nr != w * hh * 3 or nd != w * hh * 2 or len(payload) != nr + nd:
            raise ProtocolError(f"RGB-D stream frame of {len(payload)} bytes does not fit {w}x{hh}")
        rgb = np.frombuffer(payload[:nr], np.uint8).reshape(hh, w, 3).copy()
        depth = np.frombuffer(payload[nr:], "<u2").reshape(hh, w).copy()
        return RGBDFrame(rgb, depth, float(h["depth_scale_m"]), intrinsics_of(h), float(h["timestamp"]), self._serial)


__all__ = ["MAGIC", "StreamCamera", "recv_message", "send_message"]
