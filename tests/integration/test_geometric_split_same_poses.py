"""The geometric estimator gives the poses it gave before ``geometric.py`` became a package.

``tests/data/geometric_split_poses.json`` holds the pre-split estimates on the small rendered set
(the same set as ``test_estimator_rendered.py``), for the queries whose best candidate is ahead of
every candidate with another pose by at least 0.1 in rank, so that float rounding on another
machine cannot change the winner: the same winning seed, the pose within 1 mm and 0.5 degrees.
"""

import json
from pathlib import Path

import numpy as np
import pytest

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "geometric_split_poses.json"


@pytest.fixture(scope="module")
def rendered_set(render_small_set):
    return render_small_set("rendered", scenes=2, frames=4, seed=11)


def test_the_split_estimator_gives_the_pre_split_poses(rendered_set):
    from sinref_app.bench.predict import build_references
    from sinref_app.estimation.geometric import GeometricEstimator
    from sinref_app.geometry.transforms import rotation_error_deg

    ds, refs = rendered_set
    names = {int(k): v["name"] for k, v in json.loads((ds.root / "objects.json").read_text()).items()}
    references = build_references(ds, refs, "test")
    est = GeometricEstimator()
    expected = json.loads(FIXTURE.read_text())["queries"]
    assert len(expected) >= 5 and len({q["object"] for q in expected}) == 3
    for q in expected:
        scene = ds.scene(q["scene_id"])
        inst = scene.gt(q["im_id"])[q["gt_index"]]
        assert names[inst.obj_id] == q["object"], "the rendered set is not the one the fixture was made on"
        r = est.estimate(references[inst.obj_id], scene.load_rgb(q["im_id"]), scene.load_depth_m(q["im_id"]),
                         scene.camera(q["im_id"]).intrinsics, scene.load_mask_visib(q["im_id"], q["gt_index"]))
        assert r.ok, r.reason
        where = (q["scene_id"], q["im_id"], q["object"])
        cands = r.details["candidates"]
        assert cands[0]["name"] == q["winner"], (where, cands[0]["name"], q["winner"])
        assert cands[0]["rank"] == pytest.approx(q["winner_rank"], abs=1e-3), where
        T_old = np.array(q["T_obj2cam"])
        assert np.linalg.norm(r.T_obj2cam[:3, 3] - T_old[:3, 3]) < 1e-3, where
        assert rotation_error_deg(r.T_obj2cam[:3, :3], T_old[:3, :3]) < 0.5, where
        assert r.score == pytest.approx(q["score"], abs=1e-3), where
        # the records a re-ranker builds on keep their form: name, rank, T_obj2cam, score
        assert all(list(c) == ["name", "rank", "T_obj2cam", "score"] for c in cands)
        assert all(isinstance(c["name"], str) and isinstance(c["rank"], float) and c["T_obj2cam"].dtype == np.float64
                   and c["T_obj2cam"].shape == (4, 4) for c in cands)
        assert [c["rank"] for c in cands] == sorted((c["rank"] for c in cands), reverse=True)
        assert r.details["hypotheses"] == [(c["name"], c["rank"]) for c in cands[:8]]
