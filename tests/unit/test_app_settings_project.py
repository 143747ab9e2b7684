"""Settings file (typed, atomic, corrupt file kept) and the project folder (objects, calibrations)."""

import json

import numpy as np
import pytest

from sinref_app.app.project import Project, check_object_name, make_thumbnail
from sinref_app.app.settings import AppSettings, LimitSettings, load_settings, save_settings
from sinref_app.errors import CorruptFileError, InputError, MissingFileError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord


def test_settings_round_trip(tmp_path):
    p = tmp_path / "app.json"
    s = AppSettings(camera_url="sim://x?scale=0.5", last_project=str(tmp_path / "proj"),
                    limits=LimitSettings(move_speed_m_s=0.1))
    save_settings(s, p)
    back, msg = load_settings(p)
    assert msg is None and back == s


def test_missing_settings_give_defaults_without_a_message(tmp_path):
    s, msg = load_settings(tmp_path / "none.json")
    assert s == AppSettings() and msg is None
    assert (s.camera_url, s.robot_url, s.gripper_url) == ("sim://", "sim://", "sim://")


@pytest.mark.parametrize("text", ["{not json", json.dumps({"schema": "sinref.app_settings", "version": 1,
                                                           "robot_url": "realsense://"}),
                                  json.dumps({"schema": "other", "version": 1}),
                                  json.dumps({"schema": "sinref.app_settings", "version": 1,
                                              "limits": {"max_linear_speed_m_s": 2.0}})])
def test_corrupt_settings_are_kept_and_defaults_used(tmp_path, text):
    p = tmp_path / "app.json"
    p.write_text(text)
    s, msg = load_settings(p)
    assert s == AppSettings()
    assert msg is not None and "unusable" in msg
    kept = list(tmp_path.glob("app.json.corrupt-*"))
    assert len(kept) == 1 and kept[0].read_text() == text
    assert not p.exists()


def test_invalid_settings_are_not_saved(tmp_path):
    with pytest.raises(CorruptFileError):
        save_settings(AppSettings(gripper_url="hses://10.0.0.2"), tmp_path / "a.json")
    assert not (tmp_path / "a.json").exists()


def _record(name="box"):
    K = CameraIntrinsics(fx=300.0, fy=300.0, cx=40.0, cy=30.0, width=80, height=60)
    depth = np.full((60, 80), 0.5)
    mask = np.zeros((60, 80), bool)
    mask[20:40, 30:50] = True
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[mask] = (200, 50, 20)
    T = np.eye(4)
    T[2, 3] = 0.5
    return ReferenceRecord(name=name, rgb=rgb, depth_m=depth, mask=mask, intrinsics=K, T_obj2cam=T,
                           box_size_m=np.array([0.05, 0.05, 0.02]))


def test_project_objects_add_rename_delete(tmp_path):
    proj = Project.open(tmp_path / "p")
    proj.add_object(_record("box"))
    assert proj.object_names() == ["box"]
    entry = proj.objects()[0]
    assert entry.thumbnail is not None and entry.box_size_m == pytest.approx((0.05, 0.05, 0.02))
    with pytest.raises(InputError):
        proj.add_object(_record("box"))
    proj.add_object(_record("box"), replace=True)  # re-annotate keeps the earlier version
    assert any(p.name.startswith("box.") and p.name.endswith(".bak") for p in proj.references_dir.iterdir())
    assert proj.object_names() == ["box"]
    proj.rename_object("box", "crate")
    assert proj.object_names() == ["crate"]
    assert proj.load_object("crate").name == "crate"
    moved = proj.delete_object("crate")
    assert proj.object_names() == [] and (moved / "record.json").is_file()
    with pytest.raises(MissingFileError):
        proj.delete_object("crate")
    # reopening finds the same project
    assert Project.open(tmp_path / "p", create=False).object_names() == []


def test_project_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "holiday.jpg").write_bytes(b"..")
    with pytest.raises(InputError):
        Project.open(tmp_path / "x")
    with pytest.raises(MissingFileError):
        Project.open(tmp_path / "y", create=False)


@pytest.mark.parametrize("bad", ["", ".hidden", "a/b", "x" * 65, "name.bak", "white space"])
def test_object_names_are_checked(bad):
    with pytest.raises(InputError):
        check_object_name(bad)


def test_project_stores_calibrations(tmp_path):
    from sinref_app.calibration.store import make_record

    proj = Project.open(tmp_path / "p")
    assert proj.load_calibration("hand_eye") is None and proj.T_cam2flange() is None
    T = np.eye(4)
    T[:3, 3] = (0.01, 0.02, 0.03)
    rec = make_record("hand_eye", {"setup": "eye-in-hand", "method": "park", "T_cam2flange": T,
                                   "T_board2base": np.eye(4)}, {}, {})
    proj.save_calibration("hand_eye", rec)
    proj.save_calibration("hand_eye", rec)  # second save keeps a backup
    assert np.allclose(proj.T_cam2flange(), T)
    assert len(list(proj.calibrations_dir.glob("hand_eye.json.*.bak"))) == 1
    with pytest.raises(InputError):
        proj.save_calibration("tcp", rec)


def test_thumbnail_is_square_and_centred_on_the_mask():
    rec = _record()
    th = make_thumbnail(rec.rgb, rec.mask, 32)
    assert th.shape == (32, 32, 3)
    assert th[16, 16, 0] == 200  # the object's colour at the centre


def test_a_killed_saves_hidden_new_version_is_not_listed_as_an_object(tmp_path):
    """A save killed before its swap leaves ``.NAME.saving-*`` (a complete record.json inside):
    not an object of the project; the record itself is still the previous one."""
    import shutil

    proj = Project.open(tmp_path / "p")
    proj.add_object(_record("box"))
    shutil.copytree(proj.references_dir / "box", proj.references_dir / ".box.saving-1234abcd")
    assert proj.object_names() == ["box"]
