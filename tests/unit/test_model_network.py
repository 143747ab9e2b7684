"""Network shapes, loss labels, and training on a tiny real set (the LM-O frame)."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from sinref_app.model.config import CONFIGS, ModelConfig, get_config
from sinref_app.model.data import BopPairSampler, collate, make_pair
from sinref_app.model.loss import correspondence_labels, correspondence_loss, noisy_pose, training_forward
from sinref_app.model.network import SinRefNet
from sinref_app.errors import ModelError

TINY = get_config("tiny")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny_bop(tmp_path_factory, shared_data) -> Path:
    """A BOP root whose test split is the real LM-O frame (linked, not copied)."""
    root = tmp_path_factory.mktemp("bop")
    (root / "test").mkdir()
    (root / "test" / "000002").symlink_to(shared_data / "real" / "lmo_scene2_im3", target_is_directory=True)
    return root


@pytest.fixture(scope="module")
def sampler(tiny_bop) -> BopPairSampler:
    return BopPairSampler(tiny_bop, progress=False)


def _batch(sampler, cfg: ModelConfig, n: int = 2, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(n):
        qi, ri = sampler.sample_indices(rng)
        samples.append(make_pair(sampler.views[qi], sampler.views[ri], cfg.n_points, cfg.crop, cfg.n_sparse, rng))
    return collate(samples)


def test_configs_are_consistent():
    assert set(CONFIGS) >= {"paper", "cpu-small", "tiny"}
    paper = get_config("paper")
    assert (paper.n_points, paper.dim, paper.crop, paper.point_depth, paper.rgb_depths) == (2048, 256, 224, 12, (2, 2, 15, 2))
    assert all(c.point_knn > 1 for c in CONFIGS.values())  # never the published group size 1
    assert ModelConfig.from_dict(get_config("cpu-small").to_dict()) == get_config("cpu-small")
    with pytest.raises(ModelError, match="unknown model configuration"):
        get_config("huge")
    with pytest.raises(ModelError, match="unknown fields: wings"):
        ModelConfig.from_dict({"wings": 2})


def test_sampler_reads_the_real_frame(sampler):
    assert len(sampler) >= 6  # 8 instances; ape (visib 0.2) is filtered
    assert sampler.split == "test"
    qi, ri = sampler.sample_indices(np.random.default_rng(0))
    assert sampler.views[qi].obj_id == sampler.views[ri].obj_id


def test_pair_geometry_is_consistent(sampler):
    """Without augmentation the GT pose maps the query onto its own reference (same instance)."""
    v = sampler.views[2]
    rng = np.random.default_rng(0)
    s = make_pair(v, v, 256, 32, 16, rng, augment=False)
    R, t = s["R_gt"].astype(np.float64), s["t_gt"].astype(np.float64)
    q_obj = (s["q_pts"] - t) @ R
    from scipy.spatial import cKDTree

    d, _ = cKDTree(s["r_pts"]).query(q_obj)
    assert np.median(d) < 0.05  # radius units: same surface
    assert np.abs(s["r_pts"]).max() <= 1.0 + 1e-5
    assert s["q_img"].shape == (3, 32, 32) and np.all(np.abs(s["q_uv"]) <= 1.0)


def test_output_shapes(sampler):
    torch.manual_seed(0)
    net = SinRefNet(TINY)
    b = _batch(sampler, TINY)
    B, N, M, C = 2, TINY.n_points, TINY.n_sparse, TINY.dim
    f_img = net.encode_image(b["q_img"], b["q_uv"])
    assert f_img.shape == (B, N, C)
    geo, idx = net.encode_geometry(b["q_pts"], b["q_sidx"])
    assert geo.shape == (B, M + 1, M + 1, C) and idx.shape == (B, M + 1)
    assert float(geo[:, 0].abs().max()) == 0.0  # the background token has no geometry
    d = net.dense_features(b["q_pts"] - b["q_pts"].mean(1, keepdim=True), f_img)
    assert d.shape == (B, N + 1, C)
    sims = net.match(0, d, idx, geo, d, idx, geo, all_blocks=True)
    assert len(sims) == TINY.blocks_per_stage and sims[0].shape == (B, N + 1, N + 1)
    assert float(sims[0].abs().max()) <= 1.0 / TINY.temperature + 1e-4  # cosine / tau


def test_labels_and_loss():
    q = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [5.0, 5, 5]]])
    r = torch.tensor([[[0.0, 0, 0.05], [1.0, 0.1, 0], [-3.0, 0, 0]]])
    lab1, lab2 = correspondence_labels(q, r, torch.eye(3)[None], torch.zeros(1, 3), 0.15)
    assert lab1.tolist() == [[1, 2, 0]] and lab2.tolist() == [[1, 2, 0]]
    S = torch.zeros(1, 4, 4)
    S[0, 1, 1] = S[0, 2, 2] = S[0, 3, 0] = S[0, 0, 3] = 50.0
    assert float(correspondence_loss(S, lab1, lab2)) < 1e-6
    assert float(correspondence_loss(torch.zeros(1, 4, 4), lab1, lab2)) == pytest.approx(np.log(4), rel=1e-5)


def test_noisy_pose_is_bounded():
    R = torch.eye(3).repeat(64, 1, 1)
    t = torch.zeros(64, 3)
    Rn, tn = noisy_pose(R, t, (15.0,), 0.2, torch.Generator().manual_seed(0))
    ang = torch.rad2deg(torch.arccos(((Rn.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)))
    assert float(ang.max()) < 80 and float(ang.mean()) > 5
    assert float(tn.abs().max()) <= 0.8 + 1e-6


def test_training_steps_lower_the_loss_on_a_tiny_set(sampler):
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, train_iterations=2)
    net = SinRefNet(cfg)
    b = _batch(sampler, cfg, n=2, seed=1)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(12):
        loss, m = training_forward(net, b, gen=torch.Generator().manual_seed(0))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert np.isfinite(losses).all()
    assert losses[-1] < 0.85 * losses[0], losses


def test_train_command_writes_log_plot_checkpoint_and_resumes(tiny_bop, tmp_path, sampler):
    from sinref_app.model.checkpoint import read_meta
    from sinref_app.model.train import train

    out = tmp_path / "run"
    s1 = train(tiny_bop, "tiny", out, max_steps=2, progress=False, sampler=sampler, threads=None)
    assert s1["step"] == 2
    for f in ("checkpoint/model.safetensors", "checkpoint/config.json", "checkpoint/optimizer.safetensors",
              "loss_log.csv", "loss_curve.png", "train_summary.json"):
        assert (out / f).is_file(), f
    with open(out / "loss_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and float(rows[0]["loss"]) > 0
    s2 = train(tiny_bop, "tiny", out, resume=out / "checkpoint", max_steps=3, progress=False, sampler=sampler, threads=None)
    assert s2["step"] == 3 and read_meta(out / "checkpoint")["train"]["step"] == 3
    with pytest.raises(ModelError, match="configuration 'tiny', not 'cpu-small'"):
        train(tiny_bop, "cpu-small", tmp_path / "x", resume=out / "checkpoint", max_steps=1, progress=False, sampler=sampler)


def test_ddp_path_with_gloo_world_size_one(tiny_bop, tmp_path, sampler, monkeypatch):
    """The torchrun code path (init_process_group + DDP wrapper + gradient hooks) on CPU/gloo."""
    import socket

    import torch.distributed as dist

    from sinref_app.model.train import train

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for k, v in {"SINREF_DDP": "1", "SINREF_TRAIN_CPU": "1", "WORLD_SIZE": "1", "RANK": "0", "LOCAL_RANK": "0",
                 "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}.items():
        monkeypatch.setenv(k, v)
    s = train(tiny_bop, "tiny", tmp_path / "ddp", max_steps=1, progress=False, sampler=sampler, threads=None)
    assert s["world_size"] == 1 and s["step"] == 1
    assert (tmp_path / "ddp" / "checkpoint" / "model.safetensors").is_file()
    assert not dist.is_initialized()  # the group this run created is torn down
