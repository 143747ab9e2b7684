"""Pick a device backend from a URL; backend modules (and vendor SDKs) are imported lazily.

=====================================================  ======================================
URL                                                    backend
=====================================================  ======================================
``sim://[NAME]``                                       simulated cell (camera, robot, gripper)
``realsense://[SERIAL]``                               Intel RealSense (L515), extra ``[realsense]``
``replay:///path/to/bop/scene``                        recorded RGB-D frames (BOP scene folder)
``rgbd-stream://HOST:PORT``                            RGB-D frames over a local TCP stream
                                                       (:mod:`~sinref_app.drivers.rgbd_stream`)
``hses://HOST[:PORT]?pulses_per_rad=a,b,c,d,e,f``      Yaskawa MOTOMAN via HSES (UDP 10040);
                                                       ``axes=7`` (SIA / the sim stand-in),
                                                       ``tol_mm``, ``tol_deg``, ``joint_tol_deg``: arrival tolerances
``ur://HOST``                                          Universal Robots via ur-rtde, extra ``[ur]``
``dh-modbus:///dev/ttyUSB0?baud=115200&id=1``          DH gripper, Modbus-RTU on a serial port
``dh-modbus://socket://HOST:PORT?id=1``                … on any pyserial URL
``dh-modbus-tcp://HOST:PORT?id=1``                     … Modbus TCP (MBAP; a gateway / TCP server)
``dh-modbus-tcp://HOST:PORT?id=1&framing=rtu``         … RTU frames over raw TCP (serial server)
``dh-can://can0?id=1&interface=socketcan&bitrate=…``   DH gripper, legacy CAN frames (python-can)
=====================================================  ======================================

Common query options: ``timeout`` (seconds per reply). Every ``open_*`` raises
:class:`DeviceUrlError` for a URL that names no backend of that kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from urllib.parse import parse_qs

from sinref_app.errors import DriverError

CAMERA_SCHEMES = ("sim", "realsense", "replay", "rgbd-stream")
ROBOT_SCHEMES = ("sim", "hses", "ur")
GRIPPER_SCHEMES = ("sim", "dh-modbus", "dh-modbus-tcp", "dh-can")
#: the longest reply timeout a URL may ask for (seconds): longer is a typo, and a "nan" or "1e308"
#: would wait forever (or overflow the socket's timeval)
MAX_TIMEOUT_S = 60.0


class DeviceUrlError(DriverError):
    """A device URL is malformed or names no backend of the requested kind."""


@dataclass(frozen=True)
class DeviceUrl:
    scheme: str
    location: str  # everything between "scheme://" and "?"
    query: dict[str, str]
    raw: str

    def host_port(self, default_port: int | None = None) -> tuple[str, int]:
        loc = self.location.rstrip("/")
        host, sep, port = loc.rpartition(":")
        if not sep:
            host, port = loc, ""
        if not host:
            raise DeviceUrlError(f"{self.raw}: missing host")
        if not port:
            if default_port is None:
                raise DeviceUrlError(f"{self.raw}: missing :PORT")
            return host, default_port
        try:
            return host, int(port)
        except ValueError:
            raise DeviceUrlError(f"{self.raw}: port {port!r} is not a number") from None

    def get_float(self, key: str, default: float) -> float:
        """A finite, non-negative number; ``timeout`` (seconds) also in (0, MAX_TIMEOUT_S]."""
        try:
            v = float(self.query.get(key, default))
        except ValueError:
            raise DeviceUrlError(f"{self.raw}: {key}={self.query[key]!r} is not a number") from None
        if not math.isfinite(v) or v < 0:
            raise DeviceUrlError(f"{self.raw}: {key}={self.query.get(key)!r} must be a finite, non-negative number")
        if key == "timeout" and not 0 < v <= MAX_TIMEOUT_S:
            raise DeviceUrlError(f"{self.raw}: timeout={self.query.get(key)!r} must lie in (0, {MAX_TIMEOUT_S:g}] seconds")
        return v

    def get_int(self, key: str, default: int) -> int:
        v = self.query.get(key)
        if v is None:
            return default
        try:
            return int(v, 0) if v.lower().startswith("0x") else int(v)
        except ValueError:
            raise DeviceUrlError(f"{self.raw}: {key}={v!r} is not an integer") from None


def parse_url(url: str) -> DeviceUrl:
    scheme, sep, rest = url.partition("://")
    if not sep or not scheme:
        raise DeviceUrlError(f"{url!r} is not a device URL (expected e.g. sim://, hses://HOST, dh-modbus:///dev/ttyUSB0)")
    location, _, q = rest.partition("?")
    query = {k: v[-1] for k, v in parse_qs(q, keep_blank_values=True).items()}
    return DeviceUrl(scheme.lower(), location, query, url)


def device_kinds(url: str) -> tuple[str, ...]:
    """Which of "camera", "robot", "gripper" a URL can open."""
    s = parse_url(url).scheme
    kinds = tuple(k for k, schemes in (("camera", CAMERA_SCHEMES), ("robot", ROBOT_SCHEMES),
                                       ("gripper", GRIPPER_SCHEMES)) if s in schemes)
    if not kinds:
        raise DeviceUrlError(f"unknown device scheme {s!r} in {url!r}; known: "
                             + ", ".join(sorted(set(CAMERA_SCHEMES + ROBOT_SCHEMES + GRIPPER_SCHEMES))))
    return kinds


def _wrong_kind(u: DeviceUrl, kind: str, schemes: tuple[str, ...]) -> DeviceUrlError:
    return DeviceUrlError(f"{u.raw!r} is not a {kind} URL; {kind} schemes: " + ", ".join(f"{s}://" for s in schemes))


def _sim(module: str = ""):
    """``sinref_app.drivers.sim`` (or its submodule ``module``), or a typed error in a build without it."""
    import importlib

    try:
        return importlib.import_module("sinref_app.drivers.sim" + (f".{module}" if module else ""))
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("sinref_app.drivers.sim"):
            raise DeviceUrlError("the simulated cell (sinref_app.drivers.sim) is not installed in this build") from e
        raise


def open_camera(url: str):
    """An :class:`~sinref_app.drivers.interfaces.RGBDCamera` for ``url``."""
    u = parse_url(url)
    if u.scheme == "sim":
        return _sim().open_camera(url)
    if u.scheme == "realsense":
        from sinref_app.drivers.realsense import RealSenseCamera

        return RealSenseCamera(u.location.strip("/"))
    if u.scheme == "replay":
        from sinref_app.drivers.replay import ReplayCamera

        if not u.location:
            raise DeviceUrlError(f"{url}: missing folder, e.g. replay:///data/bop/lmo/test/000002")
        return ReplayCamera(u.location, loop=u.query.get("loop", "1") not in ("0", "false", "no"))
    if u.scheme == "rgbd-stream":
        from sinref_app.drivers.rgbd_stream import StreamCamera

        host, port = u.host_port()
        return StreamCamera(host, port, timeout_s=u.get_float("timeout", 10.0))
    raise _wrong_kind(u, "camera", CAMERA_SCHEMES)


def open_robot(url: str):
    """A :class:`~sinref_app.drivers.interfaces.Robot` for ``url`` (wrap it in ``SafeRobot`` to move)."""
    u = parse_url(url)
    if u.scheme == "sim":
        return _sim().open_robot(url)
    if u.scheme == "hses":
        from sinref_app.drivers.hses import DEFAULT_PORT, HsesRobot

        host, port = u.host_port(DEFAULT_PORT)
        axes = u.get_int("axes", 6)
        if not 1 <= axes <= 8:
            raise DeviceUrlError(f"{url}: axes={axes} must lie in 1-8 (an HSES robot group)")
        ppr = None
        if "pulses_per_rad" in u.query:
            try:
                ppr = [float(v) for v in u.query["pulses_per_rad"].split(",")]
            except ValueError:
                raise DeviceUrlError(f"{url}: pulses_per_rad must be {axes} comma-separated numbers") from None
            if len(ppr) != axes or not all(math.isfinite(v) and v > 0 for v in ppr):
                raise DeviceUrlError(f"{url}: pulses_per_rad needs {axes} values, all positive, got {len(ppr)}")
        kw = {}
        if "tol_mm" in u.query:
            kw["position_tol_m"] = u.get_float("tol_mm", 1.0) * 1e-3
        if "tol_deg" in u.query:
            kw["angle_tol_rad"] = math.radians(u.get_float("tol_deg", 0.2))
        if "joint_tol_deg" in u.query:
            kw["joint_tol_rad"] = math.radians(u.get_float("joint_tol_deg", 0.01))
        return HsesRobot(host, port, timeout_s=u.get_float("timeout", 0.5), retries=u.get_int("retries", 2),
                         pulses_per_rad=ppr, axes=axes, **kw)
    if u.scheme == "ur":
        from sinref_app.drivers.ur import UrRobot

        host, _ = u.host_port(30004)
        return UrRobot(host)
    raise _wrong_kind(u, "robot", ROBOT_SCHEMES)


def open_gripper(url: str):
    """A :class:`~sinref_app.drivers.interfaces.Gripper` for ``url``."""
    u = parse_url(url)
    if u.scheme == "sim":
        return _sim().open_gripper(url)
    verify = u.query.get("verify", "1") not in ("0", "false", "no")
    if u.scheme == "dh-modbus":
        from sinref_app.drivers.dh_modbus import DhModbusGripper

        if not u.location:
            raise DeviceUrlError(f"{url}: missing serial port, e.g. dh-modbus:///dev/ttyUSB0?baud=115200&id=1")
        return DhModbusGripper.serial(u.location, baudrate=u.get_int("baud", 115200), device_id=u.get_int("id", 1),
                                      timeout_s=u.get_float("timeout", 0.5), verify_speed_register=verify)
    if u.scheme == "dh-modbus-tcp":
        from sinref_app.drivers.dh_modbus import DhModbusGripper

        from sinref_app.drivers.dh_modbus import TCP_FRAMINGS

        host, port = u.host_port()
        framing = u.query.get("framing", "tcp").lower()
        if framing not in TCP_FRAMINGS:
            raise DeviceUrlError(f"{url}: framing={framing!r} is not one of "
                                 + ", ".join(f"{k} ({v})" for k, v in TCP_FRAMINGS.items()))
        return DhModbusGripper.tcp(host, port, device_id=u.get_int("id", 1), timeout_s=u.get_float("timeout", 0.5),
                                   framing=framing, verify_speed_register=verify)
    if u.scheme == "dh-can":
        from sinref_app.drivers.dh_can import DhCanGripper

        channel = u.location.strip("/")
        if not channel:
            raise DeviceUrlError(f"{url}: missing CAN channel, e.g. dh-can://can0?id=1")
        return DhCanGripper.connect(channel, node_id=u.get_int("id", 1), interface=u.query.get("interface", "socketcan"),
                                    bitrate=u.get_int("bitrate", 500_000), timeout_s=u.get_float("timeout", 0.3))
    raise _wrong_kind(u, "gripper", GRIPPER_SCHEMES)


def disconnect(device) -> None:
    """Release a device opened here (no-op for backends without a connection)."""
    for name in ("disconnect", "shutdown"):
        fn = getattr(device, name, None)
        if callable(fn):
            fn()
            return


@dataclass(frozen=True)
class ResolvedCell:
    """The device URLs a cell is opened with, and what its provider knows about it.

    For ``sim://`` the simulated cell runs as its own process (:mod:`sinref_app.drivers.sim.process`)
    and ``urls`` are the real protocols it serves (``hses://``, ``dh-modbus-tcp://``,
    ``rgbd-stream://``); ``facts`` and ``arm_model`` come from its control channel. At a real cell
    the URLs are the ones given, ``facts`` and ``arm_model`` are None.
    """

    urls: dict
    requested: dict
    facts: object | None = None  # interfaces.CellFacts
    arm_model: object | None = None  # interfaces.ArmModel


def cell_has_provider(robot_url: str) -> bool:
    """Whether the cell behind this robot URL knows its own facts (the simulated cell does; a real
    cell's come from calibration files and the caller's limits)."""
    return parse_url(robot_url).scheme == "sim"


def check_cell_urls(camera_url: str, robot_url: str, gripper_url: str) -> None:
    """Refuse a combination of URLs that cannot be one cell (before anything is opened)."""
    from sinref_app.errors import SafetyViolation

    for url in (camera_url, robot_url, gripper_url):
        parse_url(url)
    if robot_url.startswith("sim://") and camera_url.startswith("sim://") and camera_url != robot_url:
        # the wrist camera must be the simulated arm's camera
        raise SafetyViolation(f"the simulated camera {camera_url!r} must belong to the simulated robot {robot_url!r}")


def resolve_cell(camera_url: str, robot_url: str, gripper_url: str) -> ResolvedCell:
    """Resolve the three device URLs of a cell (see :class:`ResolvedCell`)."""
    requested = {"camera": camera_url, "robot": robot_url, "gripper": gripper_url}
    check_cell_urls(camera_url, robot_url, gripper_url)
    if not cell_has_provider(robot_url):
        return ResolvedCell(dict(requested), requested)
    from sinref_app.drivers.interfaces import CellFacts

    process = _sim("process").cell_process(robot_url)
    urls = {k: (process.urls[k] if parse_url(u).scheme == "sim" else u) for k, u in requested.items()}
    f = process.scene.facts()
    facts = CellFacts(T_cam2flange=f["T_cam2flange"], T_tcp2flange=f["T_tcp2flange"],
                      finger_axis_tcp=f["finger_axis_tcp"], find_view=f["find_view"],
                      extra_views=tuple(f["extra_views"]), bin_drop=f["bin_drop"], limits=f["limits"],
                      stand_in=f.get("stand_in", ""))
    return ResolvedCell(urls, requested, facts, process.scene)


def scene_for(requested_urls: dict):
    """The scene control (:class:`~sinref_app.drivers.sim.process.RemoteScene`) of the simulated cell
    behind these requested URLs, or None at a real cell. Harnesses only: staging objects, trial
    scenes, ground truth."""
    robot_url = requested_urls.get("robot", "")
    if not robot_url or not cell_has_provider(robot_url):
        return None
    p = _sim("process").find_cell_process(robot_url)
    return None if p is None else p.scene
