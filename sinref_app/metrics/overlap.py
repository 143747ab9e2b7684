"""How much of what a query shows did the single reference see? (a property of the data, not of an estimator)

For a target (an object instance in a query frame) the *reference overlap* is the fraction of the
model surface visible in the query that is also visible in the object's reference frame. Below
about 0.2 the query shows sides the reference never saw: no single-reference method can match
them, and texture-less symmetric shapes (a can's unseen label, a box's unseen faces) leave the
pose ambiguous. Benchmarks report recall split by this value so that a number on a set with many
such views is not mistaken for a weak matcher, and so that operators learn to take the reference
from the side the robot will see.

Visibility of a model point in a frame: it projects inside the instance's visible mask and its
depth under the GT pose agrees with the measured depth within ``max(1 % of the diameter, 3 mm)``.
"""

from __future__ import annotations

import numpy as np

from sinref_app.geometry.camera import points_seen_in_frame
from sinref_app.geometry.pointcloud import farthest_point_sample_indices
from sinref_app.io.bop import BopDataset

LOW_OVERLAP = 0.2  # below this the query mostly shows surface the reference never saw
N_SURFACE_POINTS = 1000


def reference_overlaps(dataset: BopDataset, refs: dict[int, tuple[int, int]], targets, split: str = "test") -> dict[tuple[int, int, int], float]:
    """{(scene_id, im_id, gt_index): overlap in [0, 1]} for ``targets`` = iterable of
    (scene, im_id, gt_index, instance) as :func:`sinref_app.io.bop_protocol.iter_targets` yields.
    A query that sees none of the model gets 0."""
    surface: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
    out: dict[tuple[int, int, int], float] = {}
    frame: tuple[tuple[int, int], np.ndarray] | None = None  # targets come frame by frame: read each depth once
    for scene, im_id, gi, inst in targets:
        oid = inst.obj_id
        if oid not in surface:
            V = dataset.load_model(oid).vertices
            pts = V[farthest_point_sample_indices(V, min(N_SURFACE_POINTS, len(V)))]
            tol = max(0.01 * dataset.models_info[oid].diameter, 0.003)
            sid, rim = refs[oid]
            rsc = dataset.scene(sid, split)
            r_gi = next(k for k, g in enumerate(rsc.gt(rim)) if g.obj_id == oid)
            seen, _, _ = points_seen_in_frame(pts, rsc.gt(rim)[r_gi].T_obj2cam, rsc.load_depth_m(rim),
                                              rsc.load_mask_visib(rim, r_gi), rsc.camera(rim).intrinsics, tol)
            surface[oid] = (pts, seen, tol)
        pts, seen, tol = surface[oid]
        if frame is None or frame[0] != (scene.scene_id, im_id):
            frame = ((scene.scene_id, im_id), scene.load_depth_m(im_id))
        vis, _, _ = points_seen_in_frame(pts, inst.T_obj2cam, frame[1], scene.load_mask_visib(im_id, gi),
                                         scene.camera(im_id).intrinsics, tol)
        n = int(np.count_nonzero(vis))
        out[(scene.scene_id, im_id, gi)] = float(np.count_nonzero(vis & seen) / n) if n else 0.0
    return out
