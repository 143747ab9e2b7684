"""The whole operator workflow on the simulated cell through the window: connect, onboard an object,
"Grasp all" (confirmed through the injectable dialog answer), the object ends up in the bin."""

from __future__ import annotations


def test_connect_teach_grasp_all_puts_the_object_in_the_bin(qtbot, make_window, connect):
    url = "sim://ui-flow?objects=ycb:005&scale=0.5"
    win = make_window(url)
    session = connect(win)
    assert session.urls["robot"] == url
    objects = win.sections["objects"]
    name = next(iter(session.sim.cell.objects))
    objects.teach(name)  # the teach flow: staged on the board, the camera over it, annotated, saved
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=120_000)
    assert objects.names() == [name], [t for _, t in win.log_lines][-5:]
    asked = []
    win.ctl.asker = lambda title, text: asked.append(title) or True
    grasp = win.sections["grasp"]
    win.show_section("grasp")
    grasp.grasp_btn.click()
    assert asked == ["Grasp all"]  # the confirmation dialog came first
    qtbot.waitUntil(lambda: not win.ctl.runner.busy, timeout=180_000)
    rep = grasp.last_report
    assert rep is not None, [t for _, t in win.log_lines][-5:]
    assert [o.outcome for o in rep.objects] == ["placed"], rep.to_json()
    assert session.sim.in_bin(name)  # scoring with the simulator's truth
    assert grasp.result_table.rowCount() == 1 and grasp.result_table.item(0, 1).text() == "placed"
    assert grasp.tally.text().startswith("1 of 1 placed")
    assert any(level == "safety" and "confirmed with the job" in t for level, t in win.log_lines)
