"""The learned estimator on the real LM-O frame, the hybrid, input errors, and model_stats."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.errors import EstimationError, InvalidMaskError, ModelError
from sinref_app.estimation.interface import PoseEstimator
from sinref_app.geometry.transforms import check_T
from sinref_app.io.bop import BopScene, load_json
from sinref_app.io.reference import ReferenceRecord
from sinref_app.model.estimator import default_weights_path, make_estimator


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def frame(shared_data):
    sc = BopScene(shared_data / "real" / "lmo_scene2_im3", 2)
    rgb, depth, cam = sc.load_rgb(3), sc.load_depth_m(3), sc.camera(3)
    info = load_json(shared_data / "objects" / "lm" / "models" / "models_info.json")
    return sc, rgb, depth, cam.intrinsics, info


def _reference(frame, gi: int) -> ReferenceRecord:
    sc, rgb, depth, K, info = frame
    inst = sc.gt(3)[gi]
    mi = info[str(inst.obj_id)]
    box = np.array([mi["size_x"], mi["size_y"], mi["size_z"]]) / 1000.0
    return ReferenceRecord(f"obj{inst.obj_id}", rgb, depth, sc.load_mask_visib(3, gi), K, inst.T_obj2cam, box, obj_id=inst.obj_id)


def _perturbed_mask(mask: np.ndarray, seed: int) -> np.ndarray:
    import cv2

    m = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    rng = np.random.default_rng(seed)
    ys, xs = np.nonzero(m)
    drop = rng.choice(len(xs), len(xs) // 10, replace=False)
    m[ys[drop], xs[drop]] = False
    return m


@pytest.fixture(scope="module")
def sinref():
    return make_estimator("sinref")


def test_shipped_weights_exist_and_are_small():
    p = default_weights_path()
    assert (p / "model.safetensors").is_file() and (p / "config.json").is_file()
    assert (p / "model.safetensors").stat().st_size < 50e6
    assert (p / "TRAINING.md").is_file()


def test_estimator_runs_on_the_real_frame(frame, sinref):
    sc, rgb, depth, K, _ = frame
    assert isinstance(sinref, PoseEstimator) and sinref.name == "sinref"
    scores = []
    for gi, seed in ((3, 0), (1, 1)):  # driller, can: reference from the GT, query with a perturbed mask
        ref = _reference(frame, gi)
        est = sinref.estimate(ref, rgb, depth, K, _perturbed_mask(sc.load_mask_visib(3, gi), seed))
        assert est.ok, est.reason
        check_T(est.T_obj2cam, atol=1e-6)
        assert 0.0 <= est.score <= 1.0
        assert est.timings["total_s"] > 0 and len(est.details["fg_frac_per_iteration"]) == 3 and 0 <= est.details["soft_fg"] <= 1
        # the estimate stays near the object (the query cloud is ~1 m away, objects are < 0.3 m)
        assert np.linalg.norm(est.T_obj2cam[:3, 3] - sc.gt(3)[gi].T_obj2cam[:3, 3]) < 0.3
        scores.append(est.score)
    assert scores[0] != scores[1]  # the confidence is computed, not a constant


def test_hybrid_runs_and_reports_which_pose_it_kept(frame):
    sc, rgb, depth, K, _ = frame
    hybrid = make_estimator("hybrid")
    est = hybrid.estimate(_reference(frame, 3), rgb, depth, K, _perturbed_mask(sc.load_mask_visib(3, 3), 2))
    assert est.ok and est.details["chosen"] in ("learned", "refined")
    check_T(est.T_obj2cam, atol=1e-6)


def test_bad_inputs_are_typed_errors(frame, sinref, tmp_path):
    sc, rgb, depth, K, _ = frame
    with pytest.raises(InvalidMaskError):
        sinref.estimate(_reference(frame, 3), rgb, depth, K, np.zeros(depth.shape, bool))
    # a mask whose pixels have no depth (all zero there): "no estimate", as the geometric estimator says
    mask = sc.load_mask_visib(3, 3)
    holes = np.where(mask, 0.0, depth)
    for name in ("sinref", "geometric"):
        from sinref_app.app.estimators import make_estimator as make_any

        est = (sinref if name == "sinref" else make_any(name)).estimate(_reference(frame, 3), rgb, holes, K, mask)
        assert not est.ok and est.T_obj2cam is None and "valid depth" in est.reason, (name, est.reason)
    with pytest.raises(ModelError, match="checkpoint folder not found"):
        make_estimator("sinref", str(tmp_path / "missing"))
    with pytest.raises(EstimationError, match="unknown learned estimator 'nope'"):
        make_estimator("nope")


def test_inlier_score_depends_on_the_pose():
    from sinref_app.geometry.transforms import make_T, rotvec_to_R
    from sinref_app.model.estimator import inlier_score

    rng = np.random.default_rng(0)
    ref = rng.uniform(-0.05, 0.05, (400, 3))
    T = make_T(rotvec_to_R([0.3, -0.2, 0.1]), [0.0, 0.0, 0.8])
    query = ref @ T[:3, :3].T + T[:3, 3]
    good, inl = inlier_score(T, query, ref, 0.087, fg_frac=0.9)
    assert inl == 1.0 and good == pytest.approx(0.9)
    T_bad = T.copy()
    T_bad[:3, 3] += [0.05, 0.0, 0.0]
    bad, inl_bad = inlier_score(T_bad, query, ref, 0.087, fg_frac=0.9)
    assert 0.0 <= bad < good and inl_bad < 1.0


def test_model_stats_reports_parameters_and_time():
    from sinref_app.model.benchmark import model_stats
    from sinref_app.model.checkpoint import count_parameters
    from sinref_app.model.config import get_config
    from sinref_app.model.network import SinRefNet

    s = model_stats(["tiny"], threads=1, repeats=1)
    tiny = s["configs"]["tiny"]
    assert tiny["parameters"] == count_parameters(SinRefNet(get_config("tiny")))
    assert tiny["iterations"] == 3 and tiny["per_object_s"] > 0
