"""Proposals, identification and find_objects on a simulated cluttered table (the pybullet cell).

Three objects (a printed cracker box, a soup can, the LineMOD glue) rest on the cell's table next
to the calibration board, rendered at half resolution. References come from one oblique teach
view per object (its renderer mask stands in for the annotator's, as in the demo); the query
views are other viewpoints. The renderer's segmentation scores the answers and is never given to
the code under test.
"""

import numpy as np
import pytest

from sinref_app.geometry.transforms import invert_T, look_at

URL = "sim://percept?objects=ycb:003,ycb:005,lm:11&scale=0.5"
QUERY_VIEWS = [(150.0, 75.0, 0.5), (200.0, 40.0, 0.8)]  # azimuth, elevation (deg), distance (m)


def _view(cell, intr, target, az, el, dist):
    from sinref_app.sim.render import Light, render

    a, e = np.radians(az), np.radians(el)
    eye = np.asarray(target) + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    T_cam2world = look_at(eye, target, up=(0.0, 0.0, 1.0))
    return T_cam2world, render(cell.client, intr, T_cam2world, light=Light())


@pytest.fixture(scope="module")
def cell_and_refs():
    from sinref_app.drivers.sim.cell import CellConfig, SimCell
    from sinref_app.io.reference import ReferenceRecord
    from sinref_app.sim.objects import load_asset, resolve_objects
    from sinref_app.sim.render import L515_COLOR_640x480

    cell = SimCell(CellConfig.from_url(URL))
    intr = L515_COLOR_640x480.scaled(cell.config.image_scale)
    assets = {a.name: a for a in (load_asset(s) for s in resolve_objects(list(cell.config.objects)))}
    refs = {}
    for name, body in cell.objects.items():
        centre = cell.object_pose(name)[:3, 3] * [1.0, 1.0, 0.0]
        T_c2w, res = _view(cell, intr, centre, 180.0, 50.0, 0.45)
        a = assets[name]
        refs[name] = ReferenceRecord(name=name, rgb=res.rgb, depth_m=res.depth_m, mask=res.seg == body, intrinsics=intr,
                                     T_obj2cam=invert_T(T_c2w) @ cell.object_pose(name), box_size_m=a.bbox_size,
                                     box_center_m=a.bbox_min + a.bbox_size / 2)
    yield cell, intr, refs
    cell.close()


def _target():
    from sinref_app.sim.scene import SCENE_CENTRE

    return SCENE_CENTRE - [0.05, 0.0, 0.0]


@pytest.mark.parametrize("view", QUERY_VIEWS)
def test_every_object_gets_a_proposal_and_its_name(cell_and_refs, view):
    from sinref_app.perception import find_objects, mask_iou

    cell, intr, refs = cell_and_refs
    _, res = _view(cell, intr, _target(), *view)
    found = find_objects(refs, res.rgb, res.depth_m, intr, None)
    assert [o.name for o in found.objects] == list(refs)
    for name, body in cell.objects.items():
        gt = res.seg == body
        assert gt.sum() > 100, f"{name} should be in view"
        # a class-agnostic proposal covers it ...
        assert max(mask_iou(p.mask, gt) for p in found.proposals) >= 0.5, name
        # ... and identification gives that object's name to it (and to no other)
        obj = found.by_name()[name]
        assert obj.mask is not None, f"{name}: {obj.reason}"
        assert mask_iou(obj.mask, gt) >= 0.5, name
        assert 0.0 < obj.identity_score <= 1.0
    assert set(found.timings) >= {"proposals", "identify", "poses", "total"}


def test_an_object_taken_away_is_not_in_view_and_the_others_are_found(cell_and_refs):
    import pybullet as p

    from sinref_app.perception import find_objects, mask_iou
    from sinref_app.sim.scene import PARK_POSITION

    cell, intr, refs = cell_and_refs
    gone = "005_tomato_soup_can"
    body = cell.objects[gone]
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cell.client)
    p.resetBasePositionAndOrientation(body, PARK_POSITION, quat, physicsClientId=cell.client)
    try:
        _, res = _view(cell, intr, _target(), *QUERY_VIEWS[1])
        assert not np.any(res.seg == body)
        found = find_objects(refs, res.rgb, res.depth_m, intr, None).by_name()
    finally:
        p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=cell.client)
    assert found[gone].mask is None and found[gone].estimate is None
    assert found[gone].reason.startswith("not in view")
    for name in refs:
        if name != gone:
            assert found[name].mask is not None and mask_iou(found[name].mask, res.seg == cell.objects[name]) >= 0.5


def test_find_objects_estimates_poses_on_its_own_masks(cell_and_refs):
    from sinref_app.app.estimators import make_estimator
    from sinref_app.geometry.transforms import apply_T
    from sinref_app.perception import find_objects

    cell, intr, refs = cell_and_refs
    T_c2w, res = _view(cell, intr, _target(), *QUERY_VIEWS[1])
    stages = []
    found = find_objects(refs, res.rgb, res.depth_m, intr, make_estimator("geometric"),
                         progress=lambda msg, frac: stages.append((msg, frac)))
    box = found.by_name()["003_cracker_box"]
    assert box.ok, box.reason
    ref = refs["003_cracker_box"]
    T_gt = invert_T(T_c2w) @ cell.object_pose("003_cracker_box")
    err = np.linalg.norm(apply_T(box.estimate.T_obj2cam, [ref.box_center_m])[0] - apply_T(T_gt, [ref.box_center_m])[0])
    # a printed box from another side of the table: the centre within 2 cm (a tenth of its 21 cm
    # side), what a grasp at the centre tolerates
    assert err < 0.02
    fr = [f for _, f in stages]
    assert fr == sorted(fr) and fr[-1] == 1.0 and stages[0][0] == "proposals"


def test_cancel_stops_before_the_poses(cell_and_refs):
    from sinref_app.app.estimators import make_estimator
    from sinref_app.perception import find_objects

    cell, intr, refs = cell_and_refs
    _, res = _view(cell, intr, _target(), *QUERY_VIEWS[0])
    calls = iter(range(100))
    found = find_objects(refs, res.rgb, res.depth_m, intr, make_estimator("geometric"), cancel=lambda: next(calls) >= 1)
    assert found.cancelled
    assert all(o.estimate is None for o in found.objects)
    assert all(o.reason == "cancelled" or o.reason.startswith("not in view") for o in found.objects)


def test_a_part_standing_on_a_block_is_found_apart_from_the_block(cell_and_refs):
    """The soup can lifted onto a plain block (a prop nobody onboarded, another colour): its
    proposal must be the can, not the can and the block as one thing (non-planar grasp trials)."""
    import pybullet as p

    from sinref_app.geometry.transforms import make_T
    from sinref_app.perception import find_objects, mask_iou
    from sinref_app.sim.scene import Prop, add_prop

    cell, intr, refs = cell_and_refs
    name = "005_tomato_soup_can"
    body = cell.objects[name]
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cell.client)
    x, y = cell.object_pose(name)[:2, 3]
    h = 0.07
    block = add_prop(cell.client, Prop((0.034, 0.034, h / 2), make_T(np.eye(3), [x, y, h / 2]), rgba=(0.35, 0.45, 0.85, 1.0)),
                     collision=False)
    p.resetBasePositionAndOrientation(body, [pos[0], pos[1], pos[2] + h], quat, physicsClientId=cell.client)
    try:
        for view in QUERY_VIEWS:
            _, res = _view(cell, intr, _target(), *view)
            gt, prop = res.seg == body, res.seg == block
            assert gt.sum() > 100 and prop.sum() > 100, "the can and its block should both be in view"
            found = find_objects(refs, res.rgb, res.depth_m, intr, None)
            can = found.by_name()[name]
            assert can.mask is not None, can.reason
            assert mask_iou(can.mask, gt) >= 0.5, view
            assert (can.mask & prop).sum() < 0.1 * can.mask.sum(), "the block is not part of the can"
            for other in refs:  # the other objects are still found
                assert mask_iou(found.by_name()[other].mask, res.seg == cell.objects[other]) >= 0.5, other
    finally:
        p.removeBody(block, physicsClientId=cell.client)
        p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=cell.client)
