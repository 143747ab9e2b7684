"""Synthetic BOP writer: output read back by the BOP reader; same seed -> same dataset; CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from sinref_app.geometry.camera import project_points
from sinref_app.geometry.transforms import apply_T
from sinref_app.io.bop import BopDataset
from sinref_app.sim.generate import SynthConfig, generate
from sinref_app.sim.objects import resolve_objects

OBJECTS = ("ycb:009_gelatin_box", "lm:ape", "lm:eggbox")


def _cfg(out: Path, seed: int = 3) -> SynthConfig:
    return SynthConfig(out=out, objects=tuple(resolve_objects(list(OBJECTS))), scenes=2, frames=2, seed=seed,
                       split="train", image_scale=0.5, workers=1, nonplanar_fraction=0.5)


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.suffix in (".png", ".json") and p.name != "synth_info.json":
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "a"
    res = generate(_cfg(root), progress=False)
    return root, res


def test_written_dataset_reads_back_with_the_bop_reader(dataset):
    root, res = dataset
    ds = BopDataset(root)
    assert ds.obj_ids() == [1, 10, 28]  # LM ids kept, YCB 009_gelatin_box = 21 + 7
    infos = ds.models_info
    assert infos[10].symmetries_discrete and not infos[28].symmetries_discrete  # LM eggbox symmetric, YCB not
    assert abs(infos[1].diameter - 0.10210) < 0.002  # BOP LM ape diameter 102.099 mm
    objects = json.loads((root / "objects.json").read_text())
    assert objects["28"]["name"] == "009_gelatin_box"
    m = ds.load_model(28)
    assert m.colors is not None and m.colors.std() > 0.05  # colours sampled from the texture
    assert np.ptp(m.vertices, axis=0).max() < 0.2  # metres after reading mm
    n_inst = 0
    for sid in ds.scene_ids("train"):
        sc = ds.scene(sid, "train")
        for im_id in sc.image_ids():
            cam = sc.camera(im_id)
            assert (cam.intrinsics.width, cam.intrinsics.height) == (320, 240)
            depth = sc.load_depth_m(im_id)
            assert (depth > 0).mean() > 0.5
            for gi, (gt, info) in enumerate(zip(sc.gt(im_id), sc.gt_info(im_id))):
                n_inst += 1
                mask = sc.load_mask_visib(im_id, gi)
                assert 0.0 < info["visib_fract"] <= 1.0
                assert info["px_count_visib"] == int(mask.sum())
                model = ds.load_model(gt.obj_id)
                P = apply_T(gt.T_obj2cam, model.vertices[::5])
                uv = np.round(project_points(P, cam.intrinsics)).astype(int)
                ok = (uv[:, 0] >= 0) & (uv[:, 0] < 320) & (uv[:, 1] >= 0) & (uv[:, 1] < 240)
                on = mask[uv[ok, 1], uv[ok, 0]]
                # visible model points agree with the (noisy) measured depth
                dz = depth[uv[ok, 1], uv[ok, 0]] - P[ok, 2]
                good = on & (depth[uv[ok, 1], uv[ok, 0]] > 0) & (np.abs(dz) < 0.01)
                assert good.sum() > 10
                assert np.median(np.abs(dz[good])) < 0.004
    assert n_inst == len(res.instances) > 0
    refs = json.loads((root / "refs.json").read_text())
    assert set(refs) == {str(d["obj_id"]) for d in res.instances}  # one reference per annotated object
    for oid, r in refs.items():
        sc = ds.scene(r["scene_id"], "train")
        assert int(oid) in [g.obj_id for g in sc.gt(r["im_id"])]
    sim = json.loads((ds.scene(ds.scene_ids("train")[0], "train").folder / "scene_sim.json").read_text())
    assert all("planar" in o and "placement" in o for o in sim["objects"].values())


def test_same_seed_gives_the_same_dataset(dataset, tmp_path):
    root, _ = dataset
    again = tmp_path / "b"
    generate(_cfg(again), progress=False)
    assert _digest(again) == _digest(root)
    other = tmp_path / "c"
    generate(SynthConfig(**{**_cfg(other, seed=4).__dict__, "scenes": 1}), progress=False)
    a = (root / "train/000000/rgb/000000.png").read_bytes()
    assert a != (other / "train/000000/rgb/000000.png").read_bytes()


def test_cli_synth_writes_a_dataset(tmp_path, capsys):
    from sinref_app.cli.main import main

    out = tmp_path / "cli"
    rc = main(["synth", "--objects", "lm:ape", "--out", str(out), "--scenes", "1", "--frames", "1", "--seed", "1",
               "--image-scale", "0.5", "--workers", "1", "--no-board"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "frames/s" in text
    assert (out / "refs.json").is_file() and (out / "models" / "obj_000001.ply").is_file()


def test_cli_rejects_unknown_object_with_one_line(tmp_path, capsys):
    from sinref_app.cli.main import main

    rc = main(["synth", "--objects", "lm:nosuchthing", "--out", str(tmp_path / "x"), "--scenes", "1"])
    assert rc == 2
    assert "no lm object matches" in capsys.readouterr().err


def test_dataset_statistics_count_queries_without_reference_frames(dataset):
    from sinref_app.sim.benchmark import dataset_statistics, format_statistics

    root, res = dataset
    st = dataset_statistics(root, "train")
    refs = {tuple(v.values()) for v in json.loads((root / "refs.json").read_text()).values()}
    expected = [d for d in res.instances if d["visib_fract"] >= 0.1 and (d["scene_id"], d["im_id"]) not in refs]
    assert st["queries"] == len(expected) > 0
    assert st["planar"] + st["non_planar"] == st["queries"]
    assert st["planar"] == sum(d["planar"] for d in expected)
    assert sum(st["visib_fract_hist"].values()) == st["queries"]
    assert st["frames"] == res.frames and st["objects"] == 3
    assert "queries" in format_statistics(st)


def test_cli_refuses_to_overwrite_a_dataset_without_force(dataset, tmp_path, capsys):
    from sinref_app.cli.main import main

    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("operator data")
    args = ["synth", "--objects", "lm:ape", "--out", str(out), "--scenes", "1", "--frames", "1", "--image-scale", "0.5",
            "--workers", "1", "--no-board"]
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0
    baks = list(tmp_path.glob("busy.*.bak"))
    assert len(baks) == 1 and (baks[0] / "keep.txt").read_text() == "operator data"
    assert (out / "refs.json").is_file()
