"""``sinref predict --masks auto | cnos:FILE`` on a small rendered BOP set.

``auto`` must find the masks without ground truth (proposals + identification against every
reference); ``cnos:FILE`` must read external detections: a file holding each GT mask_visib gives
exactly the poses of ``--masks gt`` (the centroid estimator, deterministic, keeps this fast).
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from sinref_app.bench.predict import predict_dataset
from sinref_app.app.estimators import make_estimator
from sinref_app.io.results_csv import read_results


@pytest.fixture(scope="module")
def rendered_set(render_small_set):
    return render_small_set("percept_set", scenes=1, frames=3, seed=5)


def _cnos_file_from_gt(ds, path):
    from sinref_app.perception.external import rle_encode

    dets = []
    for sid in ds.scene_ids():
        scene = ds.scene(sid)
        for im_id, gi, inst in scene.instances():
            m = scene.load_mask_visib(im_id, gi) > 0
            ys, xs = np.nonzero(m)
            if len(xs) == 0:
                continue
            dets.append({"scene_id": sid, "image_id": im_id, "category_id": inst.obj_id, "score": 1.0,
                         "bbox": [int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1],
                         "segmentation": rle_encode(m), "time": 0.0})
    path.write_text(json.dumps(dets))
    return path


def test_auto_masks_find_most_targets_without_ground_truth(rendered_set):
    from sinref_app.perception.proposals import mask_iou

    ds, refs = rendered_set
    est = make_estimator("centroid")
    gt_results, gt_stats = predict_dataset(ds, est, refs, masks="gt", progress=False)
    auto_results, auto_stats = predict_dataset(ds, est, refs, masks="auto", progress=False)
    assert auto_stats["targets"] == gt_stats["targets"] > 0
    assert auto_stats["estimated"] + auto_stats["no_estimate"] + auto_stats["bad_input"] == auto_stats["targets"]
    # identification finds most targets; those it misses are counted with a reason
    assert auto_stats["estimated"] >= 0.7 * gt_stats["estimated"]
    assert all(r.startswith("not in view") for r in auto_stats["reasons"]), auto_stats["reasons"]
    # the centroid estimator puts the object at its mask's centroid: an auto mask close to the GT
    # mask gives a translation close to the GT-mask run's
    gt_t = {(r.scene_id, r.im_id, r.obj_id): r.T_obj2cam[:3, 3] for r in gt_results}
    close = [np.linalg.norm(r.T_obj2cam[:3, 3] - gt_t[(r.scene_id, r.im_id, r.obj_id)]) < 0.02 for r in auto_results]
    assert np.mean(close) >= 0.8


def test_cnos_file_of_the_gt_masks_gives_the_gt_poses(rendered_set, tmp_path):
    ds, refs = rendered_set
    est = make_estimator("centroid")
    f = _cnos_file_from_gt(ds, tmp_path / "dets.json")
    gt_results, _ = predict_dataset(ds, est, refs, masks="gt", progress=False)
    cnos_results, stats = predict_dataset(ds, est, refs, masks=f"cnos:{f}", progress=False)
    assert len(cnos_results) == len(gt_results)
    for a, b in zip(gt_results, cnos_results):
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id)
        assert np.array_equal(a.T_obj2cam, b.T_obj2cam)


def test_cli_masks_auto_and_bad_mask_sources(rendered_set, tmp_path):
    ds, _ = rendered_set
    out = tmp_path / "auto.csv"
    cmd = [sys.executable, "-m", "sinref_app", "predict", "--dataset", str(ds.root), "--estimator", "centroid",
           "--masks", "auto", "--limit", "1", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(read_results(out)) > 0
    for bad in ("segmenter", f"cnos:{tmp_path / 'missing.json'}"):
        r = subprocess.run(cmd[:-6] + ["--masks", bad, "--out", str(tmp_path / "x.csv")], capture_output=True, text=True, timeout=300)
        assert r.returncode == 2
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_bench_perception_prints_and_writes_its_numbers(rendered_set, tmp_path):
    ds, _ = rendered_set
    out = tmp_path / "bench"
    r = subprocess.run([sys.executable, "-m", "sinref_app", "bench", "perception", "--dataset", str(ds.root), "--limit", "1",
                        "--no-pose", "--real", str(tmp_path / "no_real_frame"), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "proposal recall" in r.stdout and "identification accuracy" in r.stdout
    rep = json.loads((out / "report.json").read_text())["perception"]
    assert rep["visible_objects"] > 0
    assert 0.0 <= rep["proposal_recall"] <= 100.0 and 0.0 <= rep["mean_best_iou"] <= 1.0
