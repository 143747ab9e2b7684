"""Shared logic for DH-Robotics grippers (Modbus-RTU and legacy CAN): unit mapping and waiting.

DH reports grip state 0 moving, 1 arrived (no object), 2 object caught, 3 object dropped, and
init state 0 not initialised, 1 initialised, 2 initialising.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sinref_app.drivers.interfaces import GripperStatus, GripState
from sinref_app.errors import DeviceFaultError, DeviceTimeoutError, ObjectDroppedError

GRIP_STATES = {0: GripState.MOVING, 1: GripState.ARRIVED, 2: GripState.OBJECT_CAUGHT, 3: GripState.OBJECT_DROPPED}


def grip_state(code: int) -> GripState:
    from sinref_app.errors import ProtocolError

    try:
        return GRIP_STATES[code]
    except KeyError:
        raise ProtocolError(f"gripper reported unknown grip state {code} (expected 0-3)") from None


def fraction_to_percent(value: float, lo: int, hi: int, what: str) -> int:
    """Map a fraction in [0, 1] to an integer percent, refusing values outside ``[lo, hi]`` %.

    Never clamps silently: a force of 0.1 on a gripper whose minimum is 20 % is an error.
    """
    pct = int(round(value * 100))
    if not lo <= pct <= hi:
        raise ValueError(f"{what} {value:g} is {pct} %, outside the gripper's range {lo}-{hi} %")
    return pct


def check_fraction(value: float, what: str) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{what} must be in [0, 1], got {value}")


def wait_for_grip(read: Callable[[], GripperStatus], target: float, timeout_s: float, tol: float,
                  poll_s: float = 0.01, settle_s: float = 0.3) -> GripperStatus:
    """Poll until the fingers stop at ``target`` or on an object; raise on timeout or dropped object.

    Right after a new target the device may still report the *previous* "arrived" state for a
    cycle, so "arrived" only counts when the position is within ``tol`` of the target (or stays
    off target for longer than ``settle_s``, which means the target was not taken).
    """
    t0 = time.monotonic()
    off_since: float | None = None
    while True:
        st = read()
        if st.state is GripState.OBJECT_DROPPED:
            raise ObjectDroppedError("gripper reports 'object dropped': the part slipped out; check the grasp and the part")
        if st.state is GripState.OBJECT_CAUGHT:
            return st
        if st.state is GripState.ARRIVED:
            if abs(st.position - target) <= tol:
                return st
            off_since = off_since or time.monotonic()
            if time.monotonic() - off_since > settle_s:
                raise DeviceFaultError(
                    f"gripper stopped at {st.position:.3f} instead of {target:.3f} without reporting an object;"
                    " re-initialise it (fingertips changed?)"
                )
        else:
            off_since = None
        if time.monotonic() - t0 > timeout_s:
            raise DeviceTimeoutError(f"gripper did not reach {target:.3f} within {timeout_s:.1f} s (at {st.position:.3f})")
        time.sleep(poll_s)


def wait_for_init(read_init: Callable[[], int], timeout_s: float, poll_s: float = 0.02) -> None:
    t0 = time.monotonic()
    while True:
        if read_init() == 1:
            return
        if time.monotonic() - t0 > timeout_s:
            raise DeviceTimeoutError(
                f"gripper did not finish initialising within {timeout_s:.1f} s; check that the fingers can move freely"
            )
        time.sleep(poll_s)


def require_initialized(initialized: bool) -> None:
    if not initialized:
        raise DeviceFaultError("gripper is not initialised; run `sinref device gripper URL init` first")
