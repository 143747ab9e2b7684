"""Object catalogue: fixed BOP id mapping, units, colours, user meshes."""

from __future__ import annotations

import numpy as np

from sinref_app.sim.objects import USER_FIRST_ID, load_asset, resolve_objects


def test_catalogue_ids_are_fixed_and_documented():
    specs = resolve_objects(["ycb", "lm"])
    ids = {s.name: s.obj_id for s in specs}
    assert ids["002_master_chef_can"] == 21 and ids["035_power_drill"] == 30
    assert sorted(v for k, v in ids.items() if k.startswith("lm_")) == [1, 5, 6, 8, 9, 10, 11, 12]
    assert len(ids) == 18


def test_lm_models_are_converted_from_mm_and_keep_their_colours():
    ape = load_asset(resolve_objects(["lm:ape"])[0])
    assert 0.09 < np.ptp(ape.vertices, axis=0).max() < 0.1  # BOP ape is ~92 mm tall
    assert ape.vertex_colors.mean(0)[0] > ape.vertex_colors.mean(0)[2]  # the ape is brown/red
    assert abs(ape.diameter - 0.102099) < 0.002


def test_user_mesh_in_mm_gets_a_user_id_and_metres(tmp_path):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(60.0, 40.0, 20.0)  # millimetres
    mesh.paint_uniform_color([0.1, 0.6, 0.2])
    path = tmp_path / "part.ply"
    o3d.io.write_triangle_mesh(str(path), mesh)
    spec = resolve_objects([str(path)])[0]
    assert spec.obj_id == USER_FIRST_ID and spec.source == "user"
    a = load_asset(spec)
    assert np.allclose(np.ptp(a.vertices, axis=0), [0.06, 0.04, 0.02], atol=1e-6)
    assert np.allclose(a.vertex_colors, [0.1, 0.6, 0.2], atol=0.01)
    assert abs(a.diameter - np.sqrt(0.06**2 + 0.04**2 + 0.02**2)) < 1e-6
