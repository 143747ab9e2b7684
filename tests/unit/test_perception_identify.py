"""Identification parts: the colour histogram, the size check, the one-to-one assignment."""

import numpy as np

from sinref_app.perception.identify import (
    IdentifyConfig,
    ReferenceSignature,
    assign,
    bhattacharyya,
    colour_histogram,
    shape_factor,
)


def _patch(colour, shape=(40, 40)):
    rng = np.random.default_rng(0)
    img = np.clip(np.asarray(colour, float) + rng.normal(0, 6, shape + (3,)), 0, 255).astype(np.uint8)
    return img, np.ones(shape, bool)


def test_colour_histogram_is_robust_to_brightness_and_tells_colours_apart():
    red, m = _patch((200, 40, 30))
    dim_red = (red.astype(float) * 0.6).astype(np.uint8)  # the same paint in a darker corner of the cell
    blue, _ = _patch((30, 60, 200))
    h = colour_histogram(red, m)
    assert abs(h.sum() - 1.0) < 1e-9
    assert bhattacharyya(h, colour_histogram(dim_red, m)) > 0.9
    assert bhattacharyya(h, colour_histogram(blue, m)) < 0.2
    # grey has no hue: a brighter grey stays in the grey bins, not in some hue
    grey, _ = _patch((128, 128, 128))
    assert bhattacharyya(colour_histogram(grey, m), h) < 0.2


def test_empty_mask_gives_an_empty_histogram():
    red, m = _patch((200, 40, 30))
    assert colour_histogram(red, np.zeros_like(m)).sum() == 0.0


def _sig(box):
    b = np.sort(np.asarray(box, float))[::-1]
    return ReferenceSignature("x", np.zeros(77), None, np.zeros((0, 2)), b, float(np.linalg.norm(b)))


def test_shape_factor_prefers_the_right_size():
    cfg = IdentifyConfig()
    can = _sig((0.07, 0.07, 0.10))
    cracker = _sig((0.16, 0.06, 0.21))
    seen_can = np.array([0.10, 0.07, 0.03])  # a can from the side
    assert shape_factor(seen_can, can, cfg) == 1.0
    assert shape_factor(seen_can, cracker, cfg) < shape_factor(seen_can, can, cfg)
    arm = np.array([0.40, 0.08, 0.05])  # the robot's arm: far larger than the can
    assert shape_factor(arm, can, cfg) < 0.01
    fragment = np.array([0.02, 0.01, 0.005])  # occlusion is legal, but a fragment fits worse
    assert 0.0 < shape_factor(fragment, can, cfg) < 0.5


def test_assignment_is_one_to_one_and_says_not_in_view_below_the_threshold():
    names = ["a", "b", "c"]
    S = np.array([[0.9, 0.8, 0.0],
                  [0.85, 0.2, 0.0],   # b's best proposal is a's; the sum is best with a -> 1, b -> 0
                  [0.05, 0.1, 0.08]])  # c resembles nothing
    out = {i.name: i for i in assign(names, S, 0.3)}
    assert out["a"].proposal == 1 and out["b"].proposal == 0
    assert out["c"].proposal is None and out["c"].reason.startswith("not in view")
    assert abs(out["a"].similarity - 0.8) < 1e-12


def test_more_references_than_proposals_and_no_proposal_at_all():
    out = assign(["a", "b"], np.array([[0.9], [0.8]]), 0.3)
    assert out[0].proposal == 0 and out[1].proposal is None
    assert "another object" in out[1].reason
    none = assign(["a"], np.zeros((1, 0)), 0.3)
    assert none[0].proposal is None and "no object candidate" in none[0].reason
