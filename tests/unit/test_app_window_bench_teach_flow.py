"""``sinref bench annotate --teach-flow``'s summary: the numbers issue 37's "done when" names."""

from __future__ import annotations

from sinref_app.bench.annotate import TeachFlowRun, summarise_teach_flow


def test_the_summary_counts_presses_border_contact_and_failures():
    runs = [TeachFlowRun("a", 0, presses=2, looks=1, within=True),
            TeachFlowRun("b", 0, presses=4, looks=2, border_px=3, within=True),
            TeachFlowRun("c", 0, presses=9, corners_out=1),
            TeachFlowRun("d", 0, ok=False, reason="board not visible", presses=99)]
    s = summarise_teach_flow(runs)
    assert s == {"runs": 4, "failed": 1, "presses_median": 4.0, "presses_max": 9, "on_border": 2,
                 "looked_again": 1, "within_tolerance": 2}
