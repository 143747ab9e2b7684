"""The geometric estimator's reference side stored in the record (issue 38): computed once,
saved with the record, read back exactly, and giving the same pose as computing it on the fly;
a record written before it existed still loads, is prepared on first use and migrated on save."""

import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def rendered(render_small_set):
    from sinref_app.bench.predict import build_references, iter_targets

    ds, refs = render_small_set("speed_precompute", scenes=1, frames=3, seed=11)
    references = build_references(ds, refs, "test")
    targets = list(iter_targets(ds, "test", set(references), refs, 0.3))
    assert targets
    return ds, references, targets


def _query(target):
    scene, im_id, gi, _ = target
    return scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics, scene.load_mask_visib(im_id, gi)


def _same_pose(a, b):
    from sinref_app.geometry.transforms import rotation_error_deg

    assert a.ok and b.ok, (a.reason, b.reason)
    assert np.linalg.norm(a.T_obj2cam[:3, 3] - b.T_obj2cam[:3, 3]) < 1e-3
    assert rotation_error_deg(a.T_obj2cam[:3, :3], b.T_obj2cam[:3, :3]) < 0.5
    assert a.score == pytest.approx(b.score, abs=1e-3)
    assert a.details["candidates"][0]["name"] == b.details["candidates"][0]["name"]


def _saved_and_loaded(record, folder):
    from sinref_app.io.reference import load_reference, save_reference

    save_reference(record, folder, keep_previous=False)
    return load_reference(folder)


def test_precomputed_reference_round_trips_and_gives_the_on_the_fly_pose(rendered, tmp_path):
    from sinref_app.estimation.geometric import GeometricEstimator
    from sinref_app.estimation.geometric.precompute import config_key

    _, references, targets = rendered
    target = targets[0]
    # the old format: a record saved with nothing precomputed
    old = _saved_and_loaded(references[target[3].obj_id], tmp_path / "obj")
    assert old.precomputed == {}
    on_the_fly = GeometricEstimator().estimate(old, *_query(target))
    key = config_key(GeometricEstimator().config)
    assert key in old.precomputed  # prepared on first use and kept in the record (a migration on save)

    # onboarding: prepare, save, load; the stored arrays come back exactly
    fresh = _saved_and_loaded(old, tmp_path / "obj")
    assert list(fresh.precomputed) == [key]
    for name, a in old.precomputed[key].items():
        np.testing.assert_array_equal(fresh.precomputed[key][name], a)
    est = GeometricEstimator()
    est.prepare_reference(fresh)
    backend, _ = est._backend(fresh)
    assert backend._ref_state.cloud.o3d_cloud is None  # built from the stored arrays, not recomputed
    _same_pose(est.estimate(fresh, *_query(target)), on_the_fly)


def test_stale_or_other_configuration_data_is_not_used(rendered, tmp_path):
    from sinref_app.estimation.geometric import GeometricConfig, GeometricEstimator
    from sinref_app.estimation.geometric.precompute import config_key

    _, references, targets = rendered
    target = targets[-1]
    rec = _saved_and_loaded(references[target[3].obj_id], tmp_path / "obj")
    est = GeometricEstimator()
    est.prepare_reference(rec)
    key = config_key(est.config)
    assert config_key(GeometricConfig(voxels_per_diameter=30.0)) != key
    # the stored group claims another view (a re-annotated object): recomputed, not trusted
    rec.precomputed[key]["fingerprint"] = np.array("0" * 40)
    rec.precomputed[key]["cloud_points"] = rec.precomputed[key]["cloud_points"] + 0.05
    again = GeometricEstimator()
    again.prepare_reference(rec)
    state = again._backend(rec)[0]._ref_state
    assert state.cloud.o3d_cloud is not None  # computed from the view
    assert str(rec.precomputed[key]["fingerprint"]) == rec.content_fingerprint()


def test_a_record_folder_from_before_loads_and_poses(rendered, tmp_path):
    from sinref_app.estimation.geometric import GeometricEstimator
    from sinref_app.io.reference import PRECOMPUTED_FILE, load_reference

    _, references, targets = rendered
    target = targets[0]
    rec = _saved_and_loaded(references[target[3].obj_id], tmp_path / "obj")
    GeometricEstimator().prepare_reference(rec)
    _saved_and_loaded(rec, tmp_path / "obj")
    # strip what this change added: the folder is then exactly what older versions wrote
    meta = json.loads((tmp_path / "obj" / "record.json").read_text())
    del meta["precomputed"]
    (tmp_path / "obj" / "record.json").write_text(json.dumps(meta))
    (tmp_path / "obj" / PRECOMPUTED_FILE).unlink()
    old = load_reference(tmp_path / "obj")
    assert old.precomputed == {}
    assert GeometricEstimator().estimate(old, *_query(target)).ok
