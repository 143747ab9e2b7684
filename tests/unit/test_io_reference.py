import json

import numpy as np
import pytest

from sinref_app.errors import CorruptFileError, InvalidDepthError, InvalidMaskError, MissingFileError
from sinref_app.geometry import CameraIntrinsics, apply_T, invert_T, make_T, random_rotation
from sinref_app.io.atomic import atomic_write_bytes
from sinref_app.io.reference import ReferenceRecord, load_reference, save_reference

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


def test_save_load_round_trip(tmp_path):
    rec = make_record()
    save_reference(rec, tmp_path / "mug")
    back = load_reference(tmp_path / "mug")
    assert back.name == "mug" and back.created == rec.created and back.format_version == 1
    np.testing.assert_array_equal(back.rgb, rec.rgb)
    np.testing.assert_array_equal(back.mask, rec.mask)
    np.testing.assert_allclose(back.depth_m, rec.depth_m, atol=0.6e-4)
    np.testing.assert_allclose(back.T_obj2cam, rec.T_obj2cam, atol=1e-12)
    np.testing.assert_allclose(back.box_size_m, rec.box_size_m)
    assert back.intrinsics == K
    # focalisation: the reference cloud in the object frame is R^T (P - t)
    P_obj, _ = back.cloud_obj()
    P_cam = back.cloud_cam().points
    np.testing.assert_allclose(P_obj, apply_T(invert_T(back.T_obj2cam), P_cam))
    assert not list((tmp_path / "mug").glob(".*.tmp"))  # no temp files left behind


def test_overwrite_keeps_previous_version(tmp_path):
    rec = make_record()
    save_reference(rec, tmp_path / "mug")
    rec.box_size_m = np.array([0.2, 0.2, 0.2])
    save_reference(rec, tmp_path / "mug")
    backups = list(tmp_path.glob("mug.*.bak"))
    assert len(backups) == 1
    assert json.loads((backups[0] / "record.json").read_text())["box_size_m"] == [0.1, 0.08, 0.12]
    assert load_reference(tmp_path / "mug").box_size_m[0] == pytest.approx(0.2)


def test_atomic_write_leaves_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "a.json"
    target.write_text("old")
    import os

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write_bytes(target, b"new")
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]


def test_invalid_records_are_refused(tmp_path):
    rec = make_record()
    rec.mask = np.zeros_like(rec.mask)
    with pytest.raises(InvalidMaskError):
        save_reference(rec, tmp_path / "x")
    rec = make_record()
    rec.depth_m = np.zeros_like(rec.depth_m)
    with pytest.raises(InvalidDepthError):
        save_reference(rec, tmp_path / "x")
    rec = make_record()
    rec.box_size_m = np.array([0.1, -1, 0.1])
    with pytest.raises(CorruptFileError, match="box size"):
        save_reference(rec, tmp_path / "x")
    rec = make_record()
    rec.T_obj2cam = np.eye(4) * 2
    with pytest.raises(CorruptFileError, match="T_obj2cam"):
        save_reference(rec, tmp_path / "x")


def test_load_errors(tmp_path):
    with pytest.raises(MissingFileError):
        load_reference(tmp_path / "none")
    save_reference(make_record(), tmp_path / "mug")
    meta = json.loads((tmp_path / "mug" / "record.json").read_text())
    meta["format_version"] = 99
    (tmp_path / "mug" / "record.json").write_text(json.dumps(meta))
    with pytest.raises(CorruptFileError, match="version 99"):
        load_reference(tmp_path / "mug")
    meta["format_version"] = 1
    del meta["T_obj2cam"]
    (tmp_path / "mug" / "record.json").write_text(json.dumps(meta))
    with pytest.raises(CorruptFileError, match="malformed"):
        load_reference(tmp_path / "mug")
    (tmp_path / "mug" / "record.json").write_text("{")
    with pytest.raises(CorruptFileError):
        load_reference(tmp_path / "mug")
    save_reference(make_record(), tmp_path / "cup")
    (tmp_path / "cup" / "rgb.png").write_bytes(b"garbage")
    with pytest.raises(CorruptFileError, match="decode"):
        load_reference(tmp_path / "cup")
