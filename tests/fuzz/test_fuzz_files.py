"""Fuzzing every file the product reads: each case ends in a typed error or a valid result.

Cases per reader: ``fuzzlib.FAST_EXAMPLES`` in the default run, ``fuzzlib.LONG_EXAMPLES`` with
``SINREF_FUZZ=long`` (see ``fuzzlib``). The valid file of each reader is among the cases, so a
reader that refuses everything fails too.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fuzzlib import FUZZ, file_contents, finite, is_finite_number, outcome, rigid, text_contents

REPO = Path(__file__).resolve().parents[2]


def _case_dir() -> Path:
    return Path(tempfile.mkdtemp(prefix="sinref_fuzz_"))


@pytest.fixture(autouse=True)
def _clean_case_dirs():
    yield
    for d in Path(tempfile.gettempdir()).glob("sinref_fuzz_*"):
        shutil.rmtree(d, ignore_errors=True)


def _png(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


K_LIST = [200.0, 0.0, 40.0, 0.0, 200.0, 30.0, 0.0, 0.0, 1.0]


# ------------------------------------------------------------------ BOP scene files


def _scene(folder: Path, camera: bytes | None = None, gt: bytes | None = None) -> Path:
    sc = folder / "test" / "000001"
    _png(sc / "rgb" / "000000.png", np.zeros((60, 80, 3), np.uint8))
    (sc / "scene_camera.json").write_bytes(camera if camera is not None else
                                           json.dumps({"0": {"cam_K": K_LIST, "depth_scale": 1.0}}).encode())
    if gt is not None:
        (sc / "scene_gt.json").write_bytes(gt)
    return sc


def _check_camera(cam) -> None:
    K = finite(cam.intrinsics.K, "cam_K")
    assert K[0, 0] > 0 and K[1, 1] > 0, f"non-positive focal length accepted: {K}"
    assert is_finite_number(cam.depth_scale_mm) and cam.depth_scale_mm > 0, f"depth_scale {cam.depth_scale_mm}"
    if cam.T_world2cam is not None:
        rigid(cam.T_world2cam, "T_world2cam")


@FUZZ
@given(content=file_contents({"0": {"cam_K": K_LIST, "depth_scale": 1.0,
                                    "cam_R_w2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_w2c": [0, 0, 100]}}))
def test_scene_camera_json(content):
    from sinref_app.io.bop import BopScene

    sc = _scene(_case_dir(), camera=content)
    outcome("BOP scene_camera.json", lambda: [BopScene(sc).camera(i) for i in BopScene(sc).image_ids()],
            lambda cams: [_check_camera(c) for c in cams])


def _check_gt(lists) -> None:
    for insts in lists:
        for g in insts:
            assert isinstance(g.obj_id, int) and g.obj_id > 0, f"obj_id {g.obj_id!r}"
            rigid(g.T_obj2cam, "T_obj2cam")


@FUZZ
@given(content=file_contents({"0": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 500], "obj_id": 1},
                                    {"cam_R_m2c": [0, -1, 0, 1, 0, 0, 0, 0, 1], "cam_t_m2c": [10, 0, 600], "obj_id": 5}]}))
def test_scene_gt_json(content):
    from sinref_app.io.bop import BopScene

    sc = _scene(_case_dir(), gt=content)
    outcome("BOP scene_gt.json", lambda: [BopScene(sc).gt(i) for i in BopScene(sc).image_ids()], _check_gt)


def _check_models_info(infos) -> None:
    for oid, m in infos.items():
        assert isinstance(oid, int) and oid > 0
        assert is_finite_number(m.diameter) and m.diameter > 0, f"diameter {m.diameter}"
        for v in (m.min_xyz, m.size_xyz):
            if v is not None:
                finite(v, "model bbox")
        for T in m.symmetries_discrete:
            rigid(T, "discrete symmetry")
        for s in m.symmetries_continuous:
            ax = finite(s["axis"], "symmetry axis")
            assert ax.shape == (3,) and np.linalg.norm(ax) > 0
            finite(s.get("offset", [0, 0, 0]), "symmetry offset")


MODELS_INFO = {"1": {"diameter": 102.1, "min_x": -37.9, "min_y": -38.7, "min_z": -45.9, "size_x": 75.9, "size_y": 77.4,
                     "size_z": 91.8},
               "10": {"diameter": 164.6, "min_x": -50.0, "min_y": -54.0, "min_z": -14.5, "size_x": 100.0, "size_y": 108.0,
                      "size_z": 29.0, "symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]},
               "11": {"diameter": 175.9, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}


@FUZZ
@given(content=file_contents(MODELS_INFO))
def test_models_info_json(content):
    from sinref_app.io.bop import BopDataset

    root = _case_dir()
    (root / "models").mkdir()
    (root / "models" / "models_info.json").write_bytes(content)
    outcome("BOP models_info.json", lambda: BopDataset(root).models_info, _check_models_info)


# ------------------------------------------------------------------ camera.json, refs.json, results CSV


def _check_K_scale(r) -> None:
    K, scale = r
    Km = finite(K.K, "intrinsics")
    assert Km[0, 0] > 0 and Km[1, 1] > 0
    assert is_finite_number(scale) and scale > 0, f"depth scale {scale}"


@FUZZ
@given(content=st.one_of(file_contents({"cam_K": K_LIST, "depth_scale": 1.0}),
                         file_contents({"fx": 200.0, "fy": 200.0, "cx": 40.0, "cy": 30.0, "depth_scale_m": 0.001})))
def test_camera_json(content):
    from sinref_app.cli.common import load_camera_file

    p = _case_dir() / "camera.json"
    p.write_bytes(content)
    outcome("camera.json", lambda: load_camera_file(p, 80, 60), _check_K_scale)


@FUZZ
@given(content=file_contents({"1": {"scene_id": 1, "im_id": 0}, "5": {"scene_id": 2, "im_id": 3}}))
def test_refs_json(content):
    from sinref_app.io.bop import BopDataset
    from sinref_app.io.bop_protocol import load_refs

    root = _case_dir()
    (root / "models").mkdir()
    (root / "refs.json").write_bytes(content)

    def check(refs):
        for k, (s, i) in refs.items():
            assert all(isinstance(x, int) and x >= 0 for x in (k, s, i)), refs

    outcome("refs.json", lambda: load_refs(BopDataset(root), root / "refs.json"), check)


RESULTS_CSV = ("scene_id,im_id,obj_id,score,R,t,time\n"
               "1,0,5,0.8,1 0 0 0 1 0 0 0 1,10 20 500,0.3\n"
               "1,3,1,0.2,0 -1 0 1 0 0 0 0 1,-5 0 700.5,0.25\n")


@FUZZ
@given(content=text_contents(RESULTS_CSV))
def test_results_csv(content):
    from sinref_app.io.results_csv import read_results

    p = _case_dir() / "results.csv"
    p.write_bytes(content)

    def check(rows):
        for r in rows:
            rigid(r.T_obj2cam, "result pose")
            assert is_finite_number(r.score) and is_finite_number(r.time_s), (r.score, r.time_s)
            assert min(r.scene_id, r.im_id, r.obj_id) >= 0

    outcome("results CSV", lambda: read_results(p), check)


# ------------------------------------------------------------------ calibration, boards, pose pairs


def _he_record():
    from sinref_app.calibration.store import make_record
    from sinref_app.geometry.transforms import make_T, rotvec_to_R

    X = make_T(rotvec_to_R([0.1, 0.2, 0.3]), [0.03, 0.0, 0.1])
    rec = make_record("hand_eye", {"setup": "eye-in-hand", "method": "park", "T_cam2flange": X,
                                   "T_board2base": make_T(np.eye(3), [0.5, 0.0, 0.0])},
                      {"rotation_deg": {"median": 0.1}}, {"n_pairs": 12}, ["a warning"])
    return json.loads(json.dumps(rec, default=lambda o: o.tolist()))


def _intr_record():
    from sinref_app.calibration.store import make_record

    rec = make_record("intrinsics", {"camera": {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640,
                                                "height": 480, "dist": [0.1, -0.2, 0.0, 0.0, 0.0]}},
                      {"rms_px": 0.3}, {"n_images": 12})
    return json.loads(json.dumps(rec, default=lambda o: o.tolist()))


def _check_calibration(rec) -> None:
    for k, v in rec["result"].items():
        if k.startswith("T_"):
            rigid(v, k)
    cam = rec["result"].get("camera")
    if cam is not None:
        _check_camera_model(cam if not isinstance(cam, dict) else None)


def _check_camera_model(cam) -> None:
    if cam is None:
        return
    K = finite(cam.K, "camera matrix")
    assert K[0, 0] > 0 and K[1, 1] > 0
    finite(cam.dist_array, "distortion")
    assert cam.intrinsics.width > 0 and cam.intrinsics.height > 0


@FUZZ
@given(content=st.one_of(file_contents(_he_record()), file_contents(_intr_record())))
def test_calibration_files(content):
    from sinref_app.calibration.store import load_calibration

    p = _case_dir() / "calib.json"
    p.write_bytes(content)
    outcome("calibration file", lambda: load_calibration(p), _check_calibration)


def _board_json():
    return json.loads((REPO / "assets" / "boards" / "opencv_tutorial_5x7.json").read_text())


@FUZZ
@given(content=file_contents(_board_json()))
def test_board_files(content):
    from sinref_app.calibration.boards import load_board

    p = _case_dir() / "board.json"
    p.write_bytes(content)

    def check(b):
        for name in ("square_m", "marker_m"):
            v = getattr(b, name, None)
            if v is not None:
                assert is_finite_number(v) and v > 0, f"{name} {v}"

    outcome("board file", lambda: load_board(p), check)


INTRINSICS_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.1, -0.2, 0., 0., 0. ]
"""


@FUZZ
@given(content=st.one_of(file_contents({"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480,
                                        "dist": [0.1, -0.2, 0, 0, 0]}),
                         text_contents(INTRINSICS_YAML).map(lambda b: (".yml", b))),
       )
def test_intrinsics_files(content):
    from sinref_app.calibration.camera_model import load_camera

    suffix, data = content if isinstance(content, tuple) else (".json", content)
    p = _case_dir() / f"intrinsics{suffix}"
    p.write_bytes(data)
    outcome("intrinsics file", lambda: load_camera(p), _check_camera_model)


def _pairs():
    from sinref_app.geometry.transforms import make_T, rotvec_to_R

    rng = np.random.default_rng(0)
    return [{"T_flange2base": make_T(rotvec_to_R(rng.normal(size=3)), rng.normal(size=3)).tolist(),
             "T_board2cam": make_T(rotvec_to_R(rng.normal(size=3)), rng.normal(size=3)).tolist()} for _ in range(3)]


@FUZZ
@given(content=file_contents(_pairs()))
def test_pose_pair_files(content):
    from sinref_app.calibration.pose_files import read_pairs

    p = _case_dir() / "pairs.json"
    p.write_bytes(content)

    def check(r):
        robot, cams = r
        assert len(robot) == len(cams)
        for T in robot + cams:
            rigid(T, "pair pose")

    outcome("pose pairs file", lambda: read_pairs(p), check)


POSE_YAML = "x: 0.5\ny: -0.1\nz: 0.4\nqx: 0.0\nqy: 0.7071068\nqz: 0.0\nqw: 0.7071068\n"


@FUZZ
@given(content=st.one_of(file_contents({"x": 0.5, "y": -0.1, "z": 0.4, "qx": 0.0, "qy": 0.7071068, "qz": 0.0, "qw": 0.7071068}),
                         file_contents(np.eye(4).tolist()),
                         text_contents(POSE_YAML).map(lambda b: (".yaml", b))))
def test_robot_pose_files(content):
    from sinref_app.calibration.pose_files import read_pose_file

    suffix, data = content if isinstance(content, tuple) else (".json", content)
    p = _case_dir() / f"0{suffix}"
    p.write_bytes(data)
    outcome("robot pose file", lambda: read_pose_file(p), lambda T: rigid(T, "T_flange2base"))


# ------------------------------------------------------------------ settings (H4's app settings)


def _settings_json():
    from sinref_app.app.settings import AppSettings

    return json.loads(json.dumps(AppSettings().to_json() if hasattr(AppSettings(), "to_json") else {}, default=str))


@FUZZ
@given(content=st.deferred(lambda: file_contents(_settings_json())))
def test_settings_file(content):
    pytest.importorskip("sinref_app.app.settings")
    from sinref_app.app.settings import load_settings

    p = _case_dir() / "app.json"
    p.write_bytes(content)

    def check(r):
        s, msg = r
        s.validate()  # whatever was read (or the defaults) is a valid settings object
        assert msg is None or isinstance(msg, str)

    outcome("settings file", lambda: load_settings(p), check)
