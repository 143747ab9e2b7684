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


def test_two_references_never_get_candidates_that_share_a_piece():
    # candidates: 0 = piece A, 1 = piece B, 2 = A and B together (an object cut at its crease)
    atoms = [frozenset({0}), frozenset({1}), frozenset({0, 1})]
    names = ["cat", "duck"]
    S = np.array([[0.30, 0.30, 0.95],   # the cat is the union
                  [0.10, 0.25, 0.20]])  # the duck looks a little like piece B
    out = {i.name: i for i in assign(names, S, 0.16, atoms)}
    assert out["cat"].proposal == 2
    assert out["duck"].proposal is None  # piece B is part of the cat's candidate
    assert out["duck"].reason.startswith("not in view")
    # without the pieces the best sum would give both a proposal (cat 2, duck 1)
    plain = {i.name: i for i in assign(names, S, 0.16)}
    assert plain["cat"].proposal == 2 and plain["duck"].proposal == 1


def test_pieces_of_a_split_go_to_two_references_when_that_fits_best():
    # a part on its prop: the part and the prop are two objects, the whole fits neither well
    atoms = [frozenset({0}), frozenset({1}), frozenset({0, 1})]
    S = np.array([[0.90, 0.05, 0.30],
                  [0.05, 0.80, 0.25]])
    out = assign(["part", "prop"], S, 0.16, atoms)
    assert [o.proposal for o in out] == [0, 1]


def test_a_threshold_per_proposal():
    # a piece of a split component (the block under a part) must be a better match than a whole one
    S = np.array([[0.19, 0.0], [0.0, 0.19]])
    out = assign(["a", "b"], S, np.array([0.16, 0.21]))
    assert out[0].proposal == 0
    assert out[1].proposal is None and "0.21" in out[1].reason
