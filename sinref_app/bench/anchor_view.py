"""The dataset view the classical anchors (``../shared/bench/baseline_*.py``) run on: the same
targets as the project's estimator, so both are timed and scored on exactly the same queries."""

from __future__ import annotations

import json
from pathlib import Path


def anchor_view(dataset, targets, split: str, out: Path) -> tuple[Path, int]:
    """``out/anchor_view``: symlinks to the dataset's models, split and refs.json, and a
    ``test_targets_bop19.json`` that lists exactly ``targets`` (``(scene, im_id, gt_index,
    instance)`` tuples); returns (the view's folder, the number of (scene, image, object) targets)."""
    view = Path(out).resolve() / "anchor_view"  # absolute: the anchor runs in its own folder
    view.mkdir(parents=True, exist_ok=True)
    for name in ("models", split, "refs.json"):
        link = view / name
        if not link.exists():
            link.symlink_to((Path(dataset.root) / name).resolve())
    counts: dict[tuple, int] = {}
    for s, im, _, inst in targets:
        counts[(s.scene_id, im, inst.obj_id)] = counts.get((s.scene_id, im, inst.obj_id), 0) + 1
    (view / "test_targets_bop19.json").write_text(json.dumps(
        [{"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for (s, i, o), n in counts.items()]))
    return view, len(counts)


__all__ = ["anchor_view"]
