"""Proposals on hand-made depth images: a table plane seen obliquely with boxes on it."""

import numpy as np
import pytest

from sinref_app.errors import IntrinsicsError, InvalidDepthError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.perception.proposals import ProposalConfig, mask_iou, propose_instances

K = CameraIntrinsics(300.0, 300.0, 160.0, 120.0, 320, 240)


def _ray_dirs():
    v, u = np.indices((K.height, K.width), dtype=np.float64)
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    return d


def _scene(boxes):
    """Depth (m) of a table plane 0.6 m ahead, tilted 30 degrees, with axis-aligned boxes standing
    on it (each (centre_x, centre_y on the table, size_x, size_y, height[, base height]) in metres;
    a base above 0 stands the box on another one), ray-cast; and each box's true mask."""
    tilt = np.radians(30.0)
    n = np.array([0.0, -np.cos(tilt), -np.sin(tilt)])  # table normal, towards the camera
    p0 = np.array([0.0, 0.0, 0.6])
    ex = np.array([1.0, 0.0, 0.0])
    ey = np.cross(n, ex)
    d = _ray_dirs()
    t_table = (p0 @ n) / (d @ n)
    depth = t_table.copy()  # z component of d is 1, so t is the depth
    label = np.zeros(depth.shape, int)
    for k, (cx, cy, sx, sy, h, *base) in enumerate(boxes, start=1):
        z0 = base[0] if base else 0.0
        c = p0 + cx * ex + cy * ey
        # slab intersection of each ray with the box (axes ex, ey, n)
        axes = np.stack([ex, ey, n])
        lo = np.array([-sx / 2, -sy / 2, z0])
        hi = np.array([sx / 2, sy / 2, z0 + h])
        o = -c @ axes.T  # camera origin in box coordinates
        dir_b = d @ axes.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - o) / dir_b
            t2 = (hi - o) / dir_b
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < depth)
        depth[hit] = tmin[hit]
        label[hit] = k
    return depth, label


def _rgb(label, colours):
    rgb = np.full(label.shape + (3,), 120, np.uint8)
    for k, c in enumerate(colours, start=1):
        rgb[label == k] = c
    return rgb


def test_separate_boxes_are_separate_proposals():
    depth, label = _scene([(-0.12, 0.0, 0.06, 0.06, 0.05), (0.1, 0.05, 0.08, 0.05, 0.03)])
    props = propose_instances(_rgb(label, [(200, 30, 30), (30, 200, 30)]), depth, K)
    assert len(props) == 2
    for k in (1, 2):
        assert max(mask_iou(p.mask, label == k) for p in props) > 0.9
    for p in props:
        assert p.mask.dtype == bool and p.mask.shape == depth.shape
        x, y, w, h = p.bbox
        ys, xs = np.nonzero(p.mask)
        assert (x, y, w, h) == (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
        assert p.n_points == int((p.mask & (depth > 0)).sum())
        assert 0.0 <= p.score <= 1.0


def test_touching_boxes_of_different_height_are_split_by_the_depth_edge():
    # two boxes side by side, touching: one 8 cm tall, one 3 cm and set back 2 cm, the same grey
    # (with flush fronts of one grey nothing in depth or colour would tell them apart)
    depth, label = _scene([(-0.04, 0.0, 0.08, 0.06, 0.08), (0.04, 0.02, 0.08, 0.06, 0.03)])
    assert np.any(label == 1) and np.any(label == 2)
    props = propose_instances(_rgb(label, [(150, 150, 150), (150, 150, 150)]), depth, K)
    for k in (1, 2):
        assert max(mask_iou(p.mask, label == k) for p in props) > 0.7, k


@pytest.mark.parametrize("along", [-0.04, 0.0])
def test_a_part_standing_on_a_block_is_a_candidate_of_its_own(along):
    # a 6 x 5 x 6 cm part on a 14 x 14 x 6 cm block, both the same grey: in the middle of the top
    # face, and 5 mm from the face the camera sees (its front nearly flush with the block's)
    depth, label = _scene([(0.0, 0.0, 0.14, 0.14, 0.06), (0.0, along, 0.06, 0.05, 0.06, 0.06)])
    rgb = _rgb(label, [(150, 150, 150), (150, 150, 150)])
    cfg = ProposalConfig(alternatives_max_m=0.3)
    props = propose_instances(rgb, depth, K, config=cfg)
    part = max(props, key=lambda p: mask_iou(p.mask, label == 2))
    block = max(props, key=lambda p: mask_iou(p.mask, label == 1))
    assert mask_iou(part.mask, label == 2) > 0.85
    assert mask_iou(block.mask, label == 1) > 0.85
    assert not part.atoms & block.atoms  # both can be objects at once
    # the whole (block and part) stays a candidate made of both pieces
    whole = max(props, key=lambda p: mask_iou(p.mask, label > 0))
    assert mask_iou(whole.mask, label > 0) > 0.9 and whole.atoms >= part.atoms | block.atoms


def test_without_alternatives_the_proposals_are_a_partition():
    depth, label = _scene([(0.0, 0.0, 0.14, 0.14, 0.06), (0.0, 0.0, 0.06, 0.05, 0.06, 0.06), (0.2, 0.05, 0.05, 0.05, 0.05)])
    props = propose_instances(_rgb(label, [(150, 150, 150)] * 3), depth, K)
    assert all(len(p.atoms) == 1 for p in props)
    total = np.sum([p.mask for p in props], axis=0)
    assert total.max() == 1  # no pixel in two proposals


def test_a_convex_box_alone_is_not_cut_by_the_support_split():
    for box in [(0.0, 0.0, 0.1, 0.06, 0.04), (0.0, 0.0, 0.06, 0.06, 0.12)]:
        depth, label = _scene([box])
        props = propose_instances(_rgb(label, [(40, 40, 200)]), depth, K, config=ProposalConfig(alternatives_max_m=0.3))
        assert len(props) == 1 and mask_iou(props[0].mask, label == 1) > 0.9


def test_holes_in_the_depth_are_closed_in_the_mask():
    depth, label = _scene([(0.0, 0.0, 0.1, 0.08, 0.05)])
    ys, xs = np.nonzero(label == 1)
    cy, cx = int(ys.mean()), int(xs.mean())
    depth[cy - 3:cy + 3, cx - 3:cx + 3] = 0.0  # a dark print the sensor does not measure
    props = propose_instances(_rgb(label, [(40, 40, 200)]), depth, K)
    assert len(props) == 1
    assert props[0].mask[cy, cx]
    assert mask_iou(props[0].mask, label == 1) > 0.9


def test_an_empty_table_has_no_proposal_and_flat_prints_are_not_objects():
    depth, label = _scene([])
    rgb = _rgb(label, [])
    rgb[100:140, 100:200] = (250, 250, 0)  # a printed sticker on the table: colour, no height
    assert propose_instances(rgb, depth, K) == []


def test_centroid_and_extent_are_metric():
    depth, label = _scene([(0.0, 0.0, 0.1, 0.06, 0.04)])
    (p,) = propose_instances(_rgb(label, [(0, 0, 255)]), depth, K)
    # the visible top and front of a 10 x 6 x 4 cm box: its longest extent is about 10 cm
    assert 0.08 < p.extent_m[0] < 0.12
    assert p.extent_m[0] >= p.extent_m[1] >= p.extent_m[2]
    assert 0.5 < p.centroid_cam[2] < 0.7


def test_bad_input_is_a_typed_error():
    depth, label = _scene([(0.0, 0.0, 0.1, 0.06, 0.04)])
    rgb = _rgb(label, [(0, 0, 255)])
    with pytest.raises(InvalidDepthError):
        propose_instances(rgb, np.zeros_like(depth), K)
    with pytest.raises(InvalidDepthError):
        propose_instances(rgb, np.full_like(depth, np.nan), K)
    with pytest.raises(IntrinsicsError):
        propose_instances(rgb[:100], depth[:100], K)
