"""Evaluate pose results against a BOP dataset's ground truth.

Targets: every GT instance in the split of the evaluated objects with ``visib_fract >=
min_visib``, except the frames used as single references (``refs.json``). An instance without
an estimate counts as a failure (error = inf). If a frame shows the same object several times,
each GT instance takes the estimate with the lowest error (our predictions are per instance).

Reported per object and as the mean over objects: ADD(-S)-0.1d recall (ADD-S for objects
marked symmetric in models_info), AUC of ADD(-S) on [0, 10 cm] (YCB-V style), BOP average
recalls AR_MSSD and AR_MSPD, AR_VSD (the model rendered under both poses against the test depth,
:mod:`sinref_app.metrics.vsd`; models with faces only), median rotation (deg) / translation (mm)
errors and time.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from sinref_app.geometry.pointcloud import farthest_point_sample_indices
from sinref_app.geometry.transforms import rotation_error_deg
from sinref_app.io.bop import BopDataset
from sinref_app.io.results_csv import PoseResult
from sinref_app.io.bop_protocol import iter_targets, load_refs
from sinref_app.metrics.pose_errors import (
    MSPD_THRESHOLDS_PX,
    MSSD_THRESHOLDS,
    add_or_adds,
    auc,
    mspd,
    mssd,
    recall_at,
)
from sinref_app.metrics.vsd import VSD_TAUS, ModelRenderer, ar_vsd, depth_to_distance, vsd_errors

N_MODEL_POINTS = 1000  # FPS subsample of model vertices used for the errors
CURVE_THRESHOLDS = tuple(float(x) for x in np.linspace(0.0, 0.3, 61))  # fractions of the diameter


@dataclass
class ObjectScores:
    obj_id: int
    n_targets: int = 0
    add_errors: list[float] = field(default_factory=list)
    mssd_errors: list[float] = field(default_factory=list)  # fraction of diameter
    mspd_errors: list[float] = field(default_factory=list)  # px at 640 width
    vsd_errors: list[np.ndarray] = field(default_factory=list)  # (len(VSD_TAUS),) per target; empty = not computed
    rot_errors: list[float] = field(default_factory=list)
    trans_errors_mm: list[float] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    diameter: float = 0.0
    symmetric: bool = False

    def summary(self) -> dict:
        e = np.asarray(self.add_errors, dtype=float)
        fin = np.isfinite(np.asarray(self.rot_errors, dtype=float))
        return {
            "obj_id": self.obj_id,
            "targets": self.n_targets,
            "estimated": int(np.sum(np.isfinite(e))),
            "symmetric": self.symmetric,
            "add_s_01d": float(np.mean(e < 0.1 * self.diameter)) * 100 if e.size else float("nan"),
            "auc_add_s": auc(e),
            "ar_mssd": recall_at(self.mssd_errors, MSSD_THRESHOLDS) * 100,
            "ar_mspd": recall_at(self.mspd_errors, MSPD_THRESHOLDS_PX) * 100,
            "ar_vsd": ar_vsd(self.vsd_errors) * 100 if self.vsd_errors else float("nan"),
            "median_rot_deg": float(np.median(np.asarray(self.rot_errors)[fin])) if fin.any() else float("nan"),
            "median_trans_mm": float(np.median(np.asarray(self.trans_errors_mm)[fin])) if fin.any() else float("nan"),
            "median_time_s": float(np.median(self.times)) if self.times else float("nan"),
            # accuracy vs ADD(-S) threshold at CURVE_THRESHOLDS x diameter (for error-curve plots)
            "curve": [float(np.mean(e < th * self.diameter)) if e.size else float("nan") for th in CURVE_THRESHOLDS],
        }


def evaluate_results(
    dataset: BopDataset,
    results: list[PoseResult],
    split: str = "test",
    refs: dict[int, tuple[int, int]] | None = None,
    obj_ids: set[int] | None = None,
    min_visib: float = 0.1,
    target_keys: set[tuple[int, int, int]] | None = None,
    overlaps: dict[tuple[int, int, int], float] | None = None,
    vsd: bool = True,
) -> dict:
    """Per-object and mean scores (see module docstring).

    ``target_keys``: if given, only these (scene_id, im_id, gt_index) targets are scored (a run
    limited to N queries per object is scored on the queries it tried).
    ``overlaps``: {(scene_id, im_id, gt_index): reference overlap} from
    :func:`sinref_app.metrics.overlap.reference_overlaps`; adds ``by_overlap``, the ADD(-S)-0.1d
    recall pooled over targets below and above :data:`sinref_app.metrics.overlap.LOW_OVERLAP`.
    ``vsd``: also compute AR_VSD (renders the model twice per target, ~10-20 ms each).
    """
    refs = load_refs(dataset) if refs is None else refs
    by_key: dict[tuple[int, int, int], list[PoseResult]] = defaultdict(list)
    for r in results:
        by_key[(r.scene_id, r.im_id, r.obj_id)].append(r)
    if obj_ids is None:
        obj_ids = {r.obj_id for r in results} or set(refs)
    scores: dict[int, ObjectScores] = {}
    model_pts: dict[int, np.ndarray] = {}
    renderers: dict[int, ModelRenderer | None] = {}
    frame_distance: tuple[tuple[int, int], np.ndarray] | None = None  # the last frame's test distance image
    passed: dict[tuple[int, int, int], bool] = {}  # target -> ADD(-S) < 0.1 d
    for scene, im_id, gi, inst in iter_targets(dataset, split, obj_ids, refs, min_visib):
        if target_keys is not None and (scene.scene_id, im_id, gi) not in target_keys:
            continue
        oid = inst.obj_id
        info = dataset.models_info[oid]
        if oid not in model_pts:
            model = dataset.load_model(oid)
            V = model.vertices
            model_pts[oid] = V[farthest_point_sample_indices(V, N_MODEL_POINTS)]
            has_mesh = vsd and model.faces is not None and len(model.faces) > 0
            renderers[oid] = ModelRenderer(V, model.faces) if has_mesh else None
            scores[oid] = ObjectScores(oid, diameter=info.diameter, symmetric=info.is_symmetric)
        s = scores[oid]
        s.n_targets += 1
        cands = by_key.get((scene.scene_id, im_id, oid), [])
        key = (scene.scene_id, im_id, gi)
        passed[key] = False
        if not cands:
            for lst in (s.add_errors, s.mssd_errors, s.mspd_errors, s.rot_errors, s.trans_errors_mm):
                lst.append(float("inf"))
            if renderers[oid] is not None:
                s.vsd_errors.append(np.ones(len(VSD_TAUS)))  # no estimate: fails every threshold
            continue
        pts = model_pts[oid]
        cam = scene.camera(im_id)
        syms = info.symmetry_transforms()
        best = min(cands, key=lambda r: add_or_adds(r.T_obj2cam, inst.T_obj2cam, pts, info.is_symmetric))
        s.add_errors.append(add_or_adds(best.T_obj2cam, inst.T_obj2cam, pts, info.is_symmetric))
        passed[key] = s.add_errors[-1] < 0.1 * info.diameter
        s.mssd_errors.append(mssd(best.T_obj2cam, inst.T_obj2cam, pts, syms) / info.diameter)
        s.mspd_errors.append(mspd(best.T_obj2cam, inst.T_obj2cam, pts, cam.intrinsics.K, syms) * 640.0 / cam.intrinsics.width)
        s.rot_errors.append(rotation_error_deg(best.T_obj2cam[:3, :3], inst.T_obj2cam[:3, :3]))
        s.trans_errors_mm.append(float(np.linalg.norm(best.T_obj2cam[:3, 3] - inst.T_obj2cam[:3, 3]) * 1000))
        if renderers[oid] is not None:
            K = cam.intrinsics
            if frame_distance is None or frame_distance[0] != (scene.scene_id, im_id):  # targets come frame by frame
                frame_distance = ((scene.scene_id, im_id), depth_to_distance(scene.load_depth_m(im_id), K))
            dist_test = frame_distance[1]
            s.vsd_errors.append(vsd_errors(dist_test, renderers[oid].render_distance(best.T_obj2cam, K),
                                           renderers[oid].render_distance(inst.T_obj2cam, K), info.diameter))
        if best.time_s >= 0:
            s.times.append(best.time_s)
    per_obj = [scores[k].summary() for k in sorted(scores)]
    keys = ("add_s_01d", "auc_add_s", "ar_mssd", "ar_mspd", "ar_vsd", "median_rot_deg", "median_trans_mm", "median_time_s")
    mean = {k: _mean_of_finite([o[k] for o in per_obj]) for k in keys}
    all_times = [t for s in scores.values() for t in s.times]
    mean["median_time_s"] = float(np.median(all_times)) if all_times else float("nan")
    mean["targets"] = int(sum(o["targets"] for o in per_obj))
    mean["estimated"] = int(sum(o["estimated"] for o in per_obj))
    report = {"split": split, "per_object": per_obj, "mean": mean}
    if overlaps is not None:
        report["by_overlap"] = recall_by_overlap(passed, overlaps)
    return report


def _mean_of_finite(values: list[float]) -> float:
    """Mean of the finite values (nan if there are none, e.g. AR_VSD without meshes)."""
    v = np.asarray(values, dtype=float)
    return float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan")


def recall_by_overlap(passed: dict[tuple[int, int, int], bool], overlaps: dict[tuple[int, int, int], float]) -> dict:
    """ADD(-S)-0.1d recall (%) pooled over the targets below / at or above the low-overlap threshold."""
    from sinref_app.metrics.overlap import LOW_OVERLAP

    out = {"threshold": LOW_OVERLAP}
    for name, sel in (("low", lambda o: o < LOW_OVERLAP), ("high", lambda o: o >= LOW_OVERLAP)):
        hits = [ok for k, ok in passed.items() if k in overlaps and sel(overlaps[k])]
        out[name] = {"targets": len(hits), "add_s_01d": 100.0 * float(np.mean(hits)) if hits else float("nan")}
    return out


def format_table(report: dict, title: str = "") -> str:
    """Plain-text per-object and mean table."""
    cols = [  # (header, key, width, decimals or None for integers / flags)
        ("obj", "obj_id", 5, None), ("n", "targets", 4, None), ("est", "estimated", 4, None), ("sym", "symmetric", 3, None),
        ("ADD(-S)-0.1d%", "add_s_01d", 13, 1), ("AUC%", "auc_add_s", 6, 1), ("AR_MSSD%", "ar_mssd", 8, 1),
        ("AR_MSPD%", "ar_mspd", 8, 1), ("AR_VSD%", "ar_vsd", 7, 1), ("rot_deg", "median_rot_deg", 7, 1), ("t_mm", "median_trans_mm", 6, 1),
        ("time_s", "median_time_s", 6, 3),
    ]

    def cell(v, width: int, dec: int | None) -> str:
        if isinstance(v, bool):
            return f"{'y' if v else 'n':>{width}}"
        if isinstance(v, str) or dec is None:
            return f"{v:>{width}}"
        return f"{v:>{width}.{dec}f}"

    lines = [title] if title else []
    lines.append(" ".join(f"{h:>{w}}" for h, _, w, _ in cols))
    for o in report["per_object"]:
        lines.append(" ".join(cell(o[k], w, d) for _, k, w, d in cols))
    m = {**report["mean"], "obj_id": "mean", "symmetric": ""}
    lines.append(" ".join(cell(m[k], w, d) for _, k, w, d in cols))
    return "\n".join(lines)
