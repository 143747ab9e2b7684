"""Object catalogue for the simulated cell: meshes, BOP ids, models and pybullet bodies.

Sources
-------
- ``ycb``: the 10 textured YCB objects in ``shared/data/objects/ycb/<name>/textured.obj`` (metres,
  original YCB frame). The model frame used here is the **YCB-Video** (PoseCNN / BOP YCB-V) frame,
  ``p_model = p_original + offset`` from ``original_to_ycbv_frame_offsets.json`` (rotation identity),
  so the origin lies near the object's centre.
- ``lm``: the 8 LineMOD(-Occluded) BOP models ``shared/data/objects/lm/models/obj_XXXXXX.ply``
  (millimetres, BOP LM frame) with per-vertex colours; symmetries from their ``models_info.json``.
- ``pybullet``: a few textured or coloured meshes shipped with ``pybullet_data`` (duck, jenga block,
  mug, lego brick, teddy, procedural ``random_urdfs``), used as training objects and distractors.
- user meshes: any ``.obj`` (with ``.mtl``/texture) or ``.ply`` path, or a folder of them as users
  keep them (:func:`find_meshes`: flat, ``<name>/textured.obj``, ``<name>/*.obj|*.ply``, BOP
  ``models/obj_*.ply``); units given (``m``/``mm``) or guessed (mm if the bounding box is larger
  than 5 units; BOP models are mm), and said.

BOP obj_id mapping (fixed, documented, written to ``ROOT/objects.json``)
---------------------------------------------------------------------------
- LineMOD objects keep their LM ids: 1 ape, 5 can, 6 cat, 8 driller, 9 duck, 10 eggbox, 11 glue,
  12 holepuncher.
- YCB objects get ids 21..30 in sorted name order (002_master_chef_can = 21 ... 035_power_drill = 30).
- pybullet_data objects get ids 41.. in the order of :data:`PYBULLET_OBJECTS`.
- user meshes get ids 101.. in command-line order.

Symmetries: YCB objects are listed **without** symmetries (their textures break the cans' and boxes'
geometric symmetries, as in BOP's YCB-V); LM eggbox (10) and glue (11) carry BOP's discrete ones.

Collision shapes are the convex hull of each mesh (Bullet's GEOM_MESH for dynamic bodies); that is
exact for boxes, cans and bottles and keeps the other objects stable and graspable. pybullet_data
objects that ship a VHACD convex decomposition (duck, lego, mug, teddy) use it as a compound shape.
"""

from __future__ import annotations

import atexit
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from sinref_app.errors import CorruptFileError, MissingFileError, SimulationError

#: LineMOD object names by BOP id (LM / LM-O)
LM_NAMES = {1: "ape", 2: "benchvise", 4: "camera", 5: "can", 6: "cat", 8: "driller", 9: "duck",
            10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone"}

#: real YCB masses in kg (YCB object set paper, Calli et al. 2015)
YCB_MASS_KG = {
    "002_master_chef_can": 0.414, "003_cracker_box": 0.411, "004_sugar_box": 0.514,
    "005_tomato_soup_can": 0.349, "006_mustard_bottle": 0.603, "007_tuna_fish_can": 0.171,
    "008_pudding_box": 0.187, "009_gelatin_box": 0.097, "010_potted_meat_can": 0.370,
    "035_power_drill": 0.895,
}

YCB_FIRST_ID = 21
PYBULLET_FIRST_ID = 41
USER_FIRST_ID = 101

#: pybullet_data meshes: name -> (relative obj path, uniform scale, rpy of the mesh, rgba or None)
PYBULLET_OBJECTS: tuple[tuple[str, str, float, tuple[float, float, float], tuple[float, ...] | None], ...] = (
    ("duck", "duck.obj", 0.05, (0.0, 0.0, 0.0), None),
    ("jenga", "jenga/jenga.obj", 1.0, (0.0, 0.0, 0.0), None),  # anisotropic scale handled below
    ("mug", "objects/mug.obj", 1.0, (0.0, 0.0, 0.0), (1.0, 0.2, 0.2, 1.0)),
    ("lego", "lego/lego.obj", 0.1, (1.570796, 0.0, 0.0), (1.0, 1.0, 0.4, 1.0)),
    ("teddy", "teddy2_VHACD_CHs.obj", 0.1, (0.0, 0.0, 0.0), (1.0, 0.4, 0.4, 1.0)),
) + tuple(
    (f"random_{i:03d}", f"random_urdfs/{i:03d}/{i:03d}.obj", 0.015, (0.0, 0.0, 0.0), None) for i in range(10)
)
# jenga's URDF scales its unit block anisotropically to 15 x 5 x 3 cm
_ANISO_SCALE = {"jenga": (0.15, 0.05, 0.03)}
# convex decompositions shipped with pybullet_data (VHACD): used as compound collision shapes
_COLLISION_MESH = {"duck": "duck_vhacd.obj", "lego": "lego/lego_vhacd.obj", "mug": "objects/mug_col.obj",
                   "teddy": "teddy2_VHACD_CHs.obj"}
# random_urdfs colours are in the URDFs; read them at load time


def default_data_root() -> Path:
    """The shared third-party data folder (see :func:`sinref_app.paths.shared_data_root`)."""
    from sinref_app.paths import shared_data_root

    return shared_data_root()


def pybullet_data_root() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


@dataclass(frozen=True)
class ObjectSpec:
    """Where an object's mesh is and how it maps into its model frame (metres).

    ``p_model = R(rpy) @ (scale * p_mesh) + offset_m``.
    """

    name: str
    obj_id: int
    mesh_path: Path
    source: str  # "ycb" | "lm" | "pybullet" | "user"
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color_rgba: tuple[float, ...] | None = None
    mass_kg: float | None = None
    symmetries_discrete_mm: tuple[tuple[float, ...], ...] = ()
    collision_path: Path | None = None  # a convex decomposition (same units/frame as mesh_path)

    def to_json(self) -> dict:
        return {"name": self.name, "source": self.source, "mesh": str(self.mesh_path)}


# --------------------------------------------------------------------------------------------
# Catalogues


def ycb_specs(data_root: Path | None = None) -> list[ObjectSpec]:
    root = (data_root or default_data_root()) / "objects" / "ycb"
    if not root.is_dir():
        raise MissingFileError(f"YCB objects folder not found: {root}")
    offsets = json.loads((root / "original_to_ycbv_frame_offsets.json").read_text())["offsets_m"]
    names = sorted(p.name for p in root.iterdir() if (p / "textured.obj").is_file())
    return [
        ObjectSpec(n, YCB_FIRST_ID + i, root / n / "textured.obj", "ycb",
                   offset_m=tuple(offsets.get(n, (0.0, 0.0, 0.0))), mass_kg=YCB_MASS_KG.get(n))
        for i, n in enumerate(names)
    ]


def lm_specs(data_root: Path | None = None) -> list[ObjectSpec]:
    root = (data_root or default_data_root()) / "objects" / "lm" / "models"
    if not root.is_dir():
        raise MissingFileError(f"LineMOD models folder not found: {root}")
    info = json.loads((root / "models_info.json").read_text())
    out = []
    for p in sorted(root.glob("obj_*.ply")):
        oid = int(p.stem.split("_")[1])
        syms = tuple(tuple(float(x) for x in s) for s in info.get(str(oid), {}).get("symmetries_discrete", []))
        out.append(ObjectSpec(f"lm_{LM_NAMES.get(oid, oid)}", oid, p, "lm", scale=(1e-3,) * 3,
                              symmetries_discrete_mm=syms))
    return out


def _urdf_rgba(urdf: Path) -> tuple[float, ...] | None:
    import re

    if not urdf.is_file():
        return None
    m = re.search(r'<color\s+rgba="([^"]+)"', urdf.read_text())
    return tuple(float(x) for x in m.group(1).split()) if m else None


def pybullet_specs() -> list[ObjectSpec]:
    root = pybullet_data_root()
    out = []
    for i, (name, rel, s, rpy, rgba) in enumerate(PYBULLET_OBJECTS):
        path = root / rel
        if not path.is_file():
            continue
        if rgba is None and name.startswith("random_"):
            rgba = _urdf_rgba(path.with_suffix(".urdf"))
        scale = _ANISO_SCALE.get(name, (s, s, s))
        col = root / _COLLISION_MESH[name] if name in _COLLISION_MESH else None
        out.append(ObjectSpec(name, PYBULLET_FIRST_ID + i, path, "pybullet", scale=scale, rpy=rpy, color_rgba=rgba,
                              collision_path=col if col is not None and col.is_file() else None))
    return out


MESH_SUFFIXES = (".obj", ".ply")
# convex decompositions and collision proxies that sit next to a visual mesh: never the object
_NOT_VISUAL = ("vhacd", "collision", "_col.", "_col_", "convex")
MESH_UNITS = ("auto", "m", "mm")


def _unit_scale(path: Path, units: str) -> tuple[float, str]:
    """(scale to metres, how it was decided) for a user mesh in ``units`` ("auto", "m" or "mm")."""
    if units == "m":
        return 1.0, "metres (as told)"
    if units == "mm":
        return 1e-3, "millimetres (as told)"
    if units != "auto":
        raise SimulationError(f"mesh units must be one of {', '.join(MESH_UNITS)}, not {units!r}")
    V, _, _, _, _ = _read_mesh_raw(path)
    size = float((V.max(0) - V.min(0)).max())
    if not np.isfinite(size) or size <= 0:
        raise CorruptFileError(f"mesh {path} has no extent (bounding box {size!r})")
    if size > 5.0:  # a 5 m object is certainly in mm
        return 1e-3, f"millimetres (guessed: largest side {size:.4g} > 5 units)"
    return 1.0, f"metres (guessed: largest side {size:.4g} <= 5 units)"


def user_spec(path: Path, obj_id: int, *, name: str | None = None, units: str = "auto") -> ObjectSpec:
    """A user mesh as an object: ``units`` "auto" (mm when the bounding box is over 5 units), "m" or "mm"."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"object mesh not found: {path}")
    scale, _ = _unit_scale(path, units)
    name = name or path.stem
    return ObjectSpec(name, obj_id, path, "user", scale=(scale,) * 3, mass_kg=YCB_MASS_KG.get(name))


@dataclass(frozen=True)
class FoundMesh:
    """One object found in a mesh folder: its name, mesh file and the layout it was found in."""

    name: str
    path: Path
    layout: str  # "flat" | "subfolder" | "bop"
    units: str  # "auto" or "mm" (BOP models are millimetres by definition)


def _is_visual_mesh(p: Path) -> bool:
    n = p.name.lower()
    return p.is_file() and p.suffix.lower() in MESH_SUFFIXES and not n.startswith(".") \
        and not any(k in n for k in _NOT_VISUAL)


def _meshes_in(d: Path) -> list[Path]:
    try:
        return sorted((p for p in d.iterdir() if _is_visual_mesh(p)), key=lambda p: p.name)
    except OSError:
        return []


def _bop_models(d: Path) -> list[Path]:
    """BOP model files (``obj_XXXXXX.ply``) of ``d`` or ``d/models``."""
    for m in (d / "models", d):
        files = sorted(m.glob("obj_*.ply")) if m.is_dir() else []
        if files:
            return files
    return []


def _object_mesh(d: Path) -> Path | None:
    """The visual mesh of an object subfolder: ``textured.obj`` (YCB), else one in
    ``google_16k/`` (the YCB download's layout), else the first ``.obj`` then ``.ply`` in it."""
    for cand in (d / "textured.obj", d / "google_16k" / "textured.obj"):
        if cand.is_file():
            return cand
    files = _meshes_in(d)
    if not files and (d / "google_16k").is_dir():
        files = _meshes_in(d / "google_16k")
    files.sort(key=lambda p: (p.suffix.lower() != ".obj", p.name))
    return files[0] if files else None


def find_meshes(folder: Path, *, _depth: int = 0) -> tuple[list[FoundMesh], list[str]]:
    """(objects, notes): the meshes of a folder as users keep them, and what was skipped.

    Layouts read (together when a folder mixes them): a BOP models folder (``models/obj_*.ply``
    or ``obj_*.ply``, millimetres), a flat folder of ``.obj``/``.ply`` files (one object each),
    and a folder of object subfolders (``<name>/textured.obj``, ``<name>/google_16k/textured.obj``,
    ``<name>/*.obj|*.ply``, or ``<name>/models/obj_*.ply`` for a BOP dataset in a subfolder).
    A subfolder holding no mesh itself is read as a collection of its own (two levels deep), so
    ``objects/`` with ``ycb/<name>/`` and ``lm/models/`` inside finds both. Collision proxies
    (``*vhacd*``, ``*collision*``) are not objects.
    """
    folder = Path(folder)
    notes: list[str] = []
    bop = _bop_models(folder)
    if bop:
        return [FoundMesh(p.stem, p, "bop", "mm") for p in bop], notes
    found = [FoundMesh(p.stem, p, "flat", "auto") for p in _meshes_in(folder)]
    try:
        subs = sorted((d for d in folder.iterdir() if d.is_dir() and not d.name.startswith(".")), key=lambda d: d.name)
    except OSError as e:
        raise CorruptFileError(f"cannot list mesh folder {folder}: {e}") from e
    for d in subs:
        sub_bop = _bop_models(d)
        if sub_bop:
            found += [FoundMesh(f"{d.name}_{p.stem}", p, "bop", "mm") for p in sub_bop]
            continue
        mesh = _object_mesh(d)
        if mesh is None and _depth < 2:  # a collection of collections (e.g. objects/{ycb,lm})
            inner, inner_notes = find_meshes(d, _depth=_depth + 1)
            found += inner
            notes += [f"{d.name}/{n}" for n in inner_notes]
            if not inner:
                notes.append(f"{d.name}/: no .obj/.ply mesh, skipped")
            continue
        if mesh is None:
            notes.append(f"{d.name}/: no .obj/.ply mesh, skipped")
            continue
        found.append(FoundMesh(d.name, mesh, "subfolder", "auto"))
    return found, notes


def resolve_objects(tokens: list[str] | tuple[str, ...], data_root: Path | None = None, *,
                    units: str = "auto", log=None) -> list[ObjectSpec]:
    """Object specs from command-line tokens.

    ``ycb`` / ``lm`` / ``pybullet`` / ``all`` (= ycb + lm) select catalogues; ``ycb:<text>`` or
    ``lm:<text>`` pick members whose name contains the text (or LM id); anything else is a mesh file
    or a mesh folder in any layout :func:`find_meshes` reads, given ids 101.. in order. ``units``
    applies to user meshes ("auto": mm when the bounding box is over 5 units; BOP models are
    always mm). ``log(str)``, when given, is told what each folder held and the units chosen.
    """
    if units not in MESH_UNITS:
        raise SimulationError(f"mesh units must be one of {', '.join(MESH_UNITS)}, not {units!r}")
    out: list[ObjectSpec] = []
    seen: set[int] = set()
    next_user = USER_FIRST_ID
    say = log or (lambda _msg: None)

    def add(specs: list[ObjectSpec]) -> None:
        for s in specs:
            if s.obj_id not in seen:
                seen.add(s.obj_id)
                out.append(s)

    for tok in tokens:
        key, _, sel = tok.partition(":")
        cat = {"ycb": ycb_specs, "lm": lm_specs, "pybullet": pybullet_specs}.get(key)
        if tok == "all":
            add(ycb_specs(data_root) + lm_specs(data_root))
        elif cat is not None:
            specs = cat(data_root) if key != "pybullet" else cat()
            if sel:
                specs = [s for s in specs if sel in s.name or sel == str(s.obj_id)]
                if not specs:
                    raise SimulationError(f"no {key} object matches {sel!r}")
            add(specs)
        else:
            p = Path(tok)
            if p.is_dir():
                found, notes = find_meshes(p)
                if not found:
                    raise MissingFileError(
                        f"no meshes in {p}: expected .obj/.ply files, object subfolders (<name>/textured.obj or"
                        f" <name>/*.obj|*.ply) or BOP models (models/obj_*.ply)"
                        + (f" ({'; '.join(notes)})" if notes else ""))
                layouts = sorted({f.layout for f in found})
                say(f"{p}: {len(found)} object(s) ({', '.join(layouts)} layout): " + ", ".join(f.name for f in found))
                for n in notes:
                    say(f"  {n}")
            elif p.is_file():
                found = [FoundMesh(p.stem, p, "file", "auto")]
            else:
                raise MissingFileError(f"object mesh or folder not found: {p} (or an unknown catalogue name;"
                                       f" catalogues: ycb, lm, pybullet, all)")
            for f in found:
                if f.units == "mm" and units == "auto":
                    scale, how = 1e-3, "millimetres (BOP models)"
                else:
                    scale, how = _unit_scale(f.path, units)
                say(f"  {f.name}: {f.path} in {how}")
                add([ObjectSpec(f.name, next_user, f.path, "user", scale=(scale,) * 3,
                                mass_kg=YCB_MASS_KG.get(f.name))])
                next_user += 1
    if not out:
        raise SimulationError("no objects selected")
    return out


# --------------------------------------------------------------------------------------------
# Mesh reading


def _read_mtl(path: Path) -> dict[str, dict]:
    mats: dict[str, dict] = {}
    cur: dict | None = None
    if not path.is_file():
        return mats
    for line in path.read_text(errors="replace").splitlines():
        parts = line.strip().split()
        if not parts:
            continue
        if parts[0] == "newmtl":
            cur = mats.setdefault(" ".join(parts[1:]), {})
        elif cur is not None and parts[0] == "Kd" and len(parts) >= 4:
            cur["Kd"] = tuple(float(x) for x in parts[1:4])
        elif cur is not None and parts[0] == "map_Kd" and len(parts) >= 2:
            cur["map_Kd"] = path.parent / parts[-1]
    return mats


def _read_obj(path: Path):
    """Minimal OBJ reader: vertices (N,3), triangles (F,3), corner uvs (F,3,2) or None,
    texture path or None, per-face Kd colour (F,3) or None."""
    V: list[list[float]] = []
    VT: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    fuv: list[tuple[int, int, int]] = []
    fmat: list[str] = []
    mats: dict[str, dict] = {}
    cur_mat = ""
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise CorruptFileError(f"cannot read {path}: {e}") from e
    for line in text.splitlines():
        if not line or line[0] == "#":
            continue
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "v":
            V.append([float(parts[1]), float(parts[2]), float(parts[3])])
        elif tag == "vt":
            VT.append([float(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0])
        elif tag == "f":
            idx = []
            for c in parts[1:]:
                s = c.split("/")
                vi = int(s[0])
                ti = int(s[1]) if len(s) > 1 and s[1] else 0
                idx.append((vi - 1 if vi > 0 else len(V) + vi, ti - 1 if ti > 0 else (len(VT) + ti if ti < 0 else -1)))
            for k in range(1, len(idx) - 1):  # fan triangulation
                a, b, c2 = idx[0], idx[k], idx[k + 1]
                faces.append((a[0], b[0], c2[0]))
                fuv.append((a[1], b[1], c2[1]))
                fmat.append(cur_mat)
        elif tag == "mtllib":
            mats.update(_read_mtl(path.parent / " ".join(parts[1:])))
        elif tag == "usemtl":
            cur_mat = " ".join(parts[1:])
    if not V or not faces:
        raise CorruptFileError(f"OBJ file {path} has no vertices or faces")
    Va = np.asarray(V, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    tex = next((m["map_Kd"] for m in mats.values() if "map_Kd" in m and Path(m["map_Kd"]).is_file()), None)
    uv = None
    if tex is not None and VT:
        T = np.asarray(VT, dtype=np.float64)
        FU = np.asarray(fuv, dtype=np.int64)
        uv = np.where(FU[..., None] >= 0, T[np.clip(FU, 0, None)], 0.0)
    kd = None
    if mats:
        kd = np.asarray([mats.get(m, {}).get("Kd", (0.8, 0.8, 0.8)) for m in fmat], dtype=np.float64)
    return Va, F, uv, tex, kd


def _read_mesh_raw(path: Path):
    if path.suffix.lower() == ".obj":
        return _read_obj(path)
    if path.suffix.lower() == ".ply":
        import open3d as o3d

        mesh = o3d.io.read_triangle_mesh(str(path))
        V = np.asarray(mesh.vertices, dtype=np.float64)
        F = np.asarray(mesh.triangles, dtype=np.int64)
        if len(V) == 0 or len(F) == 0:
            raise CorruptFileError(f"PLY file {path} has no triangles")
        vc = np.asarray(mesh.vertex_colors, dtype=np.float64) if mesh.has_vertex_colors() else None
        return V, F, None, None, vc
    raise SimulationError(f"unsupported mesh format {path.suffix!r} (use .obj or .ply): {path}")


def _rpy_to_R(rpy) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", rpy).as_matrix()


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # area-weighted
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def _sample_texture(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear-free nearest sampling of an (H, W, 3) uint8 texture at OBJ uvs (v up) -> [0, 1]."""
    h, w = img.shape[:2]
    u = np.mod(uv[..., 0], 1.0)
    v = np.mod(uv[..., 1], 1.0)
    x = np.clip((u * w).astype(np.int64), 0, w - 1)
    y = np.clip(((1.0 - v) * h).astype(np.int64), 0, h - 1)
    return img[y, x].astype(np.float64) / 255.0


@dataclass
class ObjectAsset:
    """A loaded object: mesh in its model frame (metres) plus colours, ready for BOP and pybullet.

    ``vertices`` (N, 3) m; ``faces`` (F, 3); ``vertex_colors`` (N, 3) in [0, 1];
    ``corner_uvs`` (F, 3, 2) OBJ uvs into ``texture_path`` or None; ``face_colors`` (F, 3) in [0, 1]
    used when there is no texture.
    """

    spec: ObjectSpec
    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    corner_uvs: np.ndarray | None = None
    texture_path: Path | None = None
    face_colors: np.ndarray | None = None
    _pb_files: dict = field(default_factory=dict, repr=False)

    @property
    def obj_id(self) -> int:
        return self.spec.obj_id

    @property
    def name(self) -> str:
        return self.spec.name

    @cached_property
    def normals(self) -> np.ndarray:
        return _vertex_normals(self.vertices, self.faces)

    @cached_property
    def hull_vertices(self) -> np.ndarray:
        from scipy.spatial import ConvexHull

        hull = ConvexHull(self.vertices)
        return self.vertices[hull.vertices]

    @cached_property
    def hull_volume(self) -> float:
        from scipy.spatial import ConvexHull

        return float(ConvexHull(self.vertices).volume)

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two model points (metres), as BOP's models_info."""
        from scipy.spatial.distance import pdist

        H = self.hull_vertices
        return float(pdist(H).max()) if len(H) > 1 else 0.0

    @property
    def bbox_min(self) -> np.ndarray:
        return self.vertices.min(0)

    @property
    def bbox_size(self) -> np.ndarray:
        return self.vertices.max(0) - self.vertices.min(0)

    @property
    def mass_kg(self) -> float:
        if self.spec.mass_kg is not None:
            return float(self.spec.mass_kg)
        # hull volume at a light plastic-like density, clipped to graspable masses
        return float(np.clip(self.hull_volume * 400.0, 0.03, 1.5))

    def bop_model(self):
        from sinref_app.io.bop import ObjectModel

        return ObjectModel(self.obj_id, self.vertices, self.vertex_colors, self.normals, self.faces)

    def model_info(self):
        from sinref_app.io.bop import ModelInfo

        syms = []
        for s in self.spec.symmetries_discrete_mm:
            T = np.asarray(s, dtype=np.float64).reshape(4, 4).copy()
            T[:3, 3] /= 1000.0
            syms.append(T)
        return ModelInfo(self.obj_id, self.diameter, tuple(map(float, self.bbox_min)), tuple(map(float, self.bbox_size)),
                         tuple(syms), ())

    # -- pybullet ---------------------------------------------------------------------------

    def pybullet_obj(self) -> Path:
        """An OBJ (+ mtl + texture) of the model-frame mesh for pybullet, written once per process.

        pybullet loads textures through the OBJ's material; meshes without a texture get a small
        per-face colour atlas so per-vertex colours (LineMOD) survive.
        """
        if "obj" in self._pb_files and self._pb_files["obj"].is_file():  # scratch folders can be removed
            return self._pb_files["obj"]
        d = Path(tempfile.mkdtemp(prefix=f"{self.spec.source}_{self.obj_id}_", dir=_cache_dir()))
        import cv2

        F = self.faces
        if self.corner_uvs is not None and self.texture_path is not None:
            tex_name = "texture" + self.texture_path.suffix
            try:
                os.symlink(self.texture_path.resolve(), d / tex_name)
            except OSError:
                shutil.copy(self.texture_path, d / tex_name)
            uv = self.corner_uvs.reshape(-1, 2)
        else:
            fc = self.face_colors if self.face_colors is not None else self.vertex_colors[F].mean(1)
            s = int(np.ceil(np.sqrt(len(F))))
            atlas = np.zeros((s * s, 3), np.uint8)
            atlas[: len(F)] = np.clip(np.round(fc * 255), 0, 255).astype(np.uint8)
            atlas = atlas.reshape(s, s, 3)
            tex_name = "atlas.png"
            cv2.imwrite(str(d / tex_name), cv2.cvtColor(atlas, cv2.COLOR_RGB2BGR))
            i = np.arange(len(F))
            cu = (i % s + 0.5) / s
            cv = 1.0 - (i // s + 0.5) / s
            uv = np.repeat(np.stack([cu, cv], 1), 3, axis=0)
        lines = ["mtllib model.mtl", "usemtl m0"]
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in self.vertices]
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
        fi = F + 1
        ti = np.arange(1, 3 * len(F) + 1).reshape(-1, 3)
        lines += [f"f {a}/{ta} {b}/{tb} {c}/{tc}" for (a, b, c), (ta, tb, tc) in zip(fi.tolist(), ti.tolist())]
        (d / "model.obj").write_text("\n".join(lines) + "\n")
        (d / "model.mtl").write_text(f"newmtl m0\nKa 1 1 1\nKd 1 1 1\nmap_Kd {tex_name}\n")
        self._pb_files["obj"] = d / "model.obj"
        return d / "model.obj"

    def create_body(self, client: int, *, visual: bool = True, collision: bool = True, mass: float | None = None,
                    position=(0.0, 0.0, -5.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0)) -> int:
        """Create a pybullet multibody whose base frame is the model frame; returns its unique id.

        ``mass`` 0 makes it static; None uses :attr:`mass_kg`.
        """
        import pybullet as p

        vs = -1
        cs = -1
        if visual:
            vs = p.createVisualShape(p.GEOM_MESH, fileName=str(self.pybullet_obj()), physicsClientId=client)
            if vs < 0:
                raise SimulationError(f"pybullet could not load the visual mesh of {self.name}")
        if collision and self.spec.collision_path is not None:
            # each object ("o" group) of a VHACD file becomes one convex part of a compound shape
            quat = p.getQuaternionFromEuler(list(self.spec.rpy))
            cs = p.createCollisionShape(p.GEOM_MESH, fileName=str(self.spec.collision_path),
                                        meshScale=list(self.spec.scale), collisionFramePosition=list(self.spec.offset_m),
                                        collisionFrameOrientation=list(quat), physicsClientId=client)
        elif collision:
            cs = p.createCollisionShape(p.GEOM_MESH, vertices=self.hull_vertices.tolist(), physicsClientId=client)
            if cs < 0:
                raise SimulationError(f"pybullet could not build the collision hull of {self.name}")
        m = self.mass_kg if mass is None else float(mass)
        body = p.createMultiBody(m if collision else 0.0, cs, vs, basePosition=list(position),
                                 baseOrientation=list(quat_xyzw), physicsClientId=client)
        if collision:
            p.changeDynamics(body, -1, lateralFriction=0.9, spinningFriction=0.003, rollingFriction=0.002,
                             restitution=0.05, physicsClientId=client)
        return body


_CACHE: list[Path] = []


def _cache_dir() -> Path:
    """Scratch folder for pybullet-ready meshes: ``$SINREF_SIM_CACHE`` when set (the dataset
    generator points its worker processes at one folder it removes itself), else a per-process
    temporary folder removed at exit."""
    env = os.environ.get("SINREF_SIM_CACHE")
    if env:
        d = Path(env)
        d.mkdir(parents=True, exist_ok=True)
        return d
    if not _CACHE or not _CACHE[0].is_dir():
        d = Path(tempfile.mkdtemp(prefix="sinref_sim_"))
        _CACHE[:] = [d]
        atexit.register(shutil.rmtree, d, True)
    return _CACHE[0]


_ASSETS: dict[tuple, ObjectAsset] = {}


def load_asset(spec: ObjectSpec) -> ObjectAsset:
    """Read and convert an object's mesh into its model frame (cached per process)."""
    key = (spec.mesh_path, spec.obj_id, spec.scale, spec.offset_m, spec.rpy)
    if key in _ASSETS:
        return _ASSETS[key]
    V, F, uv, tex, colors = _read_mesh_raw(Path(spec.mesh_path))
    R = _rpy_to_R(spec.rpy)
    Vm = (V * np.asarray(spec.scale)) @ R.T + np.asarray(spec.offset_m)
    face_colors = None
    if uv is not None and tex is not None:
        import cv2

        img = cv2.imread(str(tex), cv2.IMREAD_COLOR)
        if img is None:
            raise CorruptFileError(f"cannot read texture {tex}")
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        cc = _sample_texture(img, uv)  # (F, 3, 3) corner colours
        vcol = np.zeros((len(Vm), 3))
        cnt = np.zeros(len(Vm))
        for k in range(3):
            np.add.at(vcol, F[:, k], cc[:, k])
            np.add.at(cnt, F[:, k], 1.0)
        vcol = vcol / np.maximum(cnt, 1.0)[:, None]
    else:
        uv, tex = None, None
        if spec.color_rgba is not None:
            face_colors = np.tile(np.asarray(spec.color_rgba[:3], float), (len(F), 1))
            vcol = np.tile(np.asarray(spec.color_rgba[:3], float), (len(Vm), 1))
        elif colors is not None and len(colors) == len(F) and spec.mesh_path.suffix.lower() == ".obj":
            face_colors = colors  # per-face Kd from the OBJ's materials
            vcol = np.zeros((len(Vm), 3))
            cnt = np.zeros(len(Vm))
            for k in range(3):
                np.add.at(vcol, F[:, k], colors)
                np.add.at(cnt, F[:, k], 1.0)
            vcol = vcol / np.maximum(cnt, 1.0)[:, None]
        elif colors is not None and len(colors) == len(Vm):
            vcol = colors
        else:
            vcol = np.full((len(Vm), 3), 0.7)
    asset = ObjectAsset(spec, Vm, F, np.clip(vcol, 0.0, 1.0), uv, tex, face_colors)
    _ASSETS[key] = asset
    return asset
