"""'Teach on board' in the window: a person annotates; the truth-driven simulated operator only
where a harness asks for it, and then named as a stand-in (issue 37)."""

from __future__ import annotations

import threading
from types import SimpleNamespace as NS


def test_teach_opens_the_annotator_for_a_person(qtbot, make_window, monkeypatch):
    win = make_window()
    objs = win.sections["objects"]
    win.ctl.session = NS(requested_urls={"robot": "hses://10.0.0.2"}, stopped=threading.Event(),
                         robot=NS(fault=None))
    win.sections["devices"].timer.stop()
    opened, jobs = [], []
    monkeypatch.setattr(objs, "_annotate", lambda name, replace: opened.append(name))
    monkeypatch.setattr(win.ctl, "run_job", lambda *a, **k: jobs.append(a[0]))
    try:
        objs.teach("box")
        assert opened == ["box"] and jobs == []  # the widget, not a teach job with a stand-in
        objs.simulated_operator = True  # a harness's switch: no simulated cell here, still the person
        objs.teach("box2")
        assert opened == ["box", "box2"] and jobs == []
    finally:
        win.ctl.session = None


def test_the_stand_in_is_named_in_the_log(qtbot, make_window, monkeypatch):
    import sinref_app.ui.objects_section as osec

    win = make_window()
    objs = win.sections["objects"]
    win.ctl.session = NS(requested_urls={"robot": "sim://x"}, stopped=threading.Event(), robot=NS(fault=None))
    win.sections["devices"].timer.stop()
    monkeypatch.setattr(osec, "_staging", lambda session: object())
    jobs = []
    monkeypatch.setattr(win.ctl, "run_job", lambda name, fn, **k: jobs.append(name))
    objs.teach_operator = NS(stand_in="presses from the simulated operator", __call__=lambda s: 0)
    try:
        objs.teach("box")
        assert jobs == ["teach box"]
        assert any(level == "warn" and "STAND-IN" in t and "simulated operator" in t for level, t in win.log_lines)
    finally:
        win.ctl.session = None
