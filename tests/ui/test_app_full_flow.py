"""The whole operator workflow on the simulated cell through the window: connect, onboard an object
with the annotator widget (the simulated operator presses its keys), "Grasp all" (confirmed through
the injectable dialog answer), the object ends up in the bin.

Ground truth only drives the simulated operator and scores the result (``in_bin``)."""

from __future__ import annotations

from PySide6.QtCore import Qt


def test_connect_annotate_grasp_all_puts_the_object_in_the_bin(qtbot, make_window, connect):
    from sinref_app.annotation.nudges import binding_for
    from sinref_app.annotation.sim_operator import operator_for_scene
    from sinref_app.drivers.registry import scene_for
    from sinref_app.ui.annotator_widget import qt_key_for

    url = "sim://ui-flow?objects=ycb:010&board=1&scale=0.5&seed=3"  # the grasp flow's own pick scenario
    win = make_window(url)
    session = connect(win)
    assert session.requested_urls["robot"] == url
    assert session.urls["robot"].startswith("hses://")  # the window drives the arm over HSES
    scene = scene_for(session.requested_urls)  # the harness's control channel: staging and truth
    objects = win.sections["objects"]
    objects.annotator_preview = False  # the Open3D preview is the annotator's own test
    name = scene.object_names()[0]
    win.show_section("objects")
    objects.ask_name = lambda title, default: default  # the operator accepts the proposed name
    qtbot.keyClick(win, Qt.Key.Key_N, Qt.KeyboardModifier.ControlModifier)  # Annotate frame
    qtbot.waitUntil(lambda: objects.annotator is not None or not win.ctl.runner.busy, timeout=60_000)
    assert objects.annotator is not None, win.log_lines[-5:]
    widget = objects.annotator
    assert widget.session is not None, widget.status.text()

    def press(_session, action):
        key, coarse = binding_for(action)
        qtbot.keyClick(widget, qt_key_for(key),
                       Qt.KeyboardModifier.ShiftModifier if coarse else Qt.KeyboardModifier.NoModifier)

    op = operator_for_scene(scene, name, press=press)
    op(widget.session)
    assert op.box_error(widget.session.box).within()
    qtbot.keyClick(widget, Qt.Key.Key_S, Qt.KeyboardModifier.ControlModifier)  # Save
    qtbot.waitUntil(lambda: objects.annotator is None and not win.ctl.runner.busy, timeout=60_000)
    assert objects.names() == [name], [t for _, t in win.log_lines][-5:]
    assert not scene.in_bin(name)
    scene.rearrange([name], seed=1)  # scene set-up: the part arrives elsewhere, turned

    grasp = win.sections["grasp"]
    win.show_section("grasp")
    assert grasp.planner.currentText() == "pose"  # the default planner
    asked = []
    win.ctl.asker = lambda title, text: asked.append(title) or True
    bar = []  # the job bar after each of the flow's own progress reports
    win.ctl.runner.progress.connect(lambda f, m: bar.append(win.job_bar.value()))
    grasp.grasp_btn.click()
    assert asked == ["Grasp all"]  # the confirmation dialog came first, and only it
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=180_000)
    rep = grasp.last_report
    assert rep is not None, [t for _, t in win.log_lines][-5:]
    assert [o.outcome for o in rep.objects] == ["placed"], rep.to_json()
    assert scene.in_bin(name)  # scoring with the simulator's truth
    assert grasp.result_table.rowCount() == 1 and grasp.result_table.item(0, 1).text() == "placed"
    assert grasp.tally.text().startswith("1 of 1 placed")
    assert bar and bar == sorted(bar) and win.job_bar.value() == 1000  # forward only, over the whole run
    assert any(level == "safety" and "confirmed with the job" in t for level, t in win.log_lines)
