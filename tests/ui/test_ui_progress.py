"""Forward progress: one job bar per run with named stages, never moving back, with an estimate of
what remains (issue 37). The grasp-all flow restarts its scale for each round (0 -> 0.5 -> 0 ...)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from sinref_app.app.job_progress import MonotoneProgress, format_duration, stage_of


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_restarting_sequence_never_moves_the_bar_back_and_still_reaches_the_end():
    clock = FakeClock()
    p = MonotoneProgress(clock)
    raw = [(0.0, "find (0/1 done)"), (0.5, "pick a (attempt 1)"), (0.0, "find (0/1 done)"),
           (0.5, "pick a (attempt 2)"), (1.0, "grasp all: 1/1 placed")]
    shown = []
    for f, m in raw:
        clock.t += 2.0
        shown.append(p.update(f, m).fraction)
    assert shown == sorted(shown) and shown[-1] == 1.0
    assert shown[3] > shown[1]  # the retry's pick shows progress beyond the first pick
    assert p.stages == ["find", "pick a", "find", "pick a", "grasp all"]
    assert p.view().stage_index == 5


@pytest.mark.parametrize("seed", range(5))
def test_any_callback_sequence_is_monotone_and_bounded(seed):
    rng = np.random.default_rng(seed)
    p = MonotoneProgress(FakeClock())
    values = list(rng.uniform(-0.5, 1.5, 200)) + [float("nan"), float("inf"), -float("inf"), None]
    rng.shuffle(values)
    last = 0.0
    for v in values:
        f = p.update(v, "step").fraction
        assert last <= f <= 1.0
        last = f
    assert p.finish().fraction == 1.0 and p.finish().remaining_s == 0.0


def test_the_estimate_of_what_remains_follows_the_elapsed_time():
    clock = FakeClock()
    p = MonotoneProgress(clock)
    assert p.update(0.0, "find").remaining_s is None  # nothing to extrapolate from yet
    clock.t += 10.0
    v = p.update(0.25, "pick")
    assert v.remaining_s == pytest.approx(30.0)  # 10 s for a quarter: 30 s for the rest
    assert "about 30 s left" in v.text("grasp all") and "25 %" in v.text("grasp all")
    assert format_duration(125.2) == "2 min 06 s"
    assert stage_of("find: camera to the find view") == "find"


#: what the grasp-all flow reports for two objects when the first pick of ``a`` catches nothing and
#: is retried (recorded from ``run_grasp_all``: each round restarts at the objects done so far)
GRASP_ALL_REPORTS = [
    (0.0, "find (0/2 done)"), (0.0, "look again at a (low score 0.41)"), (0.25, "pick a (attempt 1)"),
    (0.0, "find (0/2 done), view 1"), (0.25, "pick a (attempt 2)"), (0.5, "find (1/2 done)"),
    (0.75, "pick b (attempt 1)"), (1.0, "grasp all: 2/2 placed"),
]


def test_the_job_bar_is_monotone_over_a_whole_grasp_all(qtbot, make_window):
    win = make_window()
    clock = FakeClock()
    win.ctl.runner.clock = clock
    raw, bar, labels = [], [], []

    def job(state):
        def progress(f, m):
            raw.append(f)
            clock.t += 1.0
            state.progress(f, m)

        for f, m in GRASP_ALL_REPORTS:  # the flow's own reports, in its order, from the worker
            progress(f, m)
        return "report"

    busy = []
    win.ctl.runner.progress.connect(lambda f, m: (bar.append(win.job_bar.value()), labels.append(win.job_label.text()),
                                                  busy.append(win.job_bar.maximum() == 0)))
    got, failed = [], []
    win.ctl.run_job("grasp all", job, on_done=got.append, on_error=failed.append)
    qtbot.waitUntil(lambda: bool(got or failed), timeout=10_000)
    assert not failed, failed
    assert any(b < a for a, b in zip(raw, raw[1:])), raw  # the flow's own reports do go back ...
    assert bar == sorted(bar) and len(bar) == len(raw), (raw, bar)  # ... the window's bar never does
    assert win.job_bar.value() == 1000 and win.job_bar.maximum() == 1000
    assert busy[0] and not busy[-1]  # the first find (at 0) shows a busy bar, not an empty one
    assert any("stage" in t and "pick a" in t for t in labels)
    assert any("left" in t for t in labels)  # an estimate of what remains
    grasp = win.sections["grasp"]
    pct = [int(grasp.progress_list.item(i).text().split("%")[0]) for i in range(grasp.progress_list.count())]
    assert pct == sorted(pct) and pct[-1] == 100, pct
