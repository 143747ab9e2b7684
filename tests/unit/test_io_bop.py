import json

import numpy as np
import pytest

from sinref_app.errors import CorruptFileError, DatasetError, MissingFileError
from sinref_app.geometry import CameraIntrinsics, make_T, random_rotation
from sinref_app.io.bop import (
    BopDataset, BopSceneWriter, GtInstance, ModelInfo, ObjectModel, compute_gt_info, load_json,
    models_info_to_json, parse_models_info, save_ply_model, write_models_info,
)
from sinref_app.io.results_csv import PoseResult, read_results, write_results

K = CameraIntrinsics(500.0, 500.0, 80.0, 60.0, 160, 120)


def _write_dataset(root, rng):
    model = ObjectModel(7, rng.uniform(-0.05, 0.05, size=(200, 3)), rng.uniform(0, 1, size=(200, 3)))
    save_ply_model(root / "models" / "obj_000007.ply", model)
    sym = make_T(np.diag([-1.0, -1.0, 1.0]), [0, 0, 0])
    write_models_info(root, {7: ModelInfo(7, 0.17, (-0.05, -0.05, -0.05), (0.1, 0.1, 0.1), (sym,))})
    w = BopSceneWriter(root, "test", 3)
    T = make_T(random_rotation(rng), [0.01, -0.02, 0.6])
    rgb = rng.integers(0, 255, size=(120, 160, 3), dtype=np.uint8)
    depth = rng.uniform(0.4, 0.9, size=(120, 160))
    depth[0, 0] = 0
    mask = np.zeros((120, 160), bool)
    mask[20:50, 30:70] = True
    w.add_frame(5, rgb, depth, K, [GtInstance(7, T)], [mask], [compute_gt_info(mask, mask, depth)])
    w.flush()
    return model, T, rgb, depth, mask


def test_bop_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    model, T, rgb, depth, mask = _write_dataset(tmp_path, rng)
    ds = BopDataset(tmp_path)
    assert ds.obj_ids() == [7] and ds.scene_ids("test") == [3]
    info = ds.models_info[7]
    assert info.diameter == pytest.approx(0.17) and info.is_symmetric
    np.testing.assert_allclose(info.symmetries_discrete[0][:3, :3], np.diag([-1.0, -1.0, 1.0]))
    scene = ds.scene(3)
    assert scene.image_ids() == [5]
    np.testing.assert_array_equal(scene.load_rgb(5), rgb)
    np.testing.assert_allclose(scene.load_depth_m(5), depth, atol=0.5e-4)  # 0.1 mm quantisation
    assert scene.load_depth_m(5)[0, 0] == 0
    np.testing.assert_array_equal(scene.load_mask_visib(5, 0), mask)
    (gt,) = scene.gt(5)
    assert gt.obj_id == 7
    np.testing.assert_allclose(gt.T_obj2cam, T, atol=1e-9)
    cam = scene.camera(5)
    assert cam.intrinsics == K and cam.depth_scale_mm == pytest.approx(0.1)
    assert scene.gt_info(5)[0]["visib_fract"] == pytest.approx(1.0)
    m = ds.load_model(7)
    np.testing.assert_allclose(m.vertices, model.vertices, atol=1e-6)
    # files are in millimetres, as BOP requires
    raw = load_json(tmp_path / "test" / "000003" / "scene_gt.json")
    assert raw["5"][0]["cam_t_m2c"][2] == pytest.approx(600.0)


def test_models_info_round_trip_and_continuous_symmetry():
    raw = {"10": {"diameter": 100.0, "min_x": -10, "min_y": -20, "min_z": -30, "size_x": 20, "size_y": 40, "size_z": 60,
                  "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}
    infos = parse_models_info(raw)
    assert infos[10].diameter == pytest.approx(0.1)
    back = models_info_to_json(infos)
    assert back["10"]["size_z"] == pytest.approx(60) and back["10"]["symmetries_continuous"] == raw["10"]["symmetries_continuous"]
    syms = infos[10].symmetry_transforms()
    assert len(syms) > 300  # continuous symmetries are discretised finely
    for S in syms[:5]:
        np.testing.assert_allclose(S[:3, :3] @ [0, 0, 1], [0, 0, 1], atol=1e-12)


def test_gt_info():
    full = np.zeros((10, 10), bool)
    full[2:6, 3:8] = True
    vis = full.copy()
    vis[2:4] = False
    depth = np.ones((10, 10))
    depth[5, 3] = 0
    info = compute_gt_info(vis, full, depth)
    assert info["bbox_obj"] == [3, 2, 5, 4] and info["bbox_visib"] == [3, 4, 5, 2]
    assert info["px_count_all"] == 20 and info["px_count_visib"] == 10 and info["px_count_valid"] == 19
    assert info["visib_fract"] == pytest.approx(0.5)


def test_reader_errors(tmp_path):
    with pytest.raises(MissingFileError):
        BopDataset(tmp_path / "nope")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "models_info.json").write_text("{not json")
    with pytest.raises(CorruptFileError, match="not valid JSON"):
        BopDataset(tmp_path).models_info
    (tmp_path / "models" / "models_info.json").write_text(json.dumps({"1": {"no_diameter": 1}}))
    with pytest.raises(DatasetError, match="malformed"):
        BopDataset(tmp_path).models_info
    with pytest.raises(DatasetError, match="split"):
        BopDataset(tmp_path).scene_ids("test")


def test_results_csv_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    rs = [PoseResult(1, 2, 3, 0.75, make_T(random_rotation(rng), [0.1, 0.2, 0.7]), 0.123) for _ in range(3)]
    p = write_results(tmp_path / "r.csv", rs)
    header, first = p.read_text().splitlines()[:2]
    assert header == "scene_id,im_id,obj_id,score,R,t,time"
    assert "700.000000" in first  # t in millimetres
    back = read_results(p)
    for a, b in zip(rs, back):
        np.testing.assert_allclose(a.T_obj2cam, b.T_obj2cam, atol=1e-6)
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id)
        assert b.score == pytest.approx(0.75) and b.time_s == pytest.approx(0.123)
    (tmp_path / "bad.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0,0 0 0,1\n")
    with pytest.raises(DatasetError, match="bad.csv:2"):
        read_results(tmp_path / "bad.csv")
    (tmp_path / "hdr.csv").write_text("a,b\n")
    with pytest.raises(DatasetError, match="header"):
        read_results(tmp_path / "hdr.csv")
