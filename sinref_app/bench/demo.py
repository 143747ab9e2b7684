"""The headless end-to-end job: teach every object from one annotated view, then grasp them all.

``run_demo(out, cell_url)`` composes the flows the window runs, on a cell opened by URL:

1. **teach** (:func:`sinref_app.app.teach.teach_object`): each object on the board, one frame,
   the annotator with its operator (the simulated operator on ``sim://``), a reference record
   written atomically to ``OUT/references/<name>``;
2. **re-arrange** (simulated cell only, scene set-up by the sim driver): the parts are put down
   elsewhere, as parts arriving on a tray between teaching and production;
3. **grasp all** (:func:`sinref_app.app.grasp_all.run_grasp_all`): find (proposals,
   identification, poses, the transform chain and its confidence gate), plan (the pose-conditioned
   planner by default here, the one that did better in the sim trials; ``planner="paper"`` for the
   paper's strategy, the default of ``sinref grasp-all``), pick into the bin, re-find after every pick.

No ground truth is used anywhere in the loop; ``report.json`` lists what still stands in for
hardware (``stand_ins``) and every safety event. Every motion goes through the SafeRobot.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sinref_app.app.estimators import DEFAULT_ESTIMATOR
from sinref_app.app.job_progress import MonotoneProgress
from sinref_app.errors import SinrefError
from sinref_app.ui.overlays import draw_find_report

DEFAULT_CELL = "sim://demo?objects=ycb:010,lm:6,ycb:006&board=1"


@dataclass
class DemoReport:
    taught: dict[str, dict] = field(default_factory=dict)
    grasp: dict = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    stand_ins: list[str] = field(default_factory=list)
    safety_events: list[str] = field(default_factory=list)

    @property
    def placed(self) -> int:
        return int(self.grasp.get("placed", 0))

    @property
    def total(self) -> int:
        return len(self.taught)

    def to_json(self) -> dict:
        return {"placed": self.placed, "of": self.total, "taught": self.taught, "grasp": self.grasp,
                "timings_s": self.timings_s, "stand_ins": self.stand_ins,
                "safety_events_count": len(self.safety_events), "safety_events": self.safety_events[-50:]}


def run_demo(out: str | Path, cell_url: str = DEFAULT_CELL, *, seed: int = 0, planner: str = "pose",
             estimator: str = DEFAULT_ESTIMATOR, confirm: Callable | None = None, assume_yes: bool = False,
             handeye: str | Path | None = None, progress: Callable[[float, str], None] | None = None) -> DemoReport:
    """Run the job (see module docstring) on the cell at ``cell_url``; returns the report (also
    written to ``out/report.json``, the find overlay to ``out/find_overlay.png``)."""
    from sinref_app.annotation.sim_operator import SceneOperator
    from sinref_app.app.cell import CellSession
    from sinref_app.app.grasp_all import run_grasp_all
    from sinref_app.app.teach import teach_object
    from sinref_app.drivers.registry import scene_for
    from sinref_app.io.atomic import atomic_write_image, atomic_write_json

    # one forward-only bar over teaching and grasp all (the flows restart their own scales)
    bar = MonotoneProgress()
    say = (lambda f, m: progress(bar.update(f, m).fraction, m)) if progress is not None else (lambda f, m: None)
    out = Path(out)
    report = DemoReport()
    t0 = time.perf_counter()
    session = CellSession.open(cell_url, cell_url, cell_url, confirm=confirm, assume_yes=assume_yes,
                               handeye=handeye, on_event=report.safety_events.append, auto_recover=True)
    try:
        scene = scene_for(session.requested_urls)
        if scene is None:
            raise SinrefError("the demo needs a cell whose objects it can stage (sim://); use `sinref grasp-all` at a real cell")
        names = scene.object_names()
        if not names:
            raise SinrefError(f"the cell {cell_url} has no objects to teach")
        report.stand_ins = list(session.stand_ins)
        refs = {}
        for k, name in enumerate(names):
            say(0.4 * k / len(names), f"teach {name}")
            res = teach_object(session, name, out_dir=out / "references", staging=scene,
                               operator=SceneOperator(scene, name))
            report.taught[name] = {"ok": res.ok, "reason": res.reason, "presses": res.presses,
                                   "path": str(res.path) if res.path else None}
            for s in res.stand_ins:
                if s not in report.stand_ins:
                    report.stand_ins.append(s)
            if res.ok:
                refs[name] = res.record
        report.timings_s["teach"] = time.perf_counter() - t0
        scene.rearrange(names, seed)
        t1 = time.perf_counter()
        overlays = []

        def on_find(fr) -> None:
            if not overlays:
                overlays.append(_overlay(fr, refs))

        gr = run_grasp_all(session, refs, planner=planner, estimator=estimator, on_find=on_find,
                           progress=lambda f, m: say(0.4 + 0.6 * f, m))
        report.grasp = gr.to_json()
        for s in gr.stand_ins:
            if s not in report.stand_ins:
                report.stand_ins.append(s)
        report.timings_s["grasp_all"] = time.perf_counter() - t1
        if overlays:
            atomic_write_image(out / "find_overlay.png", overlays[0])
    finally:
        session.close()
    atomic_write_json(out / "report.json", report.to_json())
    return report


def _overlay(fr, refs):
    """The first find frame with each found object's pose (axes and box), name and score, drawn
    as the window's Grasp section draws it."""
    return draw_find_report(fr, refs, labels=True)


__all__ = ["DEFAULT_CELL", "DemoReport", "run_demo"]
