"""The headless end-to-end job on the simulated cell: teach, find, grasp all (real physics, real estimator)."""

import json

import numpy as np

from sinref_app.io.reference import load_reference


def test_teach_find_grasp_on_the_simulated_cell(tmp_path):
    from sinref_app.app.grasp_demo import run_grasp_demo
    from sinref_app.drivers.sim import close_cell

    url = "sim://demo-test?objects=ycb:009,ycb:010&board=0"
    try:
        report = run_grasp_demo(tmp_path, url, seed=0, assume_yes=True, progress=lambda m: None)
    finally:
        close_cell(url)
    names = {o.name for o in report.objects}
    assert names == {"009_gelatin_box", "010_potted_meat_can"}
    for name in names:  # the taught references are complete records on disk
        rec = load_reference(tmp_path / "references" / name)
        assert rec.name == name and rec.mask.any()
    est = [o for o in report.objects if o.estimated]
    assert len(est) == 2
    # the gelatin box is found within a few mm / degrees and physically lifted by the gripper
    box = next(o for o in report.objects if o.name == "009_gelatin_box")
    assert box.rot_err_deg < 5 and box.trans_err_mm < 10
    assert box.grasp == "held" and box.lifted_mm > 100
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["grasped"] == report.grasped >= 1
    assert (tmp_path / "find_overlay.png").stat().st_size > 10_000
    assert np.isfinite([o.score for o in est]).all()
