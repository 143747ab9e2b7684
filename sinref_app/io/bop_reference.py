"""Turn a BOP frame + its GT pose into a reference record (benchmarks without the annotator).

The record keeps the BOP model frame (``T_obj2cam`` = GT ``cam_R_m2c``/``cam_t_m2c``), so
estimated poses can be compared with BOP ground truth directly. ``box_size_m`` is the model's
bounding-box size from models_info (or, without it, the extent of the observed cloud).
"""

from __future__ import annotations

import numpy as np

from sinref_app.errors import DatasetError
from sinref_app.io.bop import BopDataset, BopScene
from sinref_app.io.reference import ReferenceRecord


def reference_from_bop(dataset: BopDataset, scene: BopScene, im_id: int, obj_id: int, name: str | None = None) -> ReferenceRecord:
    """Reference record for the first GT instance of ``obj_id`` in frame ``im_id`` of ``scene``."""
    gts = scene.gt(im_id)
    idx = [i for i, g in enumerate(gts) if g.obj_id == obj_id]
    if not idx:
        raise DatasetError(f"scene {scene.scene_id} image {im_id} shows no object {obj_id}")
    gi = idx[0]
    cam = scene.camera(im_id)
    info = dataset.models_info.get(obj_id)
    center = np.zeros(3)
    if info is not None and info.size_xyz is not None:
        box = np.asarray(info.size_xyz, dtype=np.float64)
        if info.min_xyz is not None:
            center = np.asarray(info.min_xyz, dtype=np.float64) + box / 2
    elif info is not None:
        box = np.full(3, info.diameter / np.sqrt(3))
    else:
        raise DatasetError(f"models_info.json has no entry for object {obj_id}")
    record = ReferenceRecord(
        name=name or f"obj_{obj_id:06d}",
        rgb=scene.load_rgb(im_id),
        depth_m=scene.load_depth_m(im_id),
        mask=scene.load_mask_visib(im_id, gi),
        intrinsics=cam.intrinsics,
        T_obj2cam=gts[gi].T_obj2cam,
        box_size_m=box,
        obj_id=obj_id,
        symmetric=bool(info is not None and info.is_symmetric),
        box_center_m=center,
        notes=f"from BOP scene {scene.scene_id} image {im_id} (GT pose as annotation)",
    )
    return record
