"""BOP dataset format: reader and writer (https://github.com/thodan/bop_toolkit, docs/bop_datasets_format.md).

Layout::

    ROOT/models/models_info.json, obj_XXXXXX.ply         (models in millimetres)
    ROOT/<split>/<scene_id:06d>/scene_camera.json        cam_K, depth_scale (mm per unit)
    ROOT/<split>/<scene_id:06d>/scene_gt.json            cam_R_m2c (row-major), cam_t_m2c (mm)
    ROOT/<split>/<scene_id:06d>/scene_gt_info.json       bbox_obj, bbox_visib, px_count_*, visib_fract
    ROOT/<split>/<scene_id:06d>/rgb|depth/<im_id:06d>.png
    ROOT/<split>/<scene_id:06d>/mask_visib/<im_id:06d>_<gt_idx:06d>.png

Units at this module's boundary: the files are in millimetres; everything this module returns
is in **metres** (``T_obj2cam`` translations, model vertices, diameters). ``T_obj2cam`` is BOP's
model-to-camera transform (``p_cam = R p_model + t``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from sinref_app.errors import CorruptFileError, DatasetError, MissingFileError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import make_T, orthonormalize
from sinref_app.io.atomic import atomic_write_image, atomic_write_json
from sinref_app.io.images import read_depth_raw, read_mask, read_rgb

MM_PER_M = 1000.0


def load_json(path: str | os.PathLike) -> Any:
    """Load a JSON file with typed errors."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"file not found: {path}")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"{path} is not valid JSON: {e}") from e
    except RecursionError as e:  # nesting deeper than the parser's stack (a damaged or hostile file)
        raise CorruptFileError(f"{path} is not valid JSON: nested too deeply") from e
    except OSError as e:
        raise CorruptFileError(f"cannot read {path}: {e}") from e


# field checks shared by the BOP readers: a value that parses but cannot be meant (NaN, inf, a
# negative id, a zero matrix) raises ValueError, which the readers turn into DatasetError


def _finite(v, shape: tuple[int, ...], what: str) -> np.ndarray:
    if isinstance(v, (str, bytes, dict, bool)) or v is None:
        raise ValueError(f"{what} must be numbers, got {type(v).__name__}")
    a = np.asarray(v, dtype=np.float64)
    if a.size != int(np.prod(shape)):
        raise ValueError(f"{what} needs {int(np.prod(shape))} numbers, got {a.size}")
    a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} holds non-finite values: {a.ravel().tolist()}")
    return a


def _id(v, what: str, minimum: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    f = float(v) if not isinstance(v, int) else v
    if isinstance(f, float) and (not np.isfinite(f) or f != int(f)):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    i = int(f)
    if i < minimum:
        raise ValueError(f"{what} must be >= {minimum}, got {i}")
    return i


def _rotation(v, what: str) -> np.ndarray:
    R = _finite(v, (3, 3), what)
    # annotated BOP rotations are not exactly orthonormal (LM-O: up to 2e-3 off); a damaged or
    # made-up matrix is off by O(1): 1e-2 tells them apart
    if np.any(np.abs(R) > 1.01) or not np.allclose(R.T @ R, np.eye(3), atol=1e-2) or np.linalg.det(R) <= 0:
        raise ValueError(f"{what} is not a rotation matrix: {R.ravel().tolist()}")
    return orthonormalize(R)


def _diameter_m(v) -> float:
    """models_info diameter (mm) in metres; under a micrometre is no object (and 5e-324 mm would
    underflow to a zero diameter in metres)."""
    d = _positive(v, "diameter")
    if d < 1e-3:
        raise ValueError(f"diameter {d} mm is smaller than a micrometre")
    return d / MM_PER_M


def _positive(v, what: str) -> float:
    x = float(_finite(v, (1,), what)[0])
    if x <= 0:
        raise ValueError(f"{what} must be positive, got {x}")
    return x


# --------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True)
class GtInstance:
    """One annotated object instance: BOP obj_id and T_obj2cam (metres)."""

    obj_id: int
    T_obj2cam: np.ndarray


@dataclass(frozen=True)
class FrameCamera:
    """Per-frame camera data: intrinsics, BOP depth scale (mm per raw unit), optional extrinsics."""

    intrinsics: CameraIntrinsics
    depth_scale_mm: float = 1.0
    T_world2cam: np.ndarray | None = None

    @property
    def depth_scale_m(self) -> float:
        """Metres per raw depth unit."""
        return self.depth_scale_mm / MM_PER_M


@dataclass
class ObjectModel:
    """A 3-D model in metres: vertices (N, 3), optional colours (N, 3) in [0, 1], normals, faces."""

    obj_id: int
    vertices: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    faces: np.ndarray | None = None


@dataclass(frozen=True)
class ModelInfo:
    """models_info.json entry converted to metres. ``symmetries`` lists 4x4 T_obj2obj (metres)
    generated from BOP's discrete and continuous symmetries (continuous ones sampled every
    ``max_sym_disc_step`` of the diameter, as bop_toolkit's ``get_symmetry_transformations``)."""

    obj_id: int
    diameter: float
    min_xyz: tuple[float, float, float] | None = None
    size_xyz: tuple[float, float, float] | None = None
    symmetries_discrete: tuple[np.ndarray, ...] = ()
    symmetries_continuous: tuple[dict, ...] = ()

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)

    def symmetry_transforms(self, max_sym_disc_step: float = 0.01) -> list[np.ndarray]:
        """All symmetry transforms (including identity), as in bop_toolkit misc.get_symmetry_transformations."""
        trans = [np.eye(4)]
        for T in self.symmetries_discrete:
            trans.append(np.asarray(T, dtype=np.float64))
        out: list[np.ndarray] = []
        cont = self.symmetries_continuous
        if cont:
            # bop_toolkit: discretise so that the arc length at the model's boundary is below
            # max_sym_disc_step * diameter
            n = int(np.ceil(np.pi / max_sym_disc_step)) if max_sym_disc_step > 0 else 1
            n = max(n, 1)
            for sym in cont:
                axis = np.asarray(sym["axis"], dtype=np.float64)
                axis = axis / np.linalg.norm(axis)
                offset = np.asarray(sym.get("offset", [0, 0, 0]), dtype=np.float64) / MM_PER_M
                from sinref_app.geometry.transforms import rotvec_to_R

                for i in range(n):
                    R = rotvec_to_R(axis * (i * 2.0 * np.pi / n))
                    t = -R @ offset + offset
                    for T0 in trans:
                        out.append(make_T(R, t) @ T0)
            return out
        return trans


def parse_models_info(raw: dict) -> dict[int, ModelInfo]:
    """models_info.json dict -> {obj_id: ModelInfo} in metres."""
    out: dict[int, ModelInfo] = {}
    if not isinstance(raw, dict):
        raise DatasetError(f"models_info.json must map obj_id to its entry, got {type(raw).__name__}")
    try:
        for k, v in raw.items():
            obj_id = _id(k, "models_info obj_id")
            if not isinstance(v, dict):
                raise ValueError(f"entry {k} must be an object")
            disc = []
            for s in v.get("symmetries_discrete", []) or []:
                T = _finite(s, (4, 4), "symmetries_discrete").copy()
                make_T(_rotation(T[:3, :3], "symmetry rotation"), T[:3, 3])  # checks it is rigid
                if not np.allclose(T[3], [0, 0, 0, 1]):
                    raise ValueError(f"symmetry of object {k} is not a rigid transform")
                T[:3, 3] /= MM_PER_M
                disc.append(T)
            cont = []
            for sym in v.get("symmetries_continuous", []) or []:
                if not isinstance(sym, dict):
                    raise ValueError(f"continuous symmetry of object {k} must be an object")
                axis = _finite(sym.get("axis"), (3,), "symmetry axis")
                big = float(np.abs(axis).max())
                if big == 0:
                    raise ValueError(f"continuous symmetry of object {k} has a zero axis")
                axis = axis / big  # only the direction counts; scaled first so that its norm cannot overflow
                cont.append({**sym, "axis": axis.tolist(), "offset": _finite(sym.get("offset", [0, 0, 0]), (3,), "symmetry offset").tolist()})
            mins = tuple(_finite(v[a], (1,), a)[0] / MM_PER_M for a in ("min_x", "min_y", "min_z")) if "min_x" in v else None
            sizes = tuple(_finite(v[a], (1,), a)[0] / MM_PER_M for a in ("size_x", "size_y", "size_z")) if "size_x" in v else None
            if sizes is not None and min(sizes) < 0:
                raise ValueError(f"object {k} has a negative size {sizes}")
            out[obj_id] = ModelInfo(
                obj_id=obj_id,
                diameter=_diameter_m(v["diameter"]),
                min_xyz=mins,  # type: ignore[arg-type]
                size_xyz=sizes,  # type: ignore[arg-type]
                symmetries_discrete=tuple(disc),
                symmetries_continuous=tuple(cont),
            )
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise DatasetError(f"malformed models_info.json entry: {e}") from e
    return out


def models_info_to_json(infos: dict[int, ModelInfo]) -> dict:
    """Inverse of :func:`parse_models_info` (metres -> BOP millimetres)."""
    out = {}
    for obj_id, mi in sorted(infos.items()):
        d: dict[str, Any] = {"diameter": mi.diameter * MM_PER_M}
        if mi.min_xyz is not None:
            d.update({a: float(x) * MM_PER_M for a, x in zip(("min_x", "min_y", "min_z"), mi.min_xyz)})
        if mi.size_xyz is not None:
            d.update({a: float(x) * MM_PER_M for a, x in zip(("size_x", "size_y", "size_z"), mi.size_xyz)})
        if mi.symmetries_discrete:
            syms = []
            for T in mi.symmetries_discrete:
                T = np.asarray(T, dtype=np.float64).copy()
                T[:3, 3] *= MM_PER_M
                syms.append(T.ravel().tolist())
            d["symmetries_discrete"] = syms
        if mi.symmetries_continuous:
            d["symmetries_continuous"] = list(mi.symmetries_continuous)
        out[str(obj_id)] = d
    return out


def _gt_from_json(entry: dict) -> GtInstance:
    R = _rotation(entry["cam_R_m2c"], "cam_R_m2c")
    t = _finite(entry["cam_t_m2c"], (3,), "cam_t_m2c") / MM_PER_M
    return GtInstance(_id(entry["obj_id"], "obj_id"), make_T(R, t))


def _gt_to_json(inst: GtInstance) -> dict:
    T = np.asarray(inst.T_obj2cam, dtype=np.float64)
    return {
        "cam_R_m2c": T[:3, :3].ravel().tolist(),
        "cam_t_m2c": (T[:3, 3] * MM_PER_M).tolist(),
        "obj_id": int(inst.obj_id),
    }


def _camera_from_json(entry: dict, width: int, height: int) -> FrameCamera:
    K = _finite(entry["cam_K"], (3, 3), "cam_K")
    T_w2c = None
    if "cam_R_w2c" in entry and "cam_t_w2c" in entry:
        T_w2c = make_T(_rotation(entry["cam_R_w2c"], "cam_R_w2c"), _finite(entry["cam_t_w2c"], (3,), "cam_t_w2c") / MM_PER_M)
    return FrameCamera(CameraIntrinsics.from_K(K, width, height), _positive(entry.get("depth_scale", 1.0), "depth_scale"), T_w2c)


# --------------------------------------------------------------------------------------------
# Reader


class BopScene:
    """One scene folder ``ROOT/<split>/<scene_id:06d>``. JSON files are read once, lazily."""

    def __init__(self, folder: str | os.PathLike, scene_id: int | None = None) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise MissingFileError(f"scene folder not found: {self.folder}")
        self.scene_id = int(self.folder.name) if scene_id is None else int(scene_id)

    @cached_property
    def _camera_raw(self) -> dict:
        return load_json(self.folder / "scene_camera.json")

    @cached_property
    def _gt_raw(self) -> dict:
        p = self.folder / "scene_gt.json"
        return load_json(p) if p.exists() else {}

    @cached_property
    def _gt_info_raw(self) -> dict:
        p = self.folder / "scene_gt_info.json"
        return load_json(p) if p.exists() else {}

    def image_ids(self) -> list[int]:
        raw = self._camera_raw
        if not isinstance(raw, dict):
            raise DatasetError(f"scene_camera.json of {self.folder} must map im_id to camera entries")
        try:
            return sorted(_id(k, "im_id", minimum=0) for k in raw)
        except ValueError as e:
            raise DatasetError(f"scene_camera.json of {self.folder}: {e}") from e

    def _image_path(self, kind: str, im_id: int) -> Path:
        for ext in (".png", ".jpg", ".tif"):
            p = self.folder / kind / f"{im_id:06d}{ext}"
            if p.exists():
                return p
        raise MissingFileError(f"no {kind} image for im_id {im_id} in {self.folder / kind}")

    def rgb_path(self, im_id: int) -> Path:
        try:
            return self._image_path("rgb", im_id)
        except MissingFileError:
            return self._image_path("gray", im_id)

    def depth_path(self, im_id: int) -> Path:
        return self._image_path("depth", im_id)

    def mask_visib_path(self, im_id: int, gt_index: int) -> Path:
        return self.folder / "mask_visib" / f"{im_id:06d}_{gt_index:06d}.png"

    def load_rgb(self, im_id: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return read_rgb(self.rgb_path(im_id))

    def image_size(self, im_id: int) -> tuple[int, int]:
        """(width, height) of the frame, read from the depth or rgb image header."""
        return self._size_cache.get(im_id) or self._read_size(im_id)

    @cached_property
    def _size_cache(self) -> dict[int, tuple[int, int]]:
        return {}

    def _read_size(self, im_id: int) -> tuple[int, int]:
        try:
            img = read_depth_raw(self.depth_path(im_id))
        except MissingFileError:
            img = self.load_rgb(im_id)
        size = (img.shape[1], img.shape[0])
        self._size_cache[im_id] = size
        return size

    def camera(self, im_id: int) -> FrameCamera:
        try:
            entry = self._camera_raw[str(im_id)]
        except KeyError as e:
            raise DatasetError(f"scene_camera.json of {self.folder} has no entry for im_id {im_id}") from e
        w, h = self.image_size(im_id)
        try:
            return _camera_from_json(entry, w, h)
        except (KeyError, ValueError, TypeError, AttributeError) as e:
            raise DatasetError(f"malformed scene_camera.json entry {im_id} in {self.folder}: {e}") from e

    def load_depth_m(self, im_id: int) -> np.ndarray:
        """(H, W) float64 depth in metres (0 = invalid)."""
        from sinref_app.geometry.camera import depth_to_metres

        raw = read_depth_raw(self.depth_path(im_id))
        return depth_to_metres(raw, self.camera(im_id).depth_scale_m)

    def gt(self, im_id: int) -> list[GtInstance]:
        try:
            if not isinstance(self._gt_raw, dict):
                raise TypeError("scene_gt.json must map im_id to lists of instances")
            entries = self._gt_raw.get(str(im_id), [])
            if not isinstance(entries, list):
                raise TypeError(f"entry {im_id} must be a list of instances")
            return [_gt_from_json(e) for e in entries]
        except (KeyError, ValueError, TypeError, AttributeError) as e:
            raise DatasetError(f"malformed scene_gt.json entry {im_id} in {self.folder}: {e}") from e

    def gt_info(self, im_id: int) -> list[dict]:
        return list(self._gt_info_raw.get(str(im_id), []))

    def load_mask_visib(self, im_id: int, gt_index: int) -> np.ndarray:
        """(H, W) bool visible mask of GT instance ``gt_index``."""
        return read_mask(self.mask_visib_path(im_id, gt_index))

    def instances(self) -> Iterator[tuple[int, int, GtInstance]]:
        """(im_id, gt_index, instance) for every annotated instance in the scene."""
        for im_id in self.image_ids():
            for gi, inst in enumerate(self.gt(im_id)):
                yield im_id, gi, inst


class BopDataset:
    """A BOP dataset ROOT (models/ + split folders)."""

    def __init__(self, root: str | os.PathLike, models_subdir: str = "models") -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise MissingFileError(f"dataset folder not found: {self.root}")
        self.models_dir = self.root / models_subdir
        self._models: dict[int, ObjectModel] = {}

    @cached_property
    def models_info(self) -> dict[int, ModelInfo]:
        return parse_models_info(load_json(self.models_dir / "models_info.json"))

    def obj_ids(self) -> list[int]:
        return sorted(self.models_info)

    def scene_ids(self, split: str = "test") -> list[int]:
        d = self.root / split
        if not d.is_dir():
            raise DatasetError(f"split folder not found: {d}")
        return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())

    def scene(self, scene_id: int, split: str = "test") -> BopScene:
        return BopScene(self.root / split / f"{scene_id:06d}", scene_id)

    def model_path(self, obj_id: int) -> Path:
        return self.models_dir / f"obj_{obj_id:06d}.ply"

    def load_model(self, obj_id: int) -> ObjectModel:
        """The object's model in metres (cached)."""
        if obj_id not in self._models:
            self._models[obj_id] = load_ply_model(self.model_path(obj_id), obj_id)
        return self._models[obj_id]


def load_ply_model(path: str | os.PathLike, obj_id: int = 0, scale_to_m: float = 1.0 / MM_PER_M) -> ObjectModel:
    """Read a PLY model (BOP: millimetres) into metres with open3d."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"model file not found: {path}")
    mesh = o3d.io.read_triangle_mesh(str(path))
    V = np.asarray(mesh.vertices, dtype=np.float64)
    if len(V) == 0:
        pc = o3d.io.read_point_cloud(str(path))
        V = np.asarray(pc.points, dtype=np.float64)
        if len(V) == 0:
            raise CorruptFileError(f"model file {path} has no vertices")
        cols = np.asarray(pc.colors) if pc.has_colors() else None
        nrm = np.asarray(pc.normals) if pc.has_normals() else None
        return ObjectModel(obj_id, V * scale_to_m, cols, nrm, None)
    cols = np.asarray(mesh.vertex_colors, dtype=np.float64) if mesh.has_vertex_colors() else None
    nrm = np.asarray(mesh.vertex_normals, dtype=np.float64) if mesh.has_vertex_normals() else None
    faces = np.asarray(mesh.triangles, dtype=np.int64) if mesh.has_triangles() else None
    return ObjectModel(obj_id, V * scale_to_m, cols, nrm, faces)


def save_ply_model(path: str | os.PathLike, model: ObjectModel) -> Path:
    """Write a model (metres) as a binary BOP PLY in millimetres, atomically."""
    import open3d as o3d

    from sinref_app.io.atomic import atomic_write_bytes

    path = Path(path)
    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(model.vertices, float) * MM_PER_M)
    if model.faces is not None:
        mesh.triangles = o3d.utility.Vector3iVector(np.asarray(model.faces, np.int32))
    if model.colors is not None:
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.asarray(model.colors, float))
    if model.normals is not None:
        mesh.vertex_normals = o3d.utility.Vector3dVector(np.asarray(model.normals, float))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.ply")
    if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False):
        raise CorruptFileError(f"open3d could not write {path}")
    data = tmp.read_bytes()
    tmp.unlink()
    return atomic_write_bytes(path, data)


def write_models_info(root: str | os.PathLike, infos: dict[int, ModelInfo], models_subdir: str = "models") -> Path:
    return atomic_write_json(Path(root) / models_subdir / "models_info.json", models_info_to_json(infos))


# --------------------------------------------------------------------------------------------
# Writer


@dataclass
class BopSceneWriter:
    """Writes one scene folder; images are written immediately, JSON files on :meth:`flush`.

    Depth is stored as uint16 PNG with ``depth_scale_mm`` millimetres per unit (0.1 mm by
    default, which covers 0-6.5 m).
    """

    root: Path
    split: str
    scene_id: int
    depth_scale_mm: float = 0.1
    rgb_ext: str = ".png"
    _camera: dict = field(default_factory=dict)
    _gt: dict = field(default_factory=dict)
    _gt_info: dict = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return Path(self.root) / self.split / f"{self.scene_id:06d}"

    def add_frame(
        self,
        im_id: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        intrinsics: CameraIntrinsics,
        gt: list[GtInstance],
        masks_visib: list[np.ndarray] | None = None,
        gt_info: list[dict] | None = None,
        T_world2cam: np.ndarray | None = None,
    ) -> None:
        """Write rgb/depth/mask_visib images of one frame and remember its JSON entries."""
        intrinsics.check_image(rgb, "rgb image")
        intrinsics.check_image(depth_m, "depth image")
        f = self.folder
        atomic_write_image(f / "rgb" / f"{im_id:06d}{self.rgb_ext}", np.asarray(rgb, np.uint8))
        raw = np.round(np.nan_to_num(np.asarray(depth_m, float)) * MM_PER_M / self.depth_scale_mm)
        atomic_write_image(f / "depth" / f"{im_id:06d}.png", np.clip(raw, 0, 65535).astype(np.uint16))
        if masks_visib is not None:
            if len(masks_visib) != len(gt):
                raise ValueError("one mask_visib per GT instance is required")
            for gi, m in enumerate(masks_visib):
                atomic_write_image(f / "mask_visib" / f"{im_id:06d}_{gi:06d}.png", (np.asarray(m) > 0).astype(np.uint8) * 255)
        cam: dict[str, Any] = {"cam_K": intrinsics.K.ravel().tolist(), "depth_scale": self.depth_scale_mm}
        if T_world2cam is not None:
            cam["cam_R_w2c"] = np.asarray(T_world2cam)[:3, :3].ravel().tolist()
            cam["cam_t_w2c"] = (np.asarray(T_world2cam)[:3, 3] * MM_PER_M).tolist()
        self._camera[str(im_id)] = cam
        self._gt[str(im_id)] = [_gt_to_json(g) for g in gt]
        if gt_info is not None:
            self._gt_info[str(im_id)] = gt_info

    def flush(self) -> None:
        """Write scene_camera.json, scene_gt.json and (if any) scene_gt_info.json atomically."""
        f = self.folder
        atomic_write_json(f / "scene_camera.json", self._camera)
        atomic_write_json(f / "scene_gt.json", self._gt)
        if self._gt_info:
            atomic_write_json(f / "scene_gt_info.json", self._gt_info)


def compute_gt_info(mask_visib: np.ndarray, mask_all: np.ndarray, depth_m: np.ndarray) -> dict:
    """scene_gt_info entry from the visible mask, the full (unoccluded) silhouette and the depth."""

    def bbox(m: np.ndarray) -> list[int]:
        ys, xs = np.nonzero(m)
        if len(xs) == 0:
            return [-1, -1, -1, -1]
        return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]

    m_all = np.asarray(mask_all) > 0
    m_vis = np.asarray(mask_visib) > 0
    n_all = int(m_all.sum())
    n_vis = int(m_vis.sum())
    return {
        "bbox_obj": bbox(m_all),
        "bbox_visib": bbox(m_vis),
        "px_count_all": n_all,
        "px_count_valid": int((m_all & (np.asarray(depth_m) > 0)).sum()),
        "px_count_visib": n_vis,
        "visib_fract": float(n_vis / n_all) if n_all else 0.0,
    }
