"""Mesh folders as users keep them: flat, one subfolder per object, BOP models, collections."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sinref_app.errors import MissingFileError, SimulationError
from sinref_app.sim.objects import USER_FIRST_ID, find_meshes, load_asset, resolve_objects


def _box_obj(path: Path, size: float) -> Path:
    """A closed axis-aligned box of side ``size`` (file units) as OBJ."""
    path.parent.mkdir(parents=True, exist_ok=True)
    v = [(x, y, z) for x in (0, size) for y in (0, size) for z in (0, size)]
    f = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join("f " + " ".join(map(str, q)) + "\n" for q in f))
    return path


def _box_ply(path: Path, size: float) -> Path:
    import open3d as o3d

    path.parent.mkdir(parents=True, exist_ok=True)
    o3d.io.write_triangle_mesh(str(path), o3d.geometry.TriangleMesh.create_box(size, size, size), write_ascii=True)
    return path


def test_folder_of_object_subfolders(tmp_path):
    _box_obj(tmp_path / "can" / "textured.obj", 0.07)
    _box_obj(tmp_path / "can" / "textured_vhacd.obj", 0.07)  # a collision proxy beside it: not an object
    _box_ply(tmp_path / "bracket" / "bracket.ply", 120.0)  # millimetres
    _box_obj(tmp_path / "drill" / "google_16k" / "textured.obj", 0.2)  # the YCB download's layout
    (tmp_path / "notes").mkdir()
    said: list[str] = []
    specs = resolve_objects([str(tmp_path)], log=said.append)
    assert [s.name for s in specs] == ["bracket", "can", "drill"]
    assert [s.obj_id for s in specs] == [USER_FIRST_ID, USER_FIRST_ID + 1, USER_FIRST_ID + 2]
    assert specs[1].mesh_path.name == "textured.obj" and specs[2].mesh_path.parent.name == "google_16k"
    assert specs[0].scale == (1e-3,) * 3 and specs[1].scale == (1.0,) * 3  # 120 units -> mm, 0.07 -> m
    assert np.allclose(np.ptp(load_asset(specs[0]).vertices, axis=0), 0.12)
    text = "\n".join(said)
    assert "3 object(s)" in text and "subfolder" in text and "notes/: no .obj/.ply mesh, skipped" in text
    assert "millimetres (guessed" in text and "metres (guessed" in text


def test_flat_folder_and_explicit_units(tmp_path):
    _box_obj(tmp_path / "a.obj", 3.0)  # 3 units: guessed metres; told mm it is 3 mm
    _box_ply(tmp_path / "b.ply", 3.0)
    assert [s.scale[0] for s in resolve_objects([str(tmp_path)])] == [1.0, 1.0]
    specs = resolve_objects([str(tmp_path)], units="mm")
    assert [s.name for s in specs] == ["a", "b"] and all(s.scale == (1e-3,) * 3 for s in specs)
    with pytest.raises(SimulationError, match="mesh units"):
        resolve_objects([str(tmp_path)], units="inch")


def test_bop_models_folder_is_millimetres(tmp_path):
    for i in (1, 5):
        _box_ply(tmp_path / "models" / f"obj_{i:06d}.ply", 50.0 + i)
    (tmp_path / "models" / "models_info.json").write_text("{}")
    said: list[str] = []
    specs = resolve_objects([str(tmp_path)], log=said.append)
    assert [s.name for s in specs] == ["obj_000001", "obj_000005"]
    assert all(s.scale == (1e-3,) * 3 for s in specs) and "BOP models" in "\n".join(said)


def test_collection_of_collections(tmp_path):
    _box_obj(tmp_path / "ycb" / "mug" / "textured.obj", 0.1)
    _box_ply(tmp_path / "lm" / "models" / "obj_000002.ply", 80.0)
    found, _ = find_meshes(tmp_path)
    assert sorted((f.name, f.layout) for f in found) == [("lm_obj_000002", "bop"), ("mug", "subfolder")]


def test_a_folder_without_meshes_says_what_was_expected(tmp_path):
    (tmp_path / "empty_object").mkdir()
    (tmp_path / "readme.txt").write_text("no meshes here")
    with pytest.raises(MissingFileError, match=r"object subfolders .*<name>/textured.obj.*BOP models"):
        resolve_objects([str(tmp_path)])
    with pytest.raises(MissingFileError, match="not found"):
        resolve_objects([str(tmp_path / "nope")])


def test_the_shared_ycb_folder_reads_as_ten_objects(shared_data):
    specs = resolve_objects([str(shared_data / "objects" / "ycb")])
    assert len(specs) == 10 and all(s.mesh_path.name == "textured.obj" and s.scale == (1.0,) * 3 for s in specs)
    assert specs[0].name == "002_master_chef_can" and specs[0].mass_kg == pytest.approx(0.414)


def test_synth_renders_a_folder_of_object_subfolders(tmp_path, capsys):
    from sinref_app.cli.main import main

    _box_obj(tmp_path / "meshes" / "cube" / "textured.obj", 0.06)
    _box_ply(tmp_path / "meshes" / "block" / "block.ply", 50.0)
    rc = main(["synth", "--objects", str(tmp_path / "meshes"), "--out", str(tmp_path / "ds"), "--scenes", "1",
               "--frames", "1", "--image-scale", "0.5", "--workers", "1", "--no-board"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "2 object(s) (subfolder layout): block, cube" in out
    assert sorted(p.name for p in (tmp_path / "ds" / "models").glob("obj_*.ply")) == ["obj_000101.ply", "obj_000102.ply"]
