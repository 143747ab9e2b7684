"""Fuzzing the folders the product reads: reference records (record.json and its images) and
checkpoint folders (config.json and model.safetensors)."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fuzzlib import FUZZ, PROFILE, dumps, file_contents, finite, mutated_bytes, mutated_tree, outcome, rigid

REPO = Path(__file__).resolve().parents[2]
W, H = 80, 60


@pytest.fixture(scope="module")
def reference_template(tmp_path_factory) -> Path:
    from sinref_app.geometry import CameraIntrinsics, make_T
    from sinref_app.io.reference import ReferenceRecord, save_reference

    rng = np.random.default_rng(0)
    mask = np.zeros((H, W), bool)
    mask[15:45, 20:60] = True
    depth = np.where(mask, 0.5 + 0.01 * rng.random((H, W)), 0.0)
    rec = ReferenceRecord("box", rng.integers(0, 255, (H, W, 3), dtype=np.uint8), depth, mask,
                          CameraIntrinsics(200.0, 200.0, 40.0, 30.0, W, H), make_T(np.eye(3), [0, 0, 0.5]),
                          np.array([0.1, 0.08, 0.05]))
    return save_reference(rec, tmp_path_factory.mktemp("ref") / "box")


def _images():
    """Replacement images: wrong sizes, dtypes and channel counts, and damaged PNG bytes."""
    return st.sampled_from([
        np.zeros((H, W), np.uint8), np.full((H, W), 100, np.uint8), np.zeros((H // 2, W), np.uint16),
        np.zeros((H, W, 3), np.uint16), np.full((H, W), 65535, np.uint16), np.zeros((1, 1), np.uint8),
        np.zeros((H, W, 4), np.uint8), np.full((H, W), 500, np.uint16), np.zeros((W, H, 3), np.uint8),
    ])


def _check_record(rec) -> None:
    rec.validate()
    rigid(rec.T_obj2cam, "T_obj2cam")
    finite(rec.box_size_m, "box size")
    finite(rec.box_center_m, "box centre")
    d = np.asarray(rec.depth_m, dtype=np.float64)
    assert np.all(np.isfinite(d)) and np.all(d >= 0), "depth with NaN or negative values"
    assert rec.rgb.shape[:2] == rec.mask.shape == d.shape


@FUZZ
@given(target=st.sampled_from(["record.json", "record.json", "rgb.png", "depth.png", "mask.png"]), data=st.data())
def test_reference_records(reference_template, target, data):
    from sinref_app.io.reference import load_reference

    case = Path(tempfile.mkdtemp(prefix="sinref_fuzz_")) / "box"
    shutil.copytree(reference_template, case)
    try:
        p = case / target
        if target == "record.json":
            p.write_bytes(data.draw(file_contents(json.loads(p.read_text()))))
        elif data.draw(st.booleans()):
            p.write_bytes(data.draw(mutated_bytes(p.read_bytes())))
        else:
            assert cv2.imwrite(str(p), data.draw(_images()))
        outcome("reference record", lambda: load_reference(case), _check_record)
    finally:
        shutil.rmtree(case.parent, ignore_errors=True)


@pytest.fixture(scope="module")
def checkpoint_template(tmp_path_factory) -> Path:
    src = REPO / "assets" / "weights" / "cpu-small"
    dst = tmp_path_factory.mktemp("ckpt") / "cpu-small"
    dst.mkdir()
    for name in ("config.json", "model.safetensors"):
        shutil.copy(src / name, dst / name)
    cfg = json.loads((dst / "config.json").read_text())
    cfg.pop("optimizer", None)  # the optimizer state is not read to build the model; keeps cases small
    (dst / "config.json").write_text(json.dumps(cfg))
    return dst


def _check_net(r) -> None:
    net, meta = r
    for name, t in net.state_dict().items():
        assert bool(t.isfinite().all()), f"non-finite weights in {name}"
    assert isinstance(meta, dict)


# building the network costs ~0.4 s a case: a third of the cases of the other readers in the fast profile
_ckpt = settings(FUZZ, max_examples=max(FUZZ.max_examples // 3, 5) if PROFILE.endswith("fast") else FUZZ.max_examples)


@_ckpt
@given(target=st.sampled_from(["model", "model", "top", "weights"]), data=st.data())
def test_checkpoint_folders(checkpoint_template, target, data):
    from sinref_app.model.checkpoint import load_checkpoint

    case = Path(tempfile.mkdtemp(prefix="sinref_fuzz_")) / "ckpt"
    shutil.copytree(checkpoint_template, case)
    try:
        cfg = json.loads((case / "config.json").read_text())
        if target == "model":  # the network's shape parameters
            cfg["model"] = data.draw(mutated_tree(cfg["model"]))
            (case / "config.json").write_bytes(dumps(cfg))
        elif target == "top":
            (case / "config.json").write_bytes(data.draw(file_contents({k: v for k, v in cfg.items() if k != "model"} | {"model": cfg["model"]})))
        else:
            w = case / "model.safetensors"
            blob = w.read_bytes()
            kind = data.draw(st.sampled_from(["truncate", "header", "flip"]))
            if kind == "truncate":
                w.write_bytes(blob[: data.draw(st.integers(0, len(blob) - 1))])
            elif kind == "header":
                w.write_bytes(data.draw(mutated_bytes(blob[:4096])) + blob[4096:])
            else:
                b = bytearray(blob)
                for _ in range(data.draw(st.integers(1, 16))):  # flips in the tensor data: NaN / inf weights
                    b[data.draw(st.integers(len(b) // 2, len(b) - 1))] = 0xFF
                w.write_bytes(bytes(b))
        outcome("checkpoint folder", lambda: load_checkpoint(case), _check_net)
    finally:
        shutil.rmtree(case.parent, ignore_errors=True)
