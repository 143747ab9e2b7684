"""Correspondence loss and the training forward pass (published code, model-notes §1.4, §1.6).

Ground truth: the query points mapped into the object frame with the GT pose,
``g = R_gt^T (p_q - t_gt)``; label of query point i = 1 + index of the nearest reference point if
that distance is <= ``loss_dis_thres`` (radius units; paper 0.15, "15 cm" in the text) else 0
(background); label of reference point j likewise over the query points. Loss per affinity:
``0.5 (CE_rows + CE_cols)``, summed over every block of every training iteration.

Training iterations (``cfg.train_iterations``, paper 2): iteration 0 uses the centred query
(``R = I``, ``t = centroid``) and the coarse stage; later iterations focalise the query with a
*noisy GT pose* (per-axis rotation noise with std drawn from ``rot_noise_deg``, clamped to 45 deg;
translation noise ``trans_noise`` radius units, clamped to 0.8) and use the refine stage, as the
published code does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from sinref_app.model.wsvd import dual_softmax, solve_pose, weighted_svd


def correspondence_labels(q_pts: torch.Tensor, r_pts: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor,
                          thres: float) -> tuple[torch.Tensor, torch.Tensor]:
    """q_pts (B, N1, 3) camera, r_pts (B, N2, 3) object, radius units -> labels (B, N1), (B, N2)."""
    g = (q_pts - t_gt.unsqueeze(1)) @ R_gt  # R^T (p - t) for row vectors
    D = torch.cdist(g, r_pts, compute_mode="donot_use_mm_for_euclid_dist")  # subtract first: labels near thres must not hinge on cancellation
    d1, i1 = D.min(dim=2)
    d2, i2 = D.min(dim=1)
    return torch.where(d1 <= thres, i1 + 1, 0), torch.where(d2 <= thres, i2 + 1, 0)


def correspondence_loss(S: torch.Tensor, lab1: torch.Tensor, lab2: torch.Tensor, bg_weight: float = 1.0) -> torch.Tensor:
    """S (B, N1+1, N2+1) -> scalar: rows (query points) and columns (reference points) classify
    over {bg} + the other cloud.

    ``bg_weight`` is the class weight of the background slot (published: 1). Why it exists: the
    background is ONE class while a foreground point's mass is shared by the ~10 reference points
    inside the threshold (the label is the nearest one, its neighbours look alike), so with equal
    weights the argmax is "background" unless the network is k times surer of foreground than of
    background; a weight near 1/k makes the argmax decide foreground vs background by their total
    masses. The mean is weighted (``F.cross_entropy(weight=...)``), so the loss scale stays that of
    the plain CE.
    """
    w1 = S.new_ones(S.shape[2])  # all ones (bg_weight 1): exactly the plain mean CE
    w1[0] = bg_weight
    w2 = S.new_ones(S.shape[1])
    w2[0] = bg_weight
    l1 = F.cross_entropy(S[:, 1:, :].transpose(1, 2), lab1, weight=w1)
    l2 = F.cross_entropy(S[:, :, 1:], lab2, weight=w2)
    return 0.5 * (l1 + l2)


def _euler_to_R(e: torch.Tensor) -> torch.Tensor:
    """(B, 3) XYZ Euler angles (rad) -> (B, 3, 3)."""
    cx, cy, cz = torch.cos(e).unbind(-1)
    sx, sy, sz = torch.sin(e).unbind(-1)
    o, z = torch.ones_like(cx), torch.zeros_like(cx)
    Rx = torch.stack([o, z, z, z, cx, -sx, z, sx, cx], -1).view(-1, 3, 3)
    Ry = torch.stack([cy, z, sy, z, o, z, -sy, z, cy], -1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, z, sz, cz, z, z, z, o], -1).view(-1, 3, 3)
    return Rz @ Ry @ Rx


def noisy_pose(R: torch.Tensor, t: torch.Tensor, rot_std_deg: tuple[float, ...], trans_std: float,
               gen: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """GT pose + noise (published ``aug_pose_noise``); t in radius units."""
    B = R.shape[0]
    stds = torch.tensor(rot_std_deg, dtype=R.dtype)[torch.randint(len(rot_std_deg), (B,), generator=gen)]
    e = (torch.randn(B, 3, generator=gen, dtype=R.dtype) * stds[:, None]).clamp(-45, 45) * (math.pi / 180)
    dt = (torch.randn(B, 3, generator=gen, dtype=R.dtype) * trans_std).clamp(-0.8, 0.8)
    return _euler_to_R(e).to(R) @ R, t + dt.to(t)


def pose_loss(S: torch.Tensor, q: torch.Tensor, r: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    """Soft-ADD of the pose solved by the differentiable weighted SVD (radius units, clamped at 2).

    Uses the *ungated* dual-softmax correspondences (no argmax background masks, which have no
    gradient), solved in float64: ``mean_j |R r_j + t - (R_gt r_j + t_gt)|`` over reference points.
    Not in the published code; an optional auxiliary term (``pose_loss_weight``) that gives every
    row of the affinity a gradient towards the right pose, which helps a short CPU run get out of
    the "everything is background" start (see TRAINING.md of the shipped weights).
    """
    A = dual_softmax(S.double())[:, 1:, 1:]
    w = A.sum(-1)
    targets = (A / (w.unsqueeze(-1) + 1e-9)) @ r.double()
    R, t = weighted_svd(targets, q.double(), w + 1e-9)
    rd = r.double()
    err = (rd @ R.transpose(1, 2) + t.unsqueeze(1) - (rd @ R_gt.double().transpose(1, 2) + t_gt.double().unsqueeze(1))).norm(dim=-1)
    return err.mean(dim=1).clamp(max=2.0).mean().to(S.dtype)


def training_forward(net, batch: dict, rot_std_deg: tuple[float, ...] = (15.0, 10.0, 5.0, 1.25, 1.0),
                     trans_std: float = 0.2, gen: torch.Generator | None = None,
                     pose_loss_weight: float = 0.0, bg_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """Loss and metrics for one batch (keys as produced by :mod:`sinref_app.model.data`).

    ``pose_loss_weight`` > 0 adds :func:`pose_loss` of the last block of every iteration;
    ``bg_weight`` is the background slot's class weight (:func:`correspondence_loss`)."""
    cfg = net.cfg
    q, r = batch["q_pts"], batch["r_pts"]  # (B, N, 3) radius units
    R_gt, t_gt = batch["R_gt"], batch["t_gt"]
    lab1, lab2 = correspondence_labels(q, r, R_gt, t_gt, cfg.loss_dis_thres)
    f_img_q = net.encode_image(batch["q_img"], batch["q_uv"])
    f_img_r = net.encode_image(batch["r_img"], batch["r_uv"])
    geo_q, idx_q = net.encode_geometry(q, batch["q_sidx"])
    geo_r, idx_r = net.encode_geometry(r, batch["r_sidx"])
    d_r_by_scale: dict[float, torch.Tensor] = {}  # the reference is already in the object frame
    total = q.new_zeros(())
    ce_total = 0.0
    metrics: dict[str, float] = {}
    for it in range(cfg.train_iterations):
        if it == 0:
            q_focal = q - q.mean(dim=1, keepdim=True)
        else:
            R0, t0 = noisy_pose(R_gt, t_gt, rot_std_deg, trans_std, gen)
            q_focal = (q - t0.unsqueeze(1)) @ R0
        ps = net.point_scale(it)
        if ps not in d_r_by_scale:
            d_r_by_scale[ps] = net.dense_features(r, f_img_r, ps)
        d_q = net.dense_features(q_focal, f_img_q, ps)
        sims = net.match(it, d_q, idx_q, geo_q, d_r_by_scale[ps], idx_r, geo_r, all_blocks=True)
        for S in sims:
            ce = correspondence_loss(S, lab1, lab2, bg_weight)
            ce_total += float(ce.detach())
            total = total + ce
        if pose_loss_weight > 0:
            pl = pose_loss(sims[-1], q if it == 0 else q, r, R_gt, t_gt)
            if torch.isfinite(pl):
                total = total + pose_loss_weight * pl
            metrics[f"pose_loss_{it}"] = float(pl.detach())
        with torch.no_grad():
            S = sims[-1]
            pred = S[:, 1:, :].argmax(-1)
            metrics[f"acc_{it}"] = float((pred == lab1).float().mean())
            # a correct correspondence: background called background, or a reference point within the
            # threshold of the true position (not necessarily the nearest one, which the exact label asks)
            g = (q - t_gt.unsqueeze(1)) @ R_gt
            picked = torch.gather(r, 1, (pred - 1).clamp(min=0).unsqueeze(-1).expand(-1, -1, 3))
            near = (pred > 0) & ((picked - g).norm(dim=-1) <= cfg.loss_dis_thres)
            metrics[f"hit_{it}"] = float(torch.where(lab1 > 0, near, pred == 0).float().mean())
            if it == 0:
                R, t = solve_pose(S.double(), q.double(), r.double())
                cos = ((R.transpose(1, 2) @ R_gt.double()).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
                metrics["rot_err_deg_0"] = float(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).mean())
    metrics["fg_frac"] = float((lab1 > 0).float().mean())
    metrics["loss"] = float(total.detach())
    metrics["ce"] = ce_total
    return total, metrics
