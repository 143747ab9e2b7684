"""Synthetic dataset writer on top of :mod:`sinref_app.io.bop` (the project's BOP writer).

Dataset layout (BOP, plus three small files)::

    ROOT/models/obj_XXXXXX.ply, models_info.json   models in mm with vertex colours, diameters, symmetries
    ROOT/objects.json                              {obj_id: {"name", "source", "mesh"}} (fixed id mapping)
    ROOT/refs.json                                 {obj_id: {"scene_id", "im_id"}} single-reference protocol
    ROOT/synth_info.json                           generator settings, split, counts
    ROOT/<split>/<scene_id:06d>/...                BOP scene (rgb, depth, mask_visib, scene_*.json)
    ROOT/<split>/<scene_id:06d>/scene_sim.json     per object: placement kind, planar flag, supports

Depth is written by :class:`~sinref_app.io.bop.BopSceneWriter` (uint16, 0.1 mm per unit).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.atomic import atomic_write_json
from sinref_app.io.bop import BopSceneWriter, GtInstance, compute_gt_info, save_ply_model, write_models_info
from sinref_app.sim.objects import ObjectAsset


def write_models(root: Path, assets: list[ObjectAsset]) -> None:
    """models/obj_XXXXXX.ply (mm, colours, normals), models_info.json and objects.json."""
    root = Path(root)
    infos = {}
    for a in assets:
        save_ply_model(root / "models" / f"obj_{a.obj_id:06d}.ply", a.bop_model())
        infos[a.obj_id] = a.model_info()
    write_models_info(root, infos)
    atomic_write_json(root / "objects.json", {str(a.obj_id): a.spec.to_json() for a in sorted(assets, key=lambda a: a.obj_id)})


def write_refs(root: Path, refs: dict[int, tuple[int, int]]) -> Path:
    return atomic_write_json(Path(root) / "refs.json",
                             {str(k): {"scene_id": int(s), "im_id": int(i)} for k, (s, i) in sorted(refs.items())})


class SceneRecorder:
    """Collects one scene's frames through BopSceneWriter and keeps a summary of its instances."""

    def __init__(self, root: Path, split: str, scene_id: int) -> None:
        self.writer = BopSceneWriter(Path(root), split, scene_id)
        self.scene_id = scene_id
        self.instances: list[dict] = []  # summaries for refs and statistics

    def add_frame(self, im_id: int, rgb: np.ndarray, depth_m: np.ndarray, intr: CameraIntrinsics,
                  T_world2cam: np.ndarray, objects: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """``objects``: (obj_id, T_obj2cam, mask_visib, mask_all) per visible annotated object."""
        gt, masks, infos = [], [], []
        for gi, (obj_id, T_o2c, m_vis, m_all) in enumerate(objects):
            gt.append(GtInstance(int(obj_id), T_o2c))
            masks.append(m_vis)
            info = compute_gt_info(m_vis, m_all, depth_m)
            infos.append(info)
            self.instances.append({"scene_id": self.scene_id, "im_id": im_id, "gt_index": gi, "obj_id": int(obj_id),
                                   "visib_fract": info["visib_fract"], "px_count_visib": info["px_count_visib"]})
        self.writer.add_frame(im_id, rgb, depth_m, intr, gt, masks, infos, T_world2cam)

    def finish(self, sim_info: dict) -> list[dict]:
        self.writer.flush()
        atomic_write_json(self.writer.folder / "scene_sim.json", sim_info)
        return self.instances
