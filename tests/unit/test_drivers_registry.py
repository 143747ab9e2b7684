"""URL registry: parsing, kinds and refusals (no devices needed)."""

from __future__ import annotations

import pytest

from sinref_app.drivers import registry
from sinref_app.drivers.registry import DeviceUrlError


def test_parse_url_variants():
    u = registry.parse_url("dh-modbus:///dev/ttyUSB0?baud=115200&id=1")
    assert (u.scheme, u.location, u.query) == ("dh-modbus", "/dev/ttyUSB0", {"baud": "115200", "id": "1"})
    assert u.get_int("baud", 0) == 115200 and u.get_int("missing", 7) == 7
    u = registry.parse_url("dh-modbus://socket://127.0.0.1:5020?id=2")
    assert u.location == "socket://127.0.0.1:5020" and u.get_int("id", 1) == 2
    assert registry.parse_url("hses://192.168.255.1").host_port(10040) == ("192.168.255.1", 10040)
    assert registry.parse_url("hses://10.0.0.2:10050").host_port(10040) == ("10.0.0.2", 10050)


def test_kinds():
    assert registry.device_kinds("sim://") == ("camera", "robot", "gripper")
    assert registry.device_kinds("hses://h") == ("robot",)
    assert registry.device_kinds("dh-can://can0") == ("gripper",)
    assert registry.device_kinds("realsense://123") == ("camera",)


@pytest.mark.parametrize("call, url, msg", [
    (registry.open_robot, "dh-can://can0", "not a robot URL"),
    (registry.open_gripper, "hses://h", "not a gripper URL"),
    (registry.open_camera, "ur://h", "not a camera URL"),
    (registry.open_robot, "hses://h?pulses_per_rad=1,2", "needs 6 values"),
    (registry.open_gripper, "dh-modbus-tcp://h", "missing :PORT"),
    (registry.open_gripper, "dh-modbus-tcp://h:x1", "not a number"),
    (registry.open_gripper, "dh-modbus-tcp://h:5?id=one", "not an integer"),
    (registry.open_robot, "/dev/ttyUSB0", "not a device URL"),
])
def test_bad_urls_are_refused(call, url, msg):
    with pytest.raises(DeviceUrlError, match=msg):
        call(url)


def test_unknown_scheme():
    with pytest.raises(DeviceUrlError, match="unknown device scheme"):
        registry.device_kinds("kuka://h")
