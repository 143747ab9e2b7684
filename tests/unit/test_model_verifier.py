"""The verifier network: a training step lowers the loss; checkpoints load safely or not at all."""

import json
import pickle
import zipfile

import numpy as np
import pytest
import torch

from sinref_app.errors import ModelError
from sinref_app.model.verifier import (
    VerifierCheckpointError,
    VerifierConfig,
    VerifierNet,
    load_verifier,
    predict,
    rank_candidates,
    save_verifier,
    verifier_loss,
)
from sinref_app.model.verifier_data import dequantise, quantise
from sinref_app.model.verifier_features import CHANNELS, CROP_PX, N_SCALARS


def _batch(n=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    imgs = torch.rand(n, CHANNELS, CROP_PX, CROP_PX, generator=g)
    scal = torch.rand(n, N_SCALARS, generator=g)
    err = torch.rand(n, generator=g) * 0.3
    query = torch.arange(n) // 8
    return imgs, scal, err, query


def test_one_training_step_lowers_the_loss_on_a_tiny_batch():
    torch.manual_seed(0)
    net = VerifierNet(VerifierConfig(widths=(8, 8), hidden=16))
    imgs, scal, err, query = _batch()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net.train()
    before = verifier_loss(*net(imgs, scal), err, query)
    opt.zero_grad()
    before.backward()
    opt.step()
    with torch.no_grad():
        after = verifier_loss(*net(imgs, scal), err, query)
    assert float(after) < float(before.detach())


def test_listwise_term_prefers_the_right_candidate():
    err = torch.tensor([0.5, 0.05, 0.5])
    q = torch.zeros(3, dtype=torch.long)
    good = verifier_loss(torch.tensor([0.0, 3.0, 0.0]), torch.zeros(3), err, q)
    bad = verifier_loss(torch.tensor([3.0, 0.0, 0.0]), torch.zeros(3), err, q)
    assert float(good) < float(bad)


@pytest.mark.parametrize("normalise", [False, True])
def test_checkpoint_round_trip(tmp_path, normalise):
    torch.manual_seed(1)
    net = VerifierNet(VerifierConfig(widths=(8, 8), hidden=16, rank_weight=1.0, margin=0.5, training={"seed": 3},
                                     normalise_colour=normalise))
    net.eval()
    save_verifier(tmp_path / "v", net)
    back = load_verifier(tmp_path / "v")
    assert back.cfg == net.cfg
    imgs, scal, _, _ = _batch(4)
    a, _ = predict(net, imgs.numpy(), scal.numpy())
    b, _ = predict(back, imgs.numpy(), scal.numpy())
    np.testing.assert_array_equal(a, b)


class _Boom:
    def __reduce__(self):  # unpickling this would create a file
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(_Boom.target),))


def test_pickle_and_zip_weights_are_refused_without_running_code(tmp_path):
    folder = tmp_path / "v"
    save_verifier(folder, VerifierNet(VerifierConfig(widths=(8,), hidden=8)))
    _Boom.target = str(tmp_path / "pwned")
    (folder / "model.safetensors").write_bytes(pickle.dumps(_Boom()))
    with pytest.raises(VerifierCheckpointError, match="safetensors"):
        load_verifier(folder)
    assert not (tmp_path / "pwned").exists()
    torch.save({"x": torch.zeros(2)}, folder / "model.safetensors")  # torch's zip format
    assert zipfile.is_zipfile(folder / "model.safetensors")
    with pytest.raises(VerifierCheckpointError):
        load_verifier(folder)


@pytest.mark.parametrize("change, match", [
    ({"extra_code": "os.system('x')"}, "unknown keys"),
    ({"format": "sinref-6d-checkpoint"}, "not a pose-verifier"),
    ({"format_version": 99}, "version"),
    ({"widths": "16,32"}, "widths"),
    ({"rank_weight": "inf"}, "rank_weight"),
    ({"channels": 3}, "channels"),
    ({"normalise_colour": "yes"}, "normalise_colour"),
])
def test_config_that_does_not_validate_is_refused(tmp_path, change, match):
    folder = tmp_path / "v"
    save_verifier(folder, VerifierNet(VerifierConfig(widths=(8,), hidden=8)))
    raw = json.loads((folder / "config.json").read_text())
    raw.update(change)
    (folder / "config.json").write_text(json.dumps(raw))
    with pytest.raises(VerifierCheckpointError, match=match) as e:
        load_verifier(folder)
    assert isinstance(e.value, ModelError)


def test_missing_or_misshapen_tensors_are_refused(tmp_path):
    folder = tmp_path / "v"
    save_verifier(folder, VerifierNet(VerifierConfig(widths=(8,), hidden=8)))
    raw = json.loads((folder / "config.json").read_text())
    raw["hidden"] = 12
    (folder / "config.json").write_text(json.dumps(raw))
    with pytest.raises(VerifierCheckpointError, match="does not fit"):
        load_verifier(folder)
    with pytest.raises(VerifierCheckpointError, match="not found"):
        load_verifier(tmp_path / "nowhere")


def test_rank_rule_keeps_the_hand_set_choice_within_the_margin():
    logits = np.array([1.0, 1.5, 0.0])
    ranks = np.array([0.9, 0.8, 0.1])
    assert rank_candidates(logits, ranks, 0.0, 0.0) == 1
    assert rank_candidates(logits, ranks, 0.0, 1.0) == 0  # 1.5 does not beat 1.0 by 1
    assert rank_candidates(np.array([0.0, 0.1, 2.0]), ranks, 4.0, 0.0) == 0  # the rank term: 2 + 4 log(1/9) < 0


def test_quantise_round_trip():
    x = np.random.default_rng(0).random((3, CHANNELS, 4, 4)).astype(np.float32)
    x[:, 8:] = x[:, 8:] * 2 - 1
    np.testing.assert_allclose(dequantise(quantise(x)), x, atol=1 / 250)
