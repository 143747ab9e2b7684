"""The verifier's procedural training objects: deterministic, closed outward-facing meshes, readable as user meshes."""

import numpy as np
import pytest

from sinref_app.errors import InputError
from sinref_app.sim.procedural import box_mesh, cylinder_mesh, write_objects


def _signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def test_box_and_cylinder_meshes_enclose_their_volume_facing_outwards():
    V, UV, F = box_mesh((0.1, 0.2, 0.05))
    assert _signed_volume(V, F) == pytest.approx(0.1 * 0.2 * 0.05, rel=1e-9)  # positive: normals point out
    assert np.allclose(V.max(0), [0.05, 0.1, 0.025]) and np.allclose(V.min(0), [-0.05, -0.1, -0.025])
    assert UV.min() >= 0.0 and UV.max() <= 1.0
    V, UV, F = cylinder_mesh(0.03, 0.1)
    n = 48  # a 48-gon prism's volume
    assert _signed_volume(V, F) == pytest.approx(0.5 * n * 0.03**2 * np.sin(2 * np.pi / n) * 0.1, rel=1e-9)
    assert UV.min() >= 0.0 and UV.max() <= 1.0


def test_objects_are_deterministic_from_the_seed_and_found_as_user_meshes(tmp_path):
    from sinref_app.sim.objects import find_meshes

    a = write_objects(tmp_path / "a", 3, seed=4)
    b = write_objects(tmp_path / "b", 3, seed=4)
    c = write_objects(tmp_path / "c", 3, seed=5)
    assert [o.kind for o in a] == ["box", "cylinder", "box"]
    for oa, ob, oc in zip(a, b, c):
        assert oa.mesh_path.read_bytes() == ob.mesh_path.read_bytes()
        assert (oa.mesh_path.parent / "texture.png").read_bytes() == (ob.mesh_path.parent / "texture.png").read_bytes()
        assert oa.size_m != oc.size_m
    found, _ = find_meshes(tmp_path / "a")
    assert sorted(f.path for f in found) == sorted(o.mesh_path for o in a)
    with pytest.raises(InputError):
        write_objects(tmp_path / "d", 0, seed=1)
