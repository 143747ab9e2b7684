"""Correspondence diagnostics of a SinRef-6D checkpoint on held-out training-style pairs.

What it measures (``sinref train --diagnose``), per stage, on pairs built exactly as in training
(query = one instance, reference = another instance of the same object with its GT pose) but
without augmentation and from scenes the training run did not use:

* ``acc``: argmax of the affinity row == the published label (background, or the exact nearest
  reference point within ``loss_dis_thres``), over all query points;
* ``baseline``: the accuracy of calling every point background (``1 - fg_frac``);
* ``fg_acc``: the same on foreground points only (exact nearest reference point);
* ``fg_hit``: foreground points whose argmax is a reference point lying within ``loss_dis_thres``
  of the point's true object-frame position (a *correct correspondence*, not necessarily the
  nearest one: with ~10 reference points inside the threshold the exact label is a fine
  distinction the pose solve does not need); ``hit_acc`` = that on foreground plus argmax == bg on
  background points; ``bg_recall``; ``fg_called_bg``;
* ``soft_err``: mean distance (radius units) between a foreground point's ungated soft
  correspondence (row-normalised dual-softmax foreground block times the reference points) and its
  true object-frame position;
* label balance: ``fg_frac``, ``k_within`` (mean number of reference points within the threshold of
  a foreground point) and the threshold in object-diameter units (``thres_diam``: ``thres * r /
  d`` with d the largest distance between two reference points, a lower bound of the diameter);
* loss scale: the row cross entropy on background rows and on foreground rows, and the row
  probability of the background slot on foreground points (``p_bg_fg``) against the largest single
  reference point's (``p_max_fg``) and the effective number of reference points the foreground mass
  is spread over (``k_eff`` = exp(entropy) of the row's foreground part).

Stages: ``coarse`` (iteration 0, centred query), ``refine_gt`` (refine stage from the noisy GT
pose, as in training) and ``refine`` (refine stage from the pose the coarse stage solves with the
ungated weighted SVD; inference solves with the gated correspondences first and falls back to the
ungated ones, so this row is the fallback's start, a lower bound of inference's when the gate finds
nothing).
"""

from __future__ import annotations

import numpy as np
import torch

from sinref_app.model.config import TrainConfig
from sinref_app.model.data import BopPairSampler
from sinref_app.model.loss import correspondence_labels, noisy_pose
from sinref_app.model.train import sample_batch
from sinref_app.model.wsvd import ungated_correspondences, weighted_svd

STAGES = ("coarse", "refine_gt", "refine")


def correspondence_stats(S: torch.Tensor, q: torch.Tensor, r: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor,
                         thres: float) -> dict[str, float]:
    """Sums and counts of the diagnostics for one affinity (see module docstring).

    S (B, N1+1, N2+1) with background row/column 0; q (B, N1, 3) query points in the camera frame,
    r (B, N2, 3) reference points in the object frame, R_gt (B, 3, 3), t_gt (B, 3): radius units.
    Returns raw sums (``*_n`` counts) so that batches can be pooled with :func:`pool`.
    """
    S = S.double()
    lab1, _ = correspondence_labels(q.double(), r.double(), R_gt.double(), t_gt.double(), thres)
    g = (q.double() - t_gt.double().unsqueeze(1)) @ R_gt.double()  # true object-frame positions
    rd = r.double()
    D = torch.cdist(g, rd, compute_mode="donot_use_mm_for_euclid_dist")  # (B, N1, N2)
    rows = S[:, 1:, :]
    pred = rows.argmax(-1)  # (B, N1), 0 = bg
    fg = lab1 > 0
    bg = ~fg
    d_pred = torch.gather(D, 2, (pred - 1).clamp(min=0).unsqueeze(-1)).squeeze(-1)
    hit = (pred > 0) & (d_pred <= thres)
    logp = torch.log_softmax(rows, dim=-1)
    p = logp.exp()
    ce = -torch.gather(logp, 2, lab1.unsqueeze(-1)).squeeze(-1)
    pf = p[..., 1:]
    pf_n = pf / pf.sum(-1, keepdim=True).clamp(min=1e-300)
    k_eff = torch.exp(-(pf_n * torch.log(pf_n.clamp(min=1e-300))).sum(-1))
    targets, _ = ungated_correspondences(S, rd)
    soft_err = (targets - g).norm(dim=-1)
    diam = torch.cdist(rd, rd).amax(dim=(1, 2))  # (B,) radius units
    nf, nb = float(fg.sum()), float(bg.sum())
    return {
        "points_n": float(lab1.numel()), "fg_n": nf, "bg_n": nb, "pairs_n": float(S.shape[0]),
        "acc": float((pred == lab1).sum()), "fg_acc": float((pred == lab1)[fg].sum()),
        "fg_hit": float(hit[fg].sum()), "bg_recall": float((pred == 0)[bg].sum()),
        "fg_called_bg": float((pred == 0)[fg].sum()),
        "soft_err": float(soft_err[fg].sum()), "k_within": float((D <= thres).sum(-1)[fg].double().sum()),
        "ce_fg": float(ce[fg].sum()), "ce_bg": float(ce[bg].sum()),
        "p_bg_fg": float(p[..., 0][fg].sum()), "p_max_fg": float(pf.amax(-1)[fg].sum()), "k_eff": float(k_eff[fg].sum()),
        "thres_diam": float((thres / diam).sum()),
    }


_PER_FG = ("fg_acc", "fg_hit", "fg_called_bg", "soft_err", "k_within", "ce_fg", "p_bg_fg", "p_max_fg", "k_eff")


def pool(parts: list[dict[str, float]]) -> dict[str, float]:
    """Pool :func:`correspondence_stats` sums into means (accuracies as fractions in [0, 1])."""
    tot = {k: sum(p[k] for p in parts) for k in parts[0]}
    n, nf, nb = tot["points_n"], max(tot["fg_n"], 1.0), max(tot["bg_n"], 1.0)
    out = {"pairs": int(tot["pairs_n"]), "points": int(n), "fg_frac": tot["fg_n"] / n, "baseline": tot["bg_n"] / n,
           "acc": tot["acc"] / n, "hit_acc": (tot["fg_hit"] + tot["bg_recall"]) / n,
           "bg_recall": tot["bg_recall"] / nb, "ce_bg": tot["ce_bg"] / nb, "thres_diam": tot["thres_diam"] / tot["pairs_n"]}
    out.update({k: tot[k] / nf for k in _PER_FG})
    return out


@torch.no_grad()
def stage_affinities(net, batch: dict, gen: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """The last-block affinity of each diagnosed stage for one collated batch (radius units); the
    refine stage from ground truth gets the training's pose noise (:class:`TrainConfig`)."""
    tc = TrainConfig()
    q, r, R_gt, t_gt = batch["q_pts"], batch["r_pts"], batch["R_gt"], batch["t_gt"]
    f_q = net.encode_image(batch["q_img"], batch["q_uv"])
    f_r = net.encode_image(batch["r_img"], batch["r_uv"])
    geo_q, idx_q = net.encode_geometry(q, batch["q_sidx"])
    geo_r, idx_r = net.encode_geometry(r, batch["r_sidx"])
    d_r = {ps: net.dense_features(r, f_r, ps) for ps in {net.point_scale(0), net.point_scale(1)}}  # once per scale

    def run(it: int, q_focal: torch.Tensor) -> torch.Tensor:
        ps = net.point_scale(it)
        return net.match(it, net.dense_features(q_focal, f_q, ps), idx_q, geo_q, d_r[ps], idx_r, geo_r)[-1]

    out = {"coarse": run(0, q - q.mean(dim=1, keepdim=True))}
    R0, t0 = noisy_pose(R_gt, t_gt, tc.rot_noise_deg, tc.trans_noise, gen)
    out["refine_gt"] = run(1, (q - t0.unsqueeze(1)) @ R0)
    tg, w = ungated_correspondences(out["coarse"].double(), r.double())
    R1, t1 = weighted_svd(tg, q.double(), w + 1e-12)
    out["refine"] = run(1, ((q.double() - t1.unsqueeze(1)) @ R1).float())
    return out


def diagnose(net, sampler: BopPairSampler, n_pairs: int = 64, seed: int = 0, batch_size: int = 4) -> dict:
    """Pooled diagnostics per stage over ``n_pairs`` pairs drawn from ``sampler`` (seeded)."""
    cfg = net.cfg
    net.eval()
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    parts: dict[str, list] = {s: [] for s in STAGES}
    done = 0
    while done < n_pairs:
        # the training's sampler without augmentation (its bounded redraws of unusable instances)
        batch = sample_batch(sampler, cfg, TrainConfig(), rng, min(batch_size, n_pairs - done), augment=False)
        sims = stage_affinities(net, batch, gen)
        for s in STAGES:
            parts[s].append(correspondence_stats(sims[s], batch["q_pts"], batch["r_pts"], batch["R_gt"], batch["t_gt"],
                                                 cfg.loss_dis_thres))
        done += int(batch["q_pts"].shape[0])
    return {s: pool(parts[s]) for s in STAGES}


def format_report(res: dict) -> str:
    """A table, one row per stage, accuracies in %."""
    cols = [("acc", "acc", 100), ("baseline", "all-bg", 100), ("hit_acc", "hit_acc", 100), ("fg_acc", "fg_acc", 100),
            ("fg_hit", "fg_hit", 100), ("bg_recall", "bg_rec", 100), ("fg_called_bg", "fg->bg", 100),
            ("soft_err", "soft_err_r", 1), ("p_bg_fg", "p_bg|fg", 1), ("p_max_fg", "p_max|fg", 1), ("k_eff", "k_eff", 1),
            ("ce_fg", "CE_fg", 1), ("ce_bg", "CE_bg", 1)]
    lines = ["stage      " + " ".join(f"{h:>10}" for _, h, _ in cols)]
    for s, m in res.items():
        lines.append(f"{s:<10} " + " ".join(f"{m[k] * f:>10.3f}" if f == 1 else f"{m[k] * f:>10.1f}" for k, _, f in cols))
    m = next(iter(res.values()))
    lines.append(f"pairs {m['pairs']}, points {m['points']}; foreground fraction {m['fg_frac']:.3f}; reference points within"
                 f" the threshold of a foreground point: {m['k_within']:.1f}; threshold = {m['thres_diam']:.3f} x the"
                 f" reference cloud's extent")
    return "\n".join(lines)
