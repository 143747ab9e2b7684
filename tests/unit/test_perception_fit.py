"""The fit of a posed reference (explained, inside, consistent), the reference-guided mask, and the
one-to-one assignment's rule that two objects never get one region."""

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import make_T
from sinref_app.io.reference import ReferenceRecord
from sinref_app.perception.fit import guided_mask, score_fit
from sinref_app.perception.identify import assign

K = CameraIntrinsics(fx=300.0, fy=300.0, cx=80.0, cy=60.0, width=160, height=120)


def _frame(patches):
    """rgb, depth (metres) of fronto-parallel square patches [(x0, y0, x1, y1, z, colour)] on a wall at 0.8 m."""
    depth = np.full((K.height, K.width), 0.8)
    rgb = np.full((K.height, K.width, 3), 90, np.uint8)
    for x0, y0, x1, y1, z, c in patches:
        depth[y0:y1, x0:x1] = z
        rgb[y0:y1, x0:x1] = c
    return rgb, depth


def _reference(x0, y0, x1, y1, z, colour):
    rgb, depth = _frame([(x0, y0, x1, y1, z, colour)])
    mask = np.zeros(depth.shape, bool)
    mask[y0:y1, x0:x1] = True
    # the object frame is the camera frame of the reference view (T_obj2cam = identity)
    return ReferenceRecord(name="ref", rgb=rgb, depth_m=depth, mask=mask, intrinsics=K, T_obj2cam=np.eye(4),
                           box_size_m=np.array([0.06, 0.06, 0.01])), mask


def test_the_right_pose_explains_its_region_and_a_shifted_one_does_not():
    ref, mask = _reference(60, 40, 100, 80, 0.5, (200, 40, 40))
    rgb, depth = ref.rgb, ref.depth_m
    good = score_fit(ref, np.eye(4), rgb, depth, K, mask)
    assert good.explained > 0.95 and good.inside > 0.95 and good.consistent > 0.95 and good.colour > 0.9
    # 3 cm sideways: half the posed points land on the wall behind (hidden) or beside the region
    shifted = score_fit(ref, make_T(np.eye(3), [0.03, 0.0, 0.0]), rgb, depth, K, mask)
    assert shifted.value < 0.7 * good.value
    # 5 cm nearer the camera: the camera sees the patch through the posed points (free space)
    nearer = score_fit(ref, make_T(np.eye(3), [0.0, 0.0, -0.05]), rgb, depth, K, mask)
    assert nearer.consistent < 0.2 and nearer.value < 0.2 * good.value
    assert score_fit(ref, None, rgb, depth, K, mask).value == 0.0


def test_a_piece_or_a_merge_fits_worse_than_the_whole_region():
    ref, mask = _reference(60, 40, 100, 80, 0.5, (200, 40, 40))
    whole = score_fit(ref, np.eye(4), ref.rgb, ref.depth_m, K, mask)
    half = mask.copy()
    half[:, 80:] = False
    piece = score_fit(ref, np.eye(4), ref.rgb, ref.depth_m, K, half)
    assert piece.inside < 0.6 and piece.value < 0.7 * whole.value
    # the region merged with a neighbour at the same depth
    rgb, depth = _frame([(60, 40, 100, 80, 0.5, (200, 40, 40)), (100, 40, 140, 80, 0.5, (40, 200, 40))])
    merged = np.zeros_like(mask)
    merged[40:80, 60:140] = True
    fit = score_fit(ref, np.eye(4), rgb, depth, K, merged)
    assert fit.explained < 0.6 and fit.value < 0.7 * whole.value
    # ... and the reference-guided mask cuts the neighbour away
    g = guided_mask(fit, merged, depth)
    assert g is not None
    assert (g & mask).sum() > 0.95 * mask.sum()
    assert (g & ~mask).sum() < 0.2 * mask.sum()


def test_the_assignment_never_gives_two_objects_one_region():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n_ref, n_atoms = int(rng.integers(1, 6)), int(rng.integers(1, 6))
        # candidates: single pieces and random unions of pieces
        cands = [frozenset([a]) for a in range(n_atoms)]
        for _ in range(int(rng.integers(0, 6))):
            cands.append(frozenset(int(a) for a in rng.choice(n_atoms, size=int(rng.integers(1, n_atoms + 1)), replace=False)))
        S = rng.random((n_ref, len(cands)))
        names = [f"r{i}" for i in range(n_ref)]
        ids = assign(names, S, 0.2, cands)
        used = [cands[d.proposal] for d in ids if d.proposal is not None]
        for a in range(len(used)):
            for b in range(a + 1, len(used)):
                assert not (used[a] & used[b]), (used, S)
        assert all(d.proposal is None or S[names.index(d.name), d.proposal] >= 0.2 for d in ids)


def test_only_the_pairs_look_leaves_open_are_posed():
    from sinref_app.perception.fit_assign import open_pairs

    thr = np.full(3, 0.16)
    # reference 0 is clearly candidate 0; reference 1 has candidate 1 and a look-alike candidate 2;
    # reference 2 looks a little like candidate 1 too
    S = np.array([[0.90, 0.10, 0.05],
                  [0.05, 0.80, 0.70],
                  [0.02, 0.45, 0.10]])
    assigned = [(0, 0), (1, 1)]
    rivals = open_pairs(S, thr, assigned, 0.5, set(assigned), budget=6)
    assert rivals == [(1, 2), (2, 1)]  # the most similar first; nothing for the clear-cut pair
    assert open_pairs(S, thr, assigned, 0.5, set(assigned), budget=1) == [(1, 2)]
    assert open_pairs(S, thr, assigned, 0.5, set(assigned) | {(1, 2)}, budget=6) == [(2, 1)]
    # below the look threshold a pair is never open
    assert open_pairs(S, np.full(3, 0.5), assigned, 0.5, set(assigned), budget=6) == [(1, 2)]
