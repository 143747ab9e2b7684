"""Model statistics for ``sinref bench model``: parameter counts and per-object inference time.

Timing protocol: one synthetic object (a noisy box-shaped partial cloud with an image crop) is
run through the full inference path of the SinRef loop — reference encoding (cached in use, so
reported separately), query encoding, ``infer_iterations`` (3) loop iterations with the Point
SSM on the focalised query, the stage's GeoTransformer blocks, the dual-softmax correspondences
and the weighted SVD — with ``torch.set_num_threads(threads)``. Untrained weights are used: the
cost does not depend on the values. The median of ``repeats`` runs after one warm-up is reported.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from sinref_app.estimation.loop import CloudView, run_sinref_loop
from sinref_app.model.checkpoint import count_parameters
from sinref_app.model.config import get_config
from sinref_app.model.estimator import LearnedBackend
from sinref_app.model.network import SinRefNet


def _synthetic_views(n: int, seed: int = 0) -> tuple[CloudView, CloudView]:
    """A 10 cm box's visible faces seen from one side, as reference (object frame) and query (camera)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.05, 0.05, size=(n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = -0.05  # three visible faces
    H = W = 240
    pix = rng.integers(40, 200, size=(n, 2))
    rgb = rng.integers(0, 255, size=(H, W, 3), dtype=np.uint8)
    mask = np.zeros((H, W), bool)
    mask[40:200, 40:200] = True
    ref = CloudView(pts, rng.uniform(size=(n, 3)), pix, rgb, mask)
    q = CloudView(pts + np.array([0.02, -0.01, 0.8]), rng.uniform(size=(n, 3)), pix, rgb, mask)
    return ref, q


def time_inference(name: str, threads: int = 2, repeats: int = 3, iterations: int | None = None) -> dict:
    """Per-object inference time of configuration ``name`` (seconds; see module docstring)."""
    cfg = get_config(name)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        net = SinRefNet(cfg).eval()
        ref, q = _synthetic_views(max(2 * cfg.n_points, 4096))
        its = iterations or cfg.infer_iterations
        totals, refs, per_object = [], [], []
        for r in range(repeats + 1):
            backend = LearnedBackend(net)
            t0 = time.perf_counter()
            res = run_sinref_loop(backend, ref, q, its)
            t1 = time.perf_counter()
            if r == 0:
                continue  # warm-up
            totals.append(t1 - t0)
            refs.append(res.timings["prepare_reference"])
            per_object.append(t1 - t0 - res.timings["prepare_reference"])
        return {
            "config": name, "parameters": count_parameters(net), "threads": threads, "iterations": its,
            "n_points": cfg.n_points, "crop_px": cfg.crop, "dim": cfg.dim,
            "per_object_s": float(np.median(per_object)), "reference_encoding_s": float(np.median(refs)),
            "per_object_with_reference_s": float(np.median(totals)), "repeats": repeats,
        }
    finally:
        torch.set_num_threads(old)


def model_stats(config_names: list[str] | tuple[str, ...] = ("cpu-small", "paper"), threads: int = 2, repeats: int = 3,
                also_one_thread: bool = True) -> dict:
    """Parameter counts and per-object inference time (3 iterations, ``threads`` CPU threads).

    With ``also_one_thread`` the time with 1 thread is added (``per_object_s_1_thread``): on a
    machine whose cores are shared with other work, 1 thread is often faster (OpenMP spinning).
    """
    try:
        load = os.getloadavg()[0]
    except OSError:  # pragma: no cover - not on every platform
        load = None
    out = {"threads": threads, "cpu_count": os.cpu_count(), "torch": torch.__version__, "load_average_1min": load,
           "note": "per_object_s excludes the reference encoding, which is cached per reference record", "configs": {}}
    for name in config_names:
        reps = repeats if get_config(name).n_points <= 1024 else 1
        stats = time_inference(name, threads, reps)
        if also_one_thread and threads != 1:
            stats["per_object_s_1_thread"] = time_inference(name, 1, reps)["per_object_s"]
        out["configs"][name] = stats
    return out
