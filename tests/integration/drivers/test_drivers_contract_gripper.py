"""Gripper contract over DH Modbus-RTU (TCP and pyserial socket://), DH legacy CAN (virtual bus), sim://."""

from __future__ import annotations

import pytest

from sinref_app.drivers.interfaces import Gripper, GripperStatus, GripState


def test_gripper_satisfies_protocol(gripper_and_emu):
    g, _ = gripper_and_emu
    assert isinstance(g, Gripper)
    st = g.status()
    assert isinstance(st, GripperStatus) and isinstance(st.state, GripState)
    assert -1e-6 <= st.position <= 1.0 + 1e-6


def test_initialize_open_close_move(gripper_and_emu):
    g, _ = gripper_and_emu
    g.initialize(timeout_s=5)
    assert g.status().initialized
    st = g.close(0.5, 1.0, timeout_s=5)
    assert st.state in (GripState.ARRIVED, GripState.OBJECT_CAUGHT)
    assert st.position < 0.05
    st = g.open(1.0, timeout_s=5)
    assert st.state is GripState.ARRIVED and st.position > 0.95
    st = g.move_to(0.5, 0.4, 1.0, timeout_s=5)
    assert abs(st.position - 0.5) < 0.02
    if st.position_mm is not None:
        assert st.position_mm == pytest.approx(st.position * 80.0, abs=0.5)


def test_out_of_range_arguments_are_refused_not_clamped(gripper_and_emu):
    g, _ = gripper_and_emu
    g.initialize(timeout_s=5)
    before = g.status().position
    with pytest.raises(ValueError):
        g.move_to(1.5)
    with pytest.raises(ValueError):
        g.close(force=1.5)
    with pytest.raises(ValueError):
        g.open(speed=-0.1)
    assert g.status().position == pytest.approx(before, abs=0.01)


def test_object_caught(gripper_and_emu):
    g, emu = gripper_and_emu
    if emu is None:
        # sim:// catches objects by physics only; tests/integration/test_sim_cell.py grasps and lifts a
        # real box there. Hardware: needs an operator to hold a part between the fingers.
        pytest.skip("placing an object between the fingers needs the emulator's test controls")
    g.initialize(timeout_s=5)
    emu.place_object(0.4)
    st = g.close(0.5, 1.0, timeout_s=5)
    assert st.state is GripState.OBJECT_CAUGHT
    assert st.position == pytest.approx(0.4, abs=0.02)
