"""Live and plan preview on the simulated cell: an object taught with "Teach on board" (the teach
flow: staged on the board, camera over it, the annotator's proposal), found on demand with its pose
drawn, continuous mode re-finding, and the grasp plan preview listing it."""

from __future__ import annotations

from PySide6.QtCore import Qt


def test_teach_then_live_find_continuous_and_plan_preview(qtbot, make_window, connect):
    url = "sim://ui-live?objects=ycb:005&scale=0.5"
    win = make_window(url)
    session = connect(win)
    objects = win.sections["objects"]
    from sinref_app.drivers.registry import scene_for

    name = scene_for(session.requested_urls).object_names()[0]
    objects.ask_name = lambda title, default: default
    objects.simulated_operator = True  # the harness's stand-in annotates (a person would, in the widget)
    qtbot.keyClick(win, Qt.Key.Key_T, Qt.KeyboardModifier.ControlModifier)  # Teach on board
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=60_000)
    assert objects.names() == [name], win.log_lines[-4:]
    assert any(level == "warn" and "STAND-IN" in t for level, t in win.log_lines)  # named, not silent

    live = win.sections["live"]
    win.show_section("live")
    qtbot.keyClick(win, Qt.Key.Key_F, Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=60_000)
    assert live.last_report is not None, win.log_lines[-4:]
    assert [o.name for o in live.last_report.accepted] == [name]
    assert (live.last_overlay != live.last_report.rgb).any()  # the pose overlay was drawn
    assert live.table.item(0, 1).text() == "accepted"
    first = live.last_report
    live.continuous.setChecked(True)  # finds again and again on the worker until unticked
    qtbot.waitUntil(lambda: live.last_report is not first, timeout=60_000)
    win.stop()  # STOP also ends continuous mode
    assert not live.continuous.isChecked()
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=60_000)
    win.ctl.acknowledge()

    grasp = win.sections["grasp"]
    win.show_section("grasp")
    qtbot.keyClick(win, Qt.Key.Key_P, Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=60_000)
    assert grasp.last_plans is not None, win.log_lines[-4:]
    # one row per plan (a plan exists for each accepted pose of this find; whether this second find
    # accepts the pose is the estimator's business, the Live check above already saw it accepted)
    assert {p.name for p in grasp.last_plans} <= {name}
    assert grasp.plan_table.rowCount() == len(grasp.last_plans)
    assert grasp.image.image is not None
    # "Grasp all" declined in its dialog: no job, nothing moves
    win.ctl.asker = lambda title, text: False
    before = session.T_flange2base()
    grasp.grasp_btn.click()
    assert not win.ctl.runner.busy and grasp.last_report is None
    assert (session.T_flange2base() == before).all()
    assert any("declined by the operator" in t for _, t in win.log_lines)
