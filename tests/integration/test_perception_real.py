"""Proposals on the real LM-O frame (scene 2, image 3: eight LineMOD objects at 1.0-1.2 m among desk
clutter), scored against its ``mask_visib``. Floors are one object below what was measured
(2026-12-18: the partition 5 of 8 objects with IoU >= 0.5, mean best IoU 0.565; with the
overlapping candidates 6 of 8, 0.578), so a change that loses an object's proposal fails."""

import pytest

from sinref_app.bench.perception import bench_real_frame

#: 1.1x the largest onboarded box's diagonal when the bench preset's 18 objects are onboarded
#: (0.319 m, the power drill), as ``sinref bench perception`` passes it
ALTERNATIVES_MAX_M = 0.35


@pytest.fixture(scope="module")
def frame(shared_data):
    return shared_data / "real" / "lmo_scene2_im3"


def test_partition_finds_most_objects_of_the_real_frame(frame):
    r = bench_real_frame(frame)
    assert len(r["objects"]) == 8  # visib_fract >= 0.1
    assert r["proposal_recall"] >= 50.0, r["objects"]
    assert r["mean_best_iou"] >= 0.5


def test_overlapping_candidates_add_the_objects_the_partition_cuts(frame):
    part = bench_real_frame(frame)
    alt = bench_real_frame(frame, alternatives_max_m=ALTERNATIVES_MAX_M)
    assert alt["proposal_recall"] >= 62.5, alt["objects"]
    # on this frame no object loses: every best IoU is at least the partition's
    for a, p in zip(alt["objects"], part["objects"]):
        assert a["obj_id"] == p["obj_id"] and a["best_iou"] >= p["best_iou"] - 1e-9
    assert alt["proposals"][0] > part["proposals"][0]
