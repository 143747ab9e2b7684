"""Physics settling: objects come to rest stably on the table; non-planar props hold objects tilted."""

from __future__ import annotations

import numpy as np

from sinref_app.geometry.transforms import make_T, rotvec_to_R
from sinref_app.sim.objects import load_asset, resolve_objects
from sinref_app.sim.randomiser import LayoutConfig, face_down_rotation, rest_height, sample_layout
from sinref_app.sim.scene import Placement, settle


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_objects_settle_stably_on_the_table():
    assets = [load_asset(s) for s in resolve_objects(["ycb:003_cracker_box", "ycb:005_tomato_soup_can", "lm:cat"])]
    placements = []
    for i, a in enumerate(assets):
        R = rotvec_to_R([0, 0, 0.7 * i]) @ face_down_rotation(5)  # resting on the -z face
        placements.append(Placement(a, "planar", make_T(R, [0.45 + 0.15 * i, 0.1 * (i - 1), rest_height(a, R) + 0.01])))
    res = settle(placements, [])
    assert res.steps < 720  # came to rest before the time limit
    for so, pl in zip(res.objects, placements):
        assert so.on_table and so.planar and so.supports == ("table",), so.placement.asset.name
        # lowest hull point touches the table top (z = 0) within contact tolerance
        P = so.placement.asset.hull_vertices @ so.T_obj2world[:3, :3].T + so.T_obj2world[:3, 3]
        assert abs(P[:, 2].min()) < 0.004
        assert np.linalg.norm(so.T_obj2world[:2, 3] - pl.T_init[:2, 3]) < 0.03
    # stable: settling again from the resting poses moves nothing noticeably
    again = settle([Placement(so.placement.asset, "planar", so.T_obj2world) for so in res.objects], [])
    for a, b in zip(res.objects, again.objects):
        assert np.linalg.norm(a.T_obj2world[:3, 3] - b.T_obj2world[:3, 3]) < 0.002
        assert _angle_deg(a.T_obj2world[:3, :3], b.T_obj2world[:3, :3]) < 1.0


def test_nonplanar_layout_keeps_objects_off_a_flat_rest():
    assets = [load_asset(s) for s in resolve_objects(["ycb:004_sugar_box", "ycb:008_pudding_box", "lm:glue"])]
    rng = np.random.default_rng(11)
    placements, props = sample_layout(rng, assets, [], LayoutConfig(nonplanar_fraction=1.0))
    assert props and all(p.kind in ("tilted", "leaning", "stacked") for p in placements)
    res = settle(placements, props)
    nonplanar = [so for so in res.objects if so.on_table and not so.planar]
    assert len(nonplanar) >= 2
    for so in nonplanar:
        assert any(s.startswith(("prop", "obj")) for s in so.supports)


def test_touching_neighbours_stay_planar_and_stacked_objects_do_not():
    box, can = (load_asset(s) for s in resolve_objects(["ycb:004_sugar_box", "ycb:007_tuna_fish_can"]))
    R = face_down_rotation(5)
    h = rest_height(box, R)
    half_x = float((box.hull_vertices @ R.T)[:, 0].max())
    T_box = make_T(R, [0.5, 0.0, h + 0.002])
    T_side = make_T(R, [0.5 + 2 * half_x + 0.001, 0.0, h + 0.002])  # a second box touching it
    top = float((box.hull_vertices @ R.T)[:, 2].max()) + h
    T_can = make_T(np.eye(3), [0.5, 0.0, top + rest_height(can, np.eye(3)) + 0.003])  # on top of the first box
    res = settle([Placement(box, "planar", T_box), Placement(box, "planar", T_side), Placement(can, "stacked", T_can)], [])
    first, second, stacked = res.objects
    assert first.planar and second.planar
    assert not stacked.planar and stacked.T_obj2world[2, 3] > 0.05
