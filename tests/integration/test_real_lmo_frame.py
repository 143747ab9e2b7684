"""The real LM-O frame (scene 2, image 3): depth, masks and GT poses agree; `sinref estimate` runs on it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sinref_app.geometry import apply_T, masked_point_cloud, rotation_error_deg
from sinref_app.io.bop import BopScene, load_json, load_ply_model, parse_models_info
from sinref_app.io.bop_reference import reference_from_bop
from sinref_app.io.reference import save_reference


@pytest.fixture(scope="module")
def lmo(shared_data):
    scene = BopScene(shared_data / "real" / "lmo_scene2_im3", 2)
    infos = parse_models_info(load_json(shared_data / "objects" / "lm" / "models" / "models_info.json"))
    return scene, infos, shared_data / "objects" / "lm" / "models"


def test_depth_in_each_mask_fits_the_gt_posed_model(lmo):
    from scipy.spatial import cKDTree

    scene, _, models = lmo
    depth = scene.load_depth_m(3)
    K = scene.camera(3).intrinsics
    medians = {}
    for gi, inst in enumerate(scene.gt(3)):
        cloud = masked_point_cloud(depth, scene.load_mask_visib(3, gi), K)
        model = load_ply_model(models / f"obj_{inst.obj_id:06d}.ply", inst.obj_id)
        # distance of the back-projected points to the GT-posed model (vertex spacing ~1-2 mm)
        d, _ = cKDTree(apply_T(inst.T_obj2cam, model.vertices)).query(cloud.points)
        medians[inst.obj_id] = float(np.median(d)) * 1000
    # shared/data/real/.../SOURCE.md: point-to-model medians 1.7-3.5 mm; vertex sampling adds ~1 mm
    assert set(medians) == {1, 5, 6, 8, 9, 10, 11, 12}
    assert all(m < 6.0 for m in medians.values()), medians
    # a wrong pose does not fit: shifting the GT by 2 cm sideways at least doubles the error
    inst = scene.gt(3)[2]
    model = load_ply_model(models / f"obj_{inst.obj_id:06d}.ply")
    T_bad = inst.T_obj2cam.copy()
    T_bad[0, 3] += 0.02
    cloud = masked_point_cloud(depth, scene.load_mask_visib(3, 2), K)
    d_bad, _ = cKDTree(apply_T(T_bad, model.vertices)).query(cloud.points)
    assert np.median(d_bad) * 1000 > 2 * medians[inst.obj_id]


class _Infos:
    def __init__(self, infos):
        self.models_info = infos


def test_sinref_estimate_end_to_end_on_the_real_frame(lmo, tmp_path, shared_data):
    scene, infos, _ = lmo
    ref = reference_from_bop(_Infos(infos), scene, 3, 6, name="cat")  # obj 6 (cat), 99 % visible
    save_reference(ref, tmp_path / "cat")
    root = shared_data / "real" / "lmo_scene2_im3"
    overlay = tmp_path / "overlay.png"
    proc = subprocess.run(
        [sys.executable, "-m", "sinref_app", "estimate", "--reference", str(tmp_path / "cat"),
         "--rgb", str(root / "rgb" / "000003.png"), "--depth", str(root / "depth" / "000003.png"),
         "--camera", str(root / "scene_camera.json"), "--mask", str(root / "mask_visib" / "000003_000002.png"),
         "--overlay", str(overlay)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["ok"] and 0 < out["score"] <= 1
    T = np.array(out["T_obj2cam"])
    gt = scene.gt(3)[2].T_obj2cam
    # the query is the reference's own frame: the estimate must land on the GT
    assert rotation_error_deg(T[:3, :3], gt[:3, :3]) < 3
    assert np.linalg.norm(T[:3, 3] - gt[:3, 3]) < 0.005
    assert overlay.stat().st_size > 1000
    # the reference record holds the real pose: focalising its cloud gives object-frame points near the model
    P_obj, _ = ref.cloud_obj()
    assert np.max(np.abs(np.median(P_obj, axis=0))) < 0.05
    # ... and lie on the model surface in the model frame (was: a tautological double-inverse check)
    from scipy.spatial import cKDTree

    model = load_ply_model(shared_data / "objects" / "lm" / "models" / "obj_000006.ply")
    assert np.median(cKDTree(model.vertices).query(P_obj)[0]) < 0.006
