"""The headless end-to-end job on the simulated cell: teach (annotator + simulated operator), grasp all.

No ground truth in the loop: the report's stand-ins list only the camera mount (no hand-eye file), the
stand-in arm, and the simulated operator who presses the annotator's keys in place of a person. The
cell runs in its own process; the demo drives it through the HSES, Modbus TCP and RGB-D stream drivers.
"""

import json

from sinref_app.io.reference import load_reference


def test_demo_teaches_and_grasps_on_the_simulated_cell(tmp_path):
    from sinref_app.bench.demo import run_demo
    from sinref_app.drivers.sim.process import close_cell_process as close_cell

    url = "sim://demo-test?objects=ycb:010,lm:6&board=1&scale=0.5"
    try:
        report = run_demo(tmp_path, url, seed=0, planner="pose", assume_yes=True)
    finally:
        close_cell(url)
    assert set(report.taught) == {"010_potted_meat_can", "lm_cat"}
    for name, t in report.taught.items():  # the taught references are complete records on disk
        assert t["ok"], t
        rec = load_reference(tmp_path / "references" / name)
        assert rec.name == name and rec.mask.any()
    # what still stands in: the camera mount and the person at the keyboard (the annotator's model,
    # perception and estimation are the real ones)
    assert len(report.stand_ins) == 3, report.stand_ins
    assert any("T_cam2flange" in s for s in report.stand_ins)
    assert any(s.startswith("arm: Franka Panda") for s in report.stand_ins)
    assert any("simulated operator" in s for s in report.stand_ins)
    # the simulated operator really nudged the proposals (the cat's one-view footprint gives a yaw
    # and size off by far more than the 5 mm / 2 deg tolerance: bench annotate needs 14-20 presses)
    assert report.taught["lm_cat"]["presses"] > 0
    g = report.grasp
    assert g["of"] == 2 and sum(g["tally"].values()) == 2 and not g["stopped"]
    # each object has an outcome of the flow's vocabulary, and a reason unless it was placed (how
    # many get placed varies with the pose estimates; the grasp benchmark measures that, and
    # test_grasp_pick.py checks one pick into the bin)
    known = {"placed", "not found", "rejected", "no grasp", "unreachable", "collision", "not caught", "dropped", "error"}
    for o in g["objects"]:
        assert o["outcome"] in known and (o["outcome"] == "placed" or o["reason"]), o
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["placed"] == report.placed and saved["of"] == 2
    assert (tmp_path / "find_overlay.png").stat().st_size > 5_000
    # every motion went through the safety layer (headless: each one auto-confirmed and logged)
    assert any(e.startswith("auto-confirmed") for e in report.safety_events)
