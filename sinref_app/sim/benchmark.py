"""Synthetic-data benchmark: generation speed and statistics of the bench preset.

:func:`run_synth_benchmark` generates the bench preset (or reads an existing dataset) and prints
frames/s plus the set's statistics: objects, queries per object, the visib_fract distribution and
planar / non-planar counts. :func:`dataset_statistics` computes the statistics of any dataset this
package wrote (it reads ``refs.json``, ``scene_gt_info.json`` and ``scene_sim.json``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sinref_app.io.bop import BopDataset, load_json

VISIB_BINS = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0001)
MIN_QUERY_VISIB = 0.1  # a query must show at least 10 % of the object


def dataset_statistics(root: str | Path, split: str = "test", min_visib: float = MIN_QUERY_VISIB) -> dict:
    """Statistics of a synthetic dataset: per-object queries (reference frames excluded)."""
    root = Path(root)
    ds = BopDataset(root)
    refs = {int(k): (int(v["scene_id"]), int(v["im_id"])) for k, v in load_json(root / "refs.json").items()}
    ref_frames = set(refs.values())
    names = {int(k): v["name"] for k, v in load_json(root / "objects.json").items()}
    per_obj: dict[int, dict] = {oid: {"name": names.get(oid, str(oid)), "queries": 0, "planar": 0, "non_planar": 0}
                                for oid in ds.obj_ids()}
    visib: list[float] = []
    n_frames = 0
    for sid in ds.scene_ids(split):
        sc = ds.scene(sid, split)
        sim_p = sc.folder / "scene_sim.json"
        sim = json.loads(sim_p.read_text()) if sim_p.exists() else {"objects": {}}
        for im_id in sc.image_ids():
            n_frames += 1
            if (sid, im_id) in ref_frames:
                continue
            for gt, info in zip(sc.gt(im_id), sc.gt_info(im_id)):
                v = float(info.get("visib_fract", 0.0))
                if v < min_visib:
                    continue
                d = per_obj.setdefault(gt.obj_id, {"name": str(gt.obj_id), "queries": 0, "planar": 0, "non_planar": 0})
                d["queries"] += 1
                planar = sim["objects"].get(str(gt.obj_id), {}).get("planar", True)
                d["planar" if planar else "non_planar"] += 1
                visib.append(v)
    hist, _ = np.histogram(visib, bins=VISIB_BINS)
    q = [d["queries"] for d in per_obj.values()]
    return {
        "root": str(root), "split": split, "frames": n_frames, "objects": len(per_obj), "refs": len(refs),
        "queries": int(sum(q)), "queries_min_per_object": int(min(q)) if q else 0,
        "planar": int(sum(d["planar"] for d in per_obj.values())),
        "non_planar": int(sum(d["non_planar"] for d in per_obj.values())),
        "visib_fract_hist": {f"{lo:.1f}-{min(hi, 1.0):.1f}": int(h) for lo, hi, h in zip(VISIB_BINS[:-1], VISIB_BINS[1:], hist)},
        "visib_fract_median": float(np.median(visib)) if visib else 0.0,
        "per_object": {str(k): v for k, v in sorted(per_obj.items())},
    }


def format_statistics(st: dict) -> str:
    lines = [
        f"dataset {st['root']} [{st['split']}]: {st['frames']} frames, {st['objects']} objects, {st['refs']} references",
        f"queries (visib_fract >= {MIN_QUERY_VISIB}): {st['queries']} total, >= {st['queries_min_per_object']} per object;"
        f" planar {st['planar']}, non-planar {st['non_planar']}",
        "visib_fract: " + ", ".join(f"{k}: {v}" for k, v in st["visib_fract_hist"].items())
        + f" (median {st['visib_fract_median']:.2f})",
    ]
    for oid, d in st["per_object"].items():
        lines.append(f"  obj {int(oid):3d} {d['name']:<22} queries {d['queries']:3d}  planar {d['planar']:3d}"
                     f"  non-planar {d['non_planar']:3d}")
    return "\n".join(lines)


def run_synth_benchmark(out_dir: str | Path, *, generate_data: bool = True, workers: int | None = None,
                        seed: int = 2026, image_scale: float = 1.0, rounds: int = 5, frames: int = 8,
                        progress: bool = True, print_fn=print) -> dict:
    """Generate the bench preset into ``out_dir`` (unless ``generate_data`` is False and it exists;
    it is built beside ``out_dir`` and swapped in when complete, an existing folder kept as ``.bak``),
    print generation frames/s and the set's statistics, and return them as a dict.

    Keys: everything of :func:`dataset_statistics` plus ``frames_per_s``, ``seconds``, ``workers``.
    """
    from sinref_app.sim.generate import bench_config, default_workers, generate_replacing

    out_dir = Path(out_dir)
    res: dict = {}
    if generate_data or not (out_dir / "refs.json").exists():
        w = workers or default_workers()
        cfg = bench_config(out_dir, seed=seed, workers=w, image_scale=image_scale, rounds=rounds, frames=frames)
        g, bak = generate_replacing(cfg, force=True, progress=progress)  # built beside out_dir, then swapped in
        if bak is not None:
            print_fn(f"kept the previous dataset as {bak}")
        res.update(frames_per_s=g.frames_per_s, steady_frames_per_s=g.steady_frames_per_s, seconds=g.seconds,
                   workers=g.workers, generated_frames=g.frames, cpu_frames_per_s_2cores=g.cpu_frames_per_s(2))
        print_fn(f"generation speed: {g.frames_per_s:.2f} frames/s wall clock ({g.frames} frames in {g.seconds:.1f} s,"
                 f" {g.workers} worker(s)); {g.steady_frames_per_s:.2f} frames/s once warm (asset loading excluded);"
                 f" {g.cpu_frames_per_s(2):.2f} frames/s on 2 dedicated cores (from CPU time)")
    st = dataset_statistics(out_dir, "test")
    res.update(st)
    print_fn(format_statistics(st))
    return res
