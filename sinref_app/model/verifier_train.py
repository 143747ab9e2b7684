"""Training the pose verifier on :mod:`sinref_app.model.verifier_data` folders.

Batches are whole queries (every candidate of ``queries_per_batch`` queries), so the listwise term
of :func:`~sinref_app.model.verifier.verifier_loss` compares a query's candidates with each other.
After every epoch the held-out folders (other objects) are scored by what the estimator does: the
share of queries whose chosen candidate is within 0.1 d, with the ranking rule's ``rank_weight``
and ``margin`` picked on a small grid (on the held-out data, never on the benchmark); the best
epoch's weights and rule are kept. Progress with tqdm; Ctrl-C ends training after the current
batch and keeps the best checkpoint so far. ``log.json`` in the output holds the curve.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from sinref_app.io.atomic import atomic_write_json
from sinref_app.model.verifier import VerifierConfig, VerifierNet, rank_candidates, save_verifier, verifier_loss
from sinref_app.model.verifier_data import dequantise, load_dataset
from sinref_app.model.verifier_features import RANK_SCALAR

RANK_WEIGHTS = (0.0, 0.5, 1.0, 2.0, 4.0)
MARGINS = (0.0, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 8
    batch: int = 256  # about this many candidates per step (whole queries)
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 1
    list_weight: float = 1.0
    flip_augment: bool = True  # mirror the crops left-right (the scalars do not change)
    max_per_query: int = 16  # candidates of a query drawn afresh each epoch (halves the CPU; all are scored on validation)


def _query_slices(query: np.ndarray) -> list[np.ndarray]:
    """Indices of each query's candidates (query numbers are contiguous runs)."""
    order = np.argsort(query, kind="stable")
    q = query[order]
    cuts = np.nonzero(np.diff(q))[0] + 1
    return np.split(order, cuts)


def _draw(group: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``k`` of a query's candidate indices, uniformly without replacement."""
    return group if len(group) <= k else rng.choice(group, size=k, replace=False)


@torch.no_grad()
def score_queries(net: VerifierNet, data: dict, chunk: int = 2048) -> np.ndarray:
    """Verifier logits for every sample (eval mode)."""
    net.eval()
    n = len(data["err_d"])
    out = np.empty(n, np.float64)
    for s in range(0, n, chunk):
        sl = slice(s, min(s + chunk, n))
        logit, _ = net(torch.from_numpy(dequantise(data["images"][sl])), torch.from_numpy(data["scalars"][sl]))
        out[sl] = logit.numpy()
    return out


def pick_rate(logits: np.ndarray, data: dict, groups: list[np.ndarray], rank_weight: float, margin: float) -> float:
    """Share of queries whose chosen candidate (:func:`rank_candidates`) is within 0.1 d."""
    ok = 0
    for g in groups:
        g = g[np.argsort(data["cand"][g])]
        k = rank_candidates(logits[g], data["scalars"][g, RANK_SCALAR], rank_weight, margin)
        ok += int(data["err_d"][g[k]] < 0.1)
    return ok / max(len(groups), 1)


def best_rule(logits: np.ndarray, data: dict, groups: list[np.ndarray]) -> tuple[float, float, float, dict]:
    """(pick rate, rank_weight, margin, grid) maximising the pick rate (ties: the smaller change)."""
    grid = {}
    best = (-1.0, 0.0, 0.0)
    for w in RANK_WEIGHTS:
        for m in MARGINS:
            r = pick_rate(logits, data, groups, w, m)
            grid[f"w={w},m={m}"] = r
            if r > best[0] + 1e-12:
                best = (r, w, m)
    return best[0], best[1], best[2], grid


def evaluate_folder(net: VerifierNet, folders: list[Path]) -> dict:
    """Hand-set pick, the checkpoint's rule, the verifier alone and the oracle on data folders."""
    data = load_dataset(folders)
    groups = _query_slices(data["query"])
    logits = score_queries(net, data)
    hand, oracle = hand_and_oracle(data, groups)
    return {"queries": len(groups), "hand_pick": hand, "oracle": oracle,
            "rule_pick": pick_rate(logits, data, groups, net.cfg.rank_weight, net.cfg.margin),
            "verifier_only_pick": pick_rate(logits, data, groups, 0.0, 0.0)}


def hand_and_oracle(data: dict, groups: list[np.ndarray]) -> tuple[float, float]:
    hand = np.mean([data["err_d"][g[np.argmin(data["cand"][g])]] < 0.1 for g in groups])
    oracle = np.mean([np.any(data["err_d"][g] < 0.1) for g in groups])
    return float(hand), float(oracle)


def train_verifier(train_dirs: list[Path], val_dirs: list[Path], out: Path, cfg: TrainConfig | None = None,
                   net_cfg: VerifierConfig | None = None, progress: bool = True, log=print) -> dict:
    from tqdm import tqdm

    cfg = cfg or TrainConfig()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    tr = load_dataset(train_dirs)
    va = load_dataset(val_dirs)
    g_tr, g_va = _query_slices(tr["query"]), _query_slices(va["query"])
    hand, oracle = hand_and_oracle(va, g_va)
    hand_tr, oracle_tr = hand_and_oracle(tr, g_tr)
    log(f"train: {len(g_tr)} queries, {len(tr['err_d'])} candidates (hand-set {100 * hand_tr:.1f} %, oracle "
        f"{100 * oracle_tr:.1f} %); validation: {len(g_va)} queries (hand-set {100 * hand:.1f} %, oracle {100 * oracle:.1f} %)")
    base = net_cfg or VerifierConfig()
    net = VerifierNet(base)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    mean_per_query = float(np.mean([min(len(g), cfg.max_per_query) for g in g_tr])) if g_tr else 1.0
    qpb = max(1, int(round(cfg.batch / mean_per_query)))
    steps_per_epoch = int(np.ceil(len(g_tr) / qpb))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=max(cfg.epochs * steps_per_epoch, 1))
    history = []
    best = {"val_pick": -1.0}
    out = Path(out)
    t0 = time.perf_counter()
    try:
        for ep in range(cfg.epochs):
            net.train()
            perm = rng.permutation(len(g_tr))
            losses = []
            bar = tqdm(range(steps_per_epoch), desc=f"verifier epoch {ep + 1}/{cfg.epochs}", disable=not progress)
            for s in bar:
                idx = np.concatenate([_draw(g_tr[i], cfg.max_per_query, rng) for i in perm[s * qpb:(s + 1) * qpb]])
                imgs = dequantise(tr["images"][idx])
                if cfg.flip_augment and rng.random() < 0.5:
                    imgs = imgs[..., ::-1].copy()
                logit, err = net(torch.from_numpy(imgs), torch.from_numpy(tr["scalars"][idx]))
                loss = verifier_loss(logit, err, torch.from_numpy(tr["err_d"][idx]), torch.from_numpy(tr["query"][idx]),
                                     cfg.list_weight)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                losses.append(float(loss))
                bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}")
            logits = score_queries(net, va)
            pick, w, m, grid = best_rule(logits, va, g_va)
            pure = pick_rate(logits, va, g_va, 0.0, 0.0)
            rec = {"epoch": ep + 1, "train_loss": float(np.mean(losses)), "val_pick": pick, "val_pick_verifier_only": pure,
                   "rank_weight": w, "margin": m, "seconds": time.perf_counter() - t0}
            history.append(rec)
            log(f"epoch {ep + 1}: loss {rec['train_loss']:.4f}, validation pick {100 * pick:.1f} % (w={w}, m={m}; "
                f"verifier alone {100 * pure:.1f} %; hand-set {100 * hand:.1f} %, oracle {100 * oracle:.1f} %)")
            if pick > best["val_pick"]:
                best = {**rec, "grid": grid}
                final_cfg = VerifierConfig(**{**asdict(base), "rank_weight": float(w), "margin": float(m), "training": {
                    "train": [str(p) for p in train_dirs], "val": [str(p) for p in val_dirs], "train_config": asdict(cfg),
                    "epoch": ep + 1, "val_pick": pick, "val_hand_pick": hand, "val_oracle": oracle,
                    "train_queries": len(g_tr), "val_queries": len(g_va)}})
                net.cfg = final_cfg
                save_verifier(out, net)
                net.cfg = base
    except KeyboardInterrupt:
        log("training cancelled; the best checkpoint so far is kept")
    result = {"best_epoch": best.get("epoch", 0), "best_val_pick": best["val_pick"], "val_hand_pick": hand,
              "val_oracle": oracle, "train_hand_pick": hand_tr, "train_oracle": oracle_tr, "history": history,
              "best_grid": best.get("grid", {})}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "log.json", result, indent=1)
    return result
