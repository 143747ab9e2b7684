"""Checkpoint round trip and the errors for corrupt or mismatched checkpoints (safetensors only)."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from sinref_app.errors import ModelError
from sinref_app.model.checkpoint import CheckpointError, load_checkpoint, load_optimizer, save_checkpoint
from sinref_app.model.config import get_config
from sinref_app.model.network import SinRefNet

TINY = get_config("tiny")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _outputs(net: SinRefNet) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(1, TINY.n_points, 3, generator=g)
    f = net.encode_image(torch.randn(1, 3, TINY.crop, TINY.crop, generator=g), torch.rand(1, TINY.n_points, 2, generator=g) * 2 - 1)
    geo, idx = net.encode_geometry(pts, torch.arange(TINY.n_sparse)[None])
    d = net.dense_features(pts, f)
    return net.match(1, d, idx, geo, d, idx, geo)[-1]


def test_round_trip_gives_identical_outputs_and_optimizer(tmp_path):
    torch.manual_seed(0)
    net = SinRefNet(TINY).eval()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    out = _outputs(net)
    out.sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "ck", net, {"step": 7}, opt)
    net2, meta = load_checkpoint(tmp_path / "ck")
    assert meta["train"]["step"] == 7 and meta["model"]["name"] == "tiny"
    assert meta["parameters"] == sum(p.numel() for p in net.parameters())
    with torch.no_grad():
        torch.testing.assert_close(_outputs(net2), _outputs(net), rtol=0, atol=0)
    # also loadable through the model.safetensors path itself
    net3, _ = load_checkpoint(tmp_path / "ck" / "model.safetensors")
    opt2 = torch.optim.Adam(net3.parameters(), lr=1e-3)
    load_optimizer(tmp_path / "ck", opt2)
    s1, s2 = opt.state_dict()["state"], opt2.state_dict()["state"]
    assert set(s1) == set(s2)
    torch.testing.assert_close(s2[0]["exp_avg"], s1[0]["exp_avg"])
    assert float(s2[0]["step"]) == float(s1[0]["step"]) == 1.0


def test_corrupt_tensor_file_is_a_clear_error(tmp_path):
    save_checkpoint(tmp_path / "ck", SinRefNet(TINY))
    (tmp_path / "ck" / "model.safetensors").write_bytes(b"\x80\x04 not a safetensors file, maybe a pickle")
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(tmp_path / "ck")


def test_truncated_tensor_file_is_a_clear_error(tmp_path):
    save_checkpoint(tmp_path / "ck", SinRefNet(TINY))
    p = tmp_path / "ck" / "model.safetensors"
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    with pytest.raises(ModelError, match="safetensors"):
        load_checkpoint(tmp_path / "ck")


def test_mismatched_shapes_name_the_tensor(tmp_path):
    save_checkpoint(tmp_path / "ck", SinRefNet(dataclasses.replace(TINY, dim=24, heads=2)))
    meta = json.loads((tmp_path / "ck" / "config.json").read_text())
    meta["model"]["dim"] = TINY.dim  # config says 16, tensors are 24 wide
    (tmp_path / "ck" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"shape mismatches \(e\.g\. .*: file \(.*24.*\) vs model"):
        load_checkpoint(tmp_path / "ck")


def test_missing_and_unexpected_tensors_are_listed(tmp_path):
    from safetensors.torch import save_file

    net = SinRefNet(TINY)
    save_checkpoint(tmp_path / "ck", net)
    sd = {k: v.contiguous() for k, v in net.state_dict().items() if not k.startswith("refine.")}
    sd["extra.weight"] = torch.zeros(2)
    save_file(sd, str(tmp_path / "ck" / "model.safetensors"))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "ck")
    assert "missing" in str(e.value) and "refine." in str(e.value) and "unexpected 1 tensors (e.g. extra.weight)" in str(e.value)


def test_bad_config_files(tmp_path):
    with pytest.raises(CheckpointError, match="checkpoint folder not found"):
        load_checkpoint(tmp_path / "nothing")
    save_checkpoint(tmp_path / "ck", SinRefNet(TINY))
    cfg = tmp_path / "ck" / "config.json"
    meta = json.loads(cfg.read_text())
    cfg.write_text("{ not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(tmp_path / "ck")
    cfg.write_text(json.dumps(dict(meta, format_version=99)))
    with pytest.raises(CheckpointError, match="format version 99"):
        load_checkpoint(tmp_path / "ck")
    meta["model"]["n_wings"] = 3
    cfg.write_text(json.dumps(meta))
    with pytest.raises(ModelError, match="unknown fields: n_wings"):
        load_checkpoint(tmp_path / "ck")
    (tmp_path / "ck" / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="has no model.safetensors"):
        load_checkpoint(tmp_path / "ck")


def test_expected_configuration_is_checked(tmp_path):
    save_checkpoint(tmp_path / "ck", SinRefNet(TINY))
    with pytest.raises(CheckpointError, match="holds configuration 'tiny', expected 'cpu-small'"):
        load_checkpoint(tmp_path / "ck", expect_config="cpu-small")
