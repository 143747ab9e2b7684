"""The single-reference BOP query protocol: which frame is each object's reference and which
(scene, frame, instance) targets are its queries.

``refs.json`` maps each obj_id to the (scene_id, im_id) frame whose ground-truth pose plays the
annotation of its single reference; every other frame showing the object (above a visible fraction)
is a query. Shared by the batch predict harnesses (:mod:`sinref_app.bench`), the evaluation
(:mod:`sinref_app.metrics.evaluation`) and the overlap statistics.
"""

from __future__ import annotations

from sinref_app.io.bop import BopDataset


def load_refs(dataset: BopDataset, path=None) -> dict[int, tuple[int, int]]:
    """refs.json -> {obj_id: (scene_id, im_id)}; default path ROOT/refs.json (empty if absent)."""
    from pathlib import Path

    from sinref_app.errors import DatasetError
    from sinref_app.io.bop import load_json

    p = Path(path) if path is not None else dataset.root / "refs.json"
    if path is None and not p.exists():
        return {}
    raw = load_json(p)
    if not isinstance(raw, dict):
        raise DatasetError(f"{p}: refs.json must map obj_id to {{\"scene_id\": S, \"im_id\": I}}")
    out = {}
    for k, v in raw.items():
        try:
            ids = (int(k), v["scene_id"], v["im_id"])
            if any(isinstance(x, bool) or not isinstance(x, int) or x < 0 for x in ids[1:]) or ids[0] < 1:
                raise ValueError("ids must be non-negative integers (obj_id >= 1)")
            out[ids[0]] = (ids[1], ids[2])
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{p}: entry {k!r} must be {{\"scene_id\": S, \"im_id\": I}}, got {v!r}") from e
    return out


def iter_targets(dataset: BopDataset, split: str, obj_ids: set[int], refs: dict[int, tuple[int, int]], min_visib: float):
    """(scene, im_id, gt_index, instance) for every evaluation target."""
    for sid in dataset.scene_ids(split):
        scene = dataset.scene(sid, split)
        for im_id in scene.image_ids():
            infos = scene.gt_info(im_id)
            for gi, inst in enumerate(scene.gt(im_id)):
                if inst.obj_id not in obj_ids or refs.get(inst.obj_id) == (sid, im_id):
                    continue
                if infos and gi < len(infos) and float(infos[gi].get("visib_fract", 1.0)) < min_visib:
                    continue
                yield scene, im_id, gi, inst
