"""The shipped verifier on rendered data it never trained on, and ``geometric-verified`` end to end.

``tests/data/verifier_cases.npz`` holds two queries of the held-out validation set (the procedural
objects of seed 2, rendered by ``sinref synth --preset bench --seed 21``; never trained on): their
geometric candidates' features as ``sinref verifier data`` wrote them and their true ADD(-S) errors.
In ``fixed`` the hand-set rank picks a wrong pose and a right one is among the candidates; in
``kept`` the hand-set pick is right. Both are checked against the shipped weights, so retrained
weights that lose either case fail here.
"""

from pathlib import Path

import numpy as np
import pytest

from sinref_app.model.verifier import load_verifier, predict, rank_candidates
from sinref_app.model.verifier_data import dequantise
from sinref_app.model.verifier_estimator import default_verifier_path

CASES = Path(__file__).resolve().parents[1] / "data" / "verifier_cases.npz"


def _choose(net, z, prefix):
    logits, _ = predict(net, dequantise(z[f"{prefix}_images"]), z[f"{prefix}_scalars"])
    return rank_candidates(logits, z[f"{prefix}_scalars"][:, 11], net.cfg.rank_weight, net.cfg.margin)


def test_verifier_picks_a_right_candidate_where_the_hand_set_rank_did_not():
    net = load_verifier(default_verifier_path())
    with np.load(CASES, allow_pickle=False) as z:
        err = z["fixed_err_d"]
        assert err[0] >= 0.1 and np.any(err < 0.1)  # the case: hand-set wrong, a right candidate exists
        k = _choose(net, z, "fixed")
        assert k != 0 and err[k] < 0.1
        kept_err = z["kept_err_d"]
        assert kept_err[0] < 0.1
        assert kept_err[_choose(net, z, "kept")] < 0.1


@pytest.fixture(scope="module")
def tiny_set(render_small_set):
    return render_small_set("verifier", scenes=1, frames=2, seed=5)


def test_geometric_verified_end_to_end_on_a_rendered_set(tiny_set):
    from sinref_app.app.estimators import make_estimator
    from sinref_app.bench.predict import build_references
    from sinref_app.io.bop_protocol import iter_targets

    ds, refs = tiny_set
    references = build_references(ds, refs, "test")
    est = make_estimator("geometric-verified")
    targets = list(iter_targets(ds, "test", set(references), refs, 0.3))[:2]
    assert targets
    for scene, im_id, gi, inst in targets:
        e = est.estimate(references[inst.obj_id], scene.load_rgb(im_id), scene.load_depth_m(im_id),
                         scene.camera(im_id).intrinsics, scene.load_mask_visib(im_id, gi))
        assert e.ok
        v, g = e.details["verifier"], e.details["geometric"]
        if v["chosen"] == 0:  # the verifier kept the geometric answer: the very same pose
            np.testing.assert_array_equal(e.T_obj2cam, g["T_obj2cam"])
        else:
            np.testing.assert_array_equal(e.T_obj2cam, e.details["candidates"][v["chosen"]]["T_obj2cam"])
        assert 0.0 < v["p_within"] < 1.0
