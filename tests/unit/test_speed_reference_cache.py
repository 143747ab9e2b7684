"""The reference record's precomputed estimator data (issue 38): stored and read back by the io
layer, which does not interpret it; a record written before it existed loads with an empty cache."""

import json

import numpy as np
import pytest

from sinref_app.errors import CorruptFileError
from sinref_app.geometry import CameraIntrinsics, make_T, random_rotation
from sinref_app.io.reference import PRECOMPUTED_FILE, ReferenceRecord, load_reference, save_reference

K = CameraIntrinsics(300.0, 300.0, 80.0, 60.0, 160, 120)


def make_record(rng=None) -> ReferenceRecord:
    rng = rng or np.random.default_rng(0)
    depth = np.zeros((120, 160))
    mask = np.zeros((120, 160), bool)
    mask[30:90, 40:120] = True
    depth[mask] = 0.5 + 0.01 * rng.random(mask.sum())
    return ReferenceRecord(
        name="mug", rgb=rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), depth_m=depth, mask=mask,
        intrinsics=K, T_obj2cam=make_T(random_rotation(rng), [0, 0, 0.5]), box_size_m=np.array([0.1, 0.08, 0.12]),
    )


def groups(rng):
    return {"geometric-v1-abc": {"fingerprint": np.array("f00"), "cloud_points": rng.normal(size=(40, 3)),
                                 "kp_descriptors": rng.random((7, 128)).astype(np.float32), "d": np.array(0.17)},
            "other-v2": {"x": np.arange(5)}}


def test_precomputed_groups_round_trip_exactly(tmp_path):
    rng = np.random.default_rng(1)
    rec = make_record()
    rec.precomputed = groups(rng)
    save_reference(rec, tmp_path / "mug")
    meta = json.loads((tmp_path / "mug" / "record.json").read_text())
    assert meta["precomputed"] == {"file": PRECOMPUTED_FILE, "keys": ["geometric-v1-abc", "other-v2"]}
    back = load_reference(tmp_path / "mug")
    assert set(back.precomputed) == set(rec.precomputed)
    for key, group in rec.precomputed.items():
        assert set(back.precomputed[key]) == set(group)
        for name, a in group.items():
            np.testing.assert_array_equal(back.precomputed[key][name], a)
            assert back.precomputed[key][name].dtype == a.dtype


def test_a_record_without_precomputed_data_has_no_file_and_loads_empty(tmp_path):
    save_reference(make_record(), tmp_path / "mug")
    assert not (tmp_path / "mug" / PRECOMPUTED_FILE).exists()
    assert "precomputed" not in json.loads((tmp_path / "mug" / "record.json").read_text())
    assert load_reference(tmp_path / "mug").precomputed == {}


def test_an_unreadable_cache_file_loads_as_an_empty_cache(tmp_path):
    rec = make_record()
    rec.precomputed = groups(np.random.default_rng(2))
    save_reference(rec, tmp_path / "mug")
    (tmp_path / "mug" / PRECOMPUTED_FILE).write_bytes(b"not a zip file")
    back = load_reference(tmp_path / "mug")
    assert back.precomputed == {}
    np.testing.assert_array_equal(back.rgb, rec.rgb)  # the record itself is intact


def test_a_bad_key_is_refused_before_anything_is_written(tmp_path):
    rec = make_record()
    rec.precomputed = {"Bad/Key": {"x": np.zeros(2)}}
    with pytest.raises(ValueError):
        save_reference(rec, tmp_path / "mug")
    assert not (tmp_path / "mug").exists()


def test_the_fingerprint_survives_save_and_load_and_changes_with_the_view(tmp_path):
    rec = make_record()
    save_reference(rec, tmp_path / "mug")
    back = load_reference(tmp_path / "mug")
    assert back.content_fingerprint() == rec.content_fingerprint()  # depth at the stored resolution
    back.mask[30, 40] = False
    assert back.content_fingerprint() != rec.content_fingerprint()


def test_an_old_format_record_json_still_loads(tmp_path):
    """record.json exactly as the format had it before the precomputed entry existed."""
    rec = make_record()
    save_reference(rec, tmp_path / "mug")
    meta = json.loads((tmp_path / "mug" / "record.json").read_text())
    assert meta.pop("precomputed", None) is None
    (tmp_path / "mug" / "record.json").write_text(json.dumps(meta))
    back = load_reference(tmp_path / "mug")
    assert back.precomputed == {} and back.name == "mug"
    with pytest.raises(CorruptFileError):  # still validated as before
        meta["format_version"] = 99
        (tmp_path / "mug" / "record.json").write_text(json.dumps(meta))
        load_reference(tmp_path / "mug")
