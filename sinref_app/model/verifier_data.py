"""Training data of the pose verifier: the geometric estimator's own candidates on simulated
scenes, labelled from ground truth.

For every query of a BOP dataset under the single-reference protocol (``refs.json``, GT visible
masks, as :mod:`sinref_app.bench.predict`), the geometric estimator runs once; its candidates
(``PoseEstimate.details["candidates"]``, best hand-set rank first) become samples, candidate 0
replaced by the estimator's returned pose and score (what ``geometric`` answers), so that
"verifier picks candidate 0" is exactly the geometric estimator's answer. Each candidate gets its
ADD(-S) error over the model's diameter ``d`` (the benchmark's metric and model points).

Files: ``DIR/chunk_XXXXX.npz`` (numpy only, read with ``allow_pickle=False``), one per
:data:`CHUNK_QUERIES` queries, written atomically, so Ctrl-C keeps everything finished so far;
``DIR/info.json`` says what made them. Arrays: ``images`` (N, CHANNELS, S, S) uint8
(:func:`quantise`), ``scalars`` (N, N_SCALARS) float32, ``err_d`` (N,) float32, ``query`` (N,)
int64 (a running query number, unique over the folder's chunks), ``cand`` (N,) int64 (position in
the hand-set ranking), ``obj_id`` (N,) int64.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sinref_app.errors import DatasetError
from sinref_app.io.atomic import atomic_write_bytes, atomic_write_json
from sinref_app.model.verifier_features import CHANNELS, candidate_features, reference_points

CHUNK_QUERIES = 50
DEPTH_CHANNELS = (8, 9, 10)  # channels in [-1, 1]; the others are in [0, 1]


def quantise(images: np.ndarray) -> np.ndarray:
    """float32 channels -> uint8: [0, 1] channels x255, [-1, 1] channels (x+1) x127.5."""
    q = np.empty(images.shape, np.uint8)
    for c in range(images.shape[1]):
        x = images[:, c]
        x = (x + 1.0) * 127.5 if c in DEPTH_CHANNELS else x * 255.0
        q[:, c] = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    return q


def dequantise(q: np.ndarray) -> np.ndarray:
    """uint8 -> float32 (the inverse of :func:`quantise` up to its rounding)."""
    x = q.astype(np.float32)
    out = x / 255.0
    for c in DEPTH_CHANNELS:
        if c < q.shape[1]:
            out[:, c] = x[:, c] / 127.5 - 1.0
    return out


def geometric_candidates(estimate) -> list[dict]:
    """The candidates of a geometric ``PoseEstimate`` with candidate 0 replaced by the returned pose."""
    from sinref_app.estimation.scoring import PoseScore

    cands = list(estimate.details.get("candidates") or [])
    if not cands:
        return []
    final = PoseScore(**estimate.details["score"])
    cands[0] = {**cands[0], "name": "returned", "T_obj2cam": np.asarray(estimate.T_obj2cam, np.float64),
                "score": final, "rank": float(final.rank)}
    return cands


def _write_chunk(out: Path, k: int, parts: list[dict]) -> None:
    arrays = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(out / f"chunk_{k:05d}.npz", buf.getvalue())


def build_dataset(dataset_root: Path, out: Path, *, split: str = "test", limit_per_object: int | None = None,
                  progress: bool = True, cancelled: Callable[[], bool] = lambda: False, log=print) -> dict:
    """Run the geometric estimator over every query and write the labelled candidates; returns stats."""
    from sinref_app.estimation.geometric import GeometricEstimator
    from sinref_app.geometry.pointcloud import farthest_point_sample_indices
    from sinref_app.io.bop import BopDataset
    from sinref_app.io.bop_protocol import (
        build_references, for_each_target, iter_targets, limit_per_object_targets, load_refs,
    )
    from sinref_app.metrics.evaluation import N_MODEL_POINTS
    from sinref_app.metrics.pose_errors import add_or_adds

    ds = BopDataset(dataset_root)
    refs = load_refs(ds)
    if not refs:
        raise DatasetError(f"{dataset_root} has no refs.json (make it with `sinref synth --preset bench`)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if any(out.glob("chunk_*.npz")):
        raise DatasetError(f"{out} already holds verifier chunks; choose an empty folder")
    references = build_references(ds, refs, split)
    ref_pts = {oid: reference_points(r) for oid, r in references.items()}
    targets = limit_per_object_targets(list(iter_targets(ds, split, set(references), refs, 0.1)), limit_per_object)
    est = GeometricEstimator()
    model_pts: dict[int, np.ndarray] = {}
    parts: list[dict] = []
    state = {"chunk": 0, "query": 0, "samples": 0, "found": 0, "picked": 0}

    def one(scene, im_id, inst, rgb, depth, K, mask, stats):
        oid = inst.obj_id
        e = est.estimate(references[oid], rgb, depth, K, mask)
        cands = geometric_candidates(e) if e.ok else []
        if not cands:
            stats["no_estimate"] += 1
            return
        if oid not in model_pts:
            V = ds.load_model(oid).vertices
            model_pts[oid] = V[farthest_point_sample_indices(V, N_MODEL_POINTS)]
        info = ds.models_info[oid]
        err = np.array([add_or_adds(c["T_obj2cam"], inst.T_obj2cam, model_pts[oid], info.is_symmetric) / info.diameter
                        for c in cands], np.float32)
        imgs, scalars = candidate_features(ref_pts[oid], cands, rgb, depth, K, mask)
        n = len(cands)
        parts.append({"images": quantise(imgs), "scalars": scalars, "err_d": err,
                      "query": np.full(n, state["query"], np.int64), "cand": np.arange(n, dtype=np.int64),
                      "obj_id": np.full(n, oid, np.int64)})
        state["query"] += 1
        state["samples"] += n
        state["found"] += int(np.any(err < 0.1))
        state["picked"] += int(err[0] < 0.1)
        stats["estimated"] += 1
        if len(parts) >= CHUNK_QUERIES:
            _write_chunk(out, state["chunk"], parts)
            state["chunk"] += 1
            parts.clear()

    # the protocol's loop: each frame loaded once, bad input counted per target, Ctrl-C keeps what is done
    stats = for_each_target(targets, one, "verifier data", progress, cancelled, estimated=0, no_estimate=0)
    stats["cancelled"] = stats.get("cancelled", False) or len(stats["target_keys"]) < len(targets)
    for reason, n in stats["reasons"].items():
        log(f"skipped {n} target(s): {reason}")
    if parts:  # also after Ctrl-C: keep the finished queries
        _write_chunk(out, state["chunk"], parts)
        state["chunk"] += 1
    summary = {"dataset": str(dataset_root), "split": split, "queries": state["query"], "samples": state["samples"],
               "chunks": state["chunk"], "objects": sorted(int(o) for o in references),
               "object_names": _object_names(ds, set(references)),
               "oracle_within_0.1d": state["found"] / max(state["query"], 1),
               "geometric_within_0.1d": state["picked"] / max(state["query"], 1),
               "no_estimate": stats.get("no_estimate", 0), "bad_input": stats.get("bad_input", 0),
               "cancelled": bool(stats.get("cancelled", False)), "channels": CHANNELS}
    atomic_write_json(out / "info.json", summary, indent=1)
    return summary


def _object_names(ds, obj_ids: set[int]) -> dict[str, str]:
    p = ds.root / "objects.json"
    try:
        raw = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    items = raw.items() if isinstance(raw, dict) else enumerate(raw)
    names = {}
    for k, v in items:
        if isinstance(v, dict) and "name" in v:
            oid = int(v.get("obj_id", k))
            if oid in obj_ids:
                names[str(oid)] = str(v["name"])
    return names


def load_dataset(folders: list[Path]) -> dict[str, np.ndarray]:
    """Concatenate the chunks of one or more data folders (query numbers kept unique across folders)."""
    keys = ("images", "scalars", "err_d", "query", "cand", "obj_id")
    acc: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    offset = 0
    for folder in folders:
        files = sorted(Path(folder).glob("chunk_*.npz"))
        if not files:
            raise DatasetError(f"{folder} holds no verifier chunks (chunk_*.npz)")
        top = 0
        for f in files:
            try:
                with np.load(f, allow_pickle=False) as z:
                    for k in keys:
                        acc[k].append(z[k] + offset if k == "query" else z[k])
                    top = max(top, int(z["query"].max()) + 1)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
                raise DatasetError(f"{f} is not a verifier chunk: {e}") from e
        offset += top
    return {k: np.concatenate(v) for k, v in acc.items()}
