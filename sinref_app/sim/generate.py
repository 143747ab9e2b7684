"""Synthetic BOP dataset generation: scene jobs, worker processes, presets, refs.json.

Determinism: every scene draws from its own generator ``(seed, scene_id)``; physics settling runs in
a fresh client per scene; so a seed gives the same dataset for any number of workers.

Presets
-------
``bench`` (the standard pose benchmark set, split ``test``): the 10 YCB + 8 LineMOD objects.
Scenes 0..K-1 are *reference scenes*: object k alone, resting in its natural pose, one frame from
a typical oblique robot viewpoint (:func:`~sinref_app.sim.randomiser.reference_viewpoint`); that
frame is the object's entry in ``refs.json``. The query scenes follow: in each of ``rounds`` rounds
the objects are shuffled into groups of three targets plus two pybullet_data distractors;
scenes alternate planar and non-planar placements; ``frames`` arbitrary viewpoints each.
Without a preset, scenes hold 2-3 random targets plus 1-3 distractors and every object's
reference is a random well-visible instance (the training protocol).
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sinref_app.errors import OutputNotWritableError, SimulationError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import apply_T, invert_T, make_T, rotvec_to_R
from sinref_app.io.atomic import atomic_write_json
from sinref_app.sim.depth_noise import DepthNoiseModel
from sinref_app.sim.objects import ObjectSpec, load_asset, pybullet_specs
from sinref_app.sim.randomiser import (
    LayoutConfig,
    reference_viewpoint,
    rest_height,
    sample_layout,
    sample_light,
    sample_viewpoint,
    scene_rng,
    table_texture,
)
from sinref_app.sim.render import L515_COLOR_640x480, projected_bbox, render, render_silhouette
from sinref_app.sim.scene import SCENE_CENTRE, Placement, RenderWorld, settle
from sinref_app.sim.writer import SceneRecorder, write_models, write_refs

MIN_VISIBLE_PX = 30  # instances with fewer visible pixels are not annotated in a frame
_KERNEL3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class SynthConfig:
    out: Path
    objects: tuple[ObjectSpec, ...]
    scenes: int = 10
    seed: int = 0
    split: str = "train"
    preset: str | None = None  # None | "bench"
    frames: int = 8  # frames per (query/train) scene
    image_scale: float = 1.0  # 0.5 renders 320x240 (tests)
    workers: int = 1
    board: bool = True
    clutter: float = 0.5
    nonplanar_fraction: float = 0.3
    rounds: int = 5  # bench: each object is a target in `rounds` query scenes
    distractors: tuple[ObjectSpec, ...] = ()

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return L515_COLOR_640x480 if self.image_scale == 1.0 else L515_COLOR_640x480.scaled(self.image_scale)


@dataclass(frozen=True)
class SceneJob:
    scene_id: int
    kind: str  # "reference" | "query" | "train"
    target_ids: tuple[int, ...]
    distractor_ids: tuple[int, ...]
    n_frames: int
    nonplanar_fraction: float
    nonplanar_ids: tuple[int, ...] | None = None  # targets placed non-planar (None: drawn)


@dataclass
class GenerationResult:
    root: Path
    frames: int
    scenes: int
    seconds: float
    instances: list[dict] = field(default_factory=list)
    refs: dict[int, tuple[int, int]] = field(default_factory=dict)
    load_seconds: float = 0.0
    scene_seconds: float = 0.0  # time spent inside scene jobs, summed over workers
    workers: int = 1
    cpu_seconds: float = 0.0  # CPU time of the scene jobs, summed over workers

    @property
    def frames_per_s(self) -> float:
        """Wall-clock speed including worker start-up and asset loading."""
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    @property
    def steady_frames_per_s(self) -> float:
        """Speed once the workers are warm: frames per (summed scene seconds / workers)."""
        return self.frames * self.workers / self.scene_seconds if self.scene_seconds > 0 else float("nan")

    def cpu_frames_per_s(self, cores: int = 2) -> float:
        """Speed on ``cores`` dedicated cores, from the jobs' CPU time (meaningful on a shared machine)."""
        return self.frames * cores / self.cpu_seconds if self.cpu_seconds > 0 else float("nan")


def bench_config(out: Path, seed: int = 2026, **kw) -> SynthConfig:
    """The standard benchmark set (fixed seed 2026): 10 YCB + 8 LM, >= 20 queries each."""
    from sinref_app.sim.objects import resolve_objects

    return SynthConfig(out=Path(out), objects=tuple(resolve_objects(["ycb", "lm"])), seed=seed, split="test",
                       preset="bench", **kw)


def plan_jobs(cfg: SynthConfig) -> list[SceneJob]:
    """The deterministic list of scenes to generate."""
    rng = np.random.default_rng([cfg.seed, 7777])
    ids = [s.obj_id for s in cfg.objects]
    dis_pool = [s.obj_id for s in (cfg.distractors or tuple(pybullet_specs())) if s.obj_id not in ids]
    jobs: list[SceneJob] = []

    def dis(n):
        if not dis_pool:
            return ()
        return tuple(int(x) for x in rng.choice(dis_pool, size=min(n, len(dis_pool)), replace=False))

    if cfg.preset == "bench":
        for k, oid in enumerate(ids):
            jobs.append(SceneJob(k, "reference", (oid,), (), 1, 0.0))
        sid = len(ids)
        seen = {oid: k for k, oid in enumerate(ids)}  # alternate planar / non-planar per object
        for r in range(cfg.rounds):
            perm = [ids[i] for i in rng.permutation(len(ids))]
            groups = [tuple(perm[i:i + 3]) for i in range(0, len(perm), 3)]
            for grp in groups:
                nonplanar_ids = tuple(o for o in grp if (seen[o] + r) % 2 == 1)
                jobs.append(SceneJob(sid, "query", grp, dis(3), cfg.frames, 0.5, nonplanar_ids))
                sid += 1
        return jobs
    for s in range(cfg.scenes):
        n = min(len(ids), int(rng.integers(2, 4)))
        tg = tuple(int(x) for x in rng.choice(ids, size=n, replace=False))
        jobs.append(SceneJob(s, cfg.split if cfg.split in ("train",) else "query", tg, dis(int(rng.integers(1, 4))),
                             cfg.frames, cfg.nonplanar_fraction))
    return jobs


# --------------------------------------------------------------------------------------------
# Worker side


class _Worker:
    """Per-process state: one render world and the loaded assets."""

    def __init__(self, cfg: SynthConfig) -> None:
        self.cfg = cfg
        self.specs = {s.obj_id: s for s in list(cfg.objects) + list(cfg.distractors or pybullet_specs())}
        self.world = RenderWorld(board=cfg.board)
        self.noise = DepthNoiseModel()

    def asset(self, obj_id: int):
        return load_asset(self.specs[obj_id])

    def run(self, job: SceneJob) -> dict:
        t0, c0 = time.perf_counter(), time.process_time()
        out = self._run(job)
        out["seconds"] = time.perf_counter() - t0
        out["cpu_seconds"] = time.process_time() - c0
        return out

    def _run(self, job: SceneJob) -> dict:
        cfg = self.cfg
        rng = scene_rng(cfg.seed, job.scene_id)
        nrng = scene_rng(cfg.seed, job.scene_id, 1)
        intr = cfg.intrinsics
        targets = [self.asset(i) for i in job.target_ids]
        distractors = [self.asset(i) for i in job.distractor_ids]
        if job.kind == "reference":
            a = targets[0]
            R = rotvec_to_R([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
            placements = [Placement(a, "planar", make_T(R, SCENE_CENTRE + [0, 0, rest_height(a, R) + 0.003]))]
            props = []
            settled = settle(placements, props)
        else:
            # Physics decides the final placement: an object meant to lean or stack may slide off
            # its support. Non-planar scenes are re-drawn (deterministically) until most of their
            # targets really rest non-planar.
            for _attempt in range(4):
                if cfg.preset == "bench":  # mixed occlusion levels: tight to loose layouts
                    lc = LayoutConfig(radius_m=float(rng.uniform(0.08, 0.16)), clutter=float(rng.uniform(0.5, 1.0)),
                                      nonplanar_fraction=job.nonplanar_fraction)
                else:
                    lc = LayoutConfig(radius_m=0.16 + 0.02 * len(targets) - 0.08 * cfg.clutter, clutter=cfg.clutter,
                                      nonplanar_fraction=job.nonplanar_fraction)
                placements, props = sample_layout(
                    rng, targets, distractors, lc,
                    nonplanar_ids=set(job.nonplanar_ids) if job.nonplanar_ids is not None else None)
                settled = settle(placements, props)
                tg = [so for so in settled.objects if so.placement.role == "target"]
                wanted = [so for so in tg if so.placement.kind not in ("planar", "inverted")]
                if not wanted or sum(not so.planar and so.on_table for so in wanted) >= 0.6 * len(wanted):
                    break
        w = self.world
        w.clear_objects()
        tex_key = f"{job.scene_id}"
        w.set_table_texture(tex_key, table_texture(rng))
        w.set_board_visible(bool(cfg.board and job.kind != "reference" and rng.random() < 0.5))
        bodies = []
        for so in settled.objects:
            bodies.append(w.add_object(so.placement.asset, so.T_obj2world) if so.on_table else None)
        w.add_props(props)
        rec = SceneRecorder(cfg.out, cfg.split, job.scene_id)
        annotated = [(so, b) for so, b in zip(settled.objects, bodies) if b is not None and so.placement.role == "target"]
        centre = np.mean([so.T_obj2world[:3, 3] for so, _ in annotated], axis=0) if annotated else SCENE_CENTRE
        for im_id in range(job.n_frames):
            if job.kind == "reference":
                T_c2w = reference_viewpoint(rng, annotated[0][0].T_obj2world[:3, 3] if annotated else centre)
            else:
                T_c2w = sample_viewpoint(rng, centre)
            light = sample_light(rng)
            res = render(w.client, intr, T_c2w, light=light)
            T_w2c = invert_T(T_c2w)
            objs = []
            for so, b in annotated:
                m_vis = res.seg == b
                if int(m_vis.sum()) < MIN_VISIBLE_PX:
                    continue
                T_o2c = T_w2c @ so.T_obj2world
                objs.append((so.placement.asset.obj_id, T_o2c, m_vis, None, b))
            # Unoccluded silhouettes (BOP "mask" -> px_count_all, visib_fract). An occluded object's
            # visible region borders its occluder, so only objects whose visible mask touches another
            # scene body are re-rendered alone (in their own window); the others are complete already.
            scene_ids = np.asarray(w.scene_bodies)
            near_other = []
            for oid, T_o2c, m_vis, _, b in objs:
                grown = cv2.dilate(m_vis.astype(np.uint8), _KERNEL3) > 0
                near_other.append(bool(np.isin(res.seg[grown & ~m_vis], scene_ids[scene_ids != b]).any()))
            if any(near_other):
                for bb in w.scene_bodies:
                    w.park(bb)
            for k, (oid, T_o2c, m_vis, _, b) in enumerate(objs):
                if not near_other[k]:
                    objs[k] = (oid, T_o2c, m_vis, m_vis, b)
                    continue
                so = next(s for s, bb in annotated if bb == b)
                w.set_pose(b, so.T_obj2world)
                bbox = projected_bbox(apply_T(T_o2c, so.placement.asset.hull_vertices), intr)
                m_all = render_silhouette(w.client, intr, T_c2w, b, bbox) | m_vis
                w.park(b)
                objs[k] = (oid, T_o2c, m_vis, m_all, b)
            if any(near_other):
                self._restore(settled, bodies, props)
            depth = self.noise.apply(res.depth_m, res.rgb, intr, nrng)
            rec.add_frame(im_id, res.rgb, depth, intr, T_w2c, [o[:4] for o in objs])
        sim_info = {
            "kind": job.kind, "seed": cfg.seed, "settle_steps": settled.steps,
            "objects": {
                str(so.placement.asset.obj_id): {
                    "name": so.placement.asset.name, "role": so.placement.role, "placement": so.placement.kind,
                    "planar": so.planar, "supports": list(so.supports), "on_table": so.on_table,
                } for so in settled.objects
            },
            "props": len(props),
        }
        inst = rec.finish(sim_info)
        for d in inst:
            o = sim_info["objects"][str(d["obj_id"])]
            d.update(planar=o["planar"], placement=o["placement"], kind=job.kind)
        w.clear_objects()
        return {"scene_id": job.scene_id, "frames": job.n_frames, "instances": inst}

    def _restore(self, settled, bodies, props) -> None:
        w = self.world
        for so, b in zip(settled.objects, bodies):
            if b is not None:
                w.set_pose(b, so.T_obj2world)
        from sinref_app.sim.scene import pose_from_T
        import pybullet as p

        for b, pr in zip(w._props, props):
            pos, q = pose_from_T(pr.T_prop2world)
            p.resetBasePositionAndOrientation(b, pos, q, physicsClientId=w.client)


_WORKER: _Worker | None = None


def die_with_parent(parent_pid: int) -> None:
    """Make this (worker) process die when ``parent_pid``, the process that started it, dies: a killed
    ``synth`` must not leave workers rendering on. Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; pool
    workers are daemonic as well, so a parent that exits normally terminates them everywhere."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)


def _init_worker(cfg: SynthConfig, parent_pid: int | None = None) -> None:
    global _WORKER
    if parent_pid is not None:
        die_with_parent(parent_pid)
    _WORKER = _Worker(cfg)


def _run_job(job: SceneJob) -> dict:
    assert _WORKER is not None
    return _WORKER.run(job)


# --------------------------------------------------------------------------------------------
# Driver


@contextlib.contextmanager
def _scratch_env():
    """One scratch folder for the meshes of all workers, removed when generation ends (pool
    workers are terminated, so their own exit handlers cannot be relied on)."""
    if os.environ.get("SINREF_SIM_CACHE"):
        yield
        return
    d = tempfile.mkdtemp(prefix="sinref_synth_")
    os.environ["SINREF_SIM_CACHE"] = d
    try:
        yield
    finally:
        os.environ.pop("SINREF_SIM_CACHE", None)
        shutil.rmtree(d, ignore_errors=True)


def choose_refs(cfg: SynthConfig, instances: list[dict]) -> dict[int, tuple[int, int]]:
    """Reference frame per object: the reference scene (bench) or a random well-visible instance."""
    refs: dict[int, tuple[int, int]] = {}
    rng = np.random.default_rng([cfg.seed, 4242])
    by_obj: dict[int, list[dict]] = {}
    for d in sorted(instances, key=lambda d: (d["scene_id"], d["im_id"], d["gt_index"])):
        by_obj.setdefault(d["obj_id"], []).append(d)
    for oid, lst in sorted(by_obj.items()):
        ref_scenes = [d for d in lst if d.get("kind") == "reference"]
        if ref_scenes:
            d = ref_scenes[0]
        else:
            good = [d for d in lst if d["visib_fract"] >= 0.8] or sorted(lst, key=lambda d: -d["visib_fract"])[:1]
            d = good[int(rng.integers(len(good)))]
        refs[oid] = (d["scene_id"], d["im_id"])
    return refs


def generate(cfg: SynthConfig, *, progress: bool = True) -> GenerationResult:
    """Generate the dataset described by ``cfg`` under ``cfg.out``; returns counts and timing."""
    from tqdm import tqdm

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(cfg)
    if not jobs:
        raise SimulationError("nothing to generate (0 scenes)")
    t0 = time.perf_counter()
    write_models(out, [load_asset(s) for s in cfg.objects])
    t_models = time.perf_counter() - t0
    n_frames = sum(j.n_frames for j in jobs)
    results: list[dict] = []
    bar = tqdm(total=n_frames, unit="frame", desc="synth", disable=not progress)
    t1 = time.perf_counter()
    workers = max(1, min(int(cfg.workers), len(jobs)))
    with _scratch_env():
        if workers == 1:
            _init_worker(cfg)
            try:
                for j in jobs:
                    results.append(_run_job(j))
                    bar.update(j.n_frames)
            finally:
                if _WORKER is not None:
                    _WORKER.world.close()
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker, initargs=(cfg, os.getpid())) as pool:
                for r in pool.imap_unordered(_run_job, jobs):
                    results.append(r)
                    bar.update(r["frames"])
    bar.close()
    seconds = time.perf_counter() - t1
    instances = [d for r in sorted(results, key=lambda r: r["scene_id"]) for d in r["instances"]]
    refs = choose_refs(cfg, instances)
    write_refs(out, refs)
    info = {
        "generator": "sinref_app.sim", "preset": cfg.preset, "split": cfg.split, "seed": cfg.seed,
        "scenes": len(jobs), "frames": n_frames, "image_scale": cfg.image_scale,
        "intrinsics": cfg.intrinsics.to_dict(), "reference_scenes": [j.scene_id for j in jobs if j.kind == "reference"],
        "objects": [s.obj_id for s in cfg.objects],
    }
    atomic_write_json(out / "synth_info.json", info)
    return GenerationResult(out, n_frames, len(jobs), seconds, instances, refs, t_models,
                            sum(r.get("seconds", 0.0) for r in results), workers,
                            sum(r.get("cpu_seconds", 0.0) for r in results))


def _has_content(out: Path) -> bool:
    return out.exists() and not (out.is_dir() and not any(out.iterdir()))


def check_out_dir(out: Path, *, force: bool) -> None:
    """Refuse to replace a non-empty ``out`` unless ``force`` (before any work is done)."""
    if _has_content(Path(out)) and not force:
        raise SimulationError(f"{out} exists and is not empty; pass --force to replace it"
                              " (the old folder is kept as a .bak)")


PARTIAL_TAG = ".partial-"


def partial_dir(out: Path, pid: int | None = None) -> Path:
    """The hidden sibling ``.NAME.partial-PID`` a dataset is built in before it replaces ``out``."""
    out = Path(out)
    return out.with_name(f".{out.name}{PARTIAL_TAG}{os.getpid() if pid is None else pid}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_partials(out: Path) -> None:
    """Remove the build folders of earlier runs that were killed (their process is gone)."""
    prefix = f".{out.name}{PARTIAL_TAG}"
    for p in out.parent.glob(f"{glob.escape(prefix)}*"):
        pid = p.name[len(prefix):]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def swap_in(built: Path, out: Path) -> Path | None:
    """Move the finished dataset ``built`` to ``out``; a non-empty ``out`` is renamed to
    ``NAME.<timestamp>.bak`` first (an empty one removed). Returns the backup path."""
    from sinref_app.io.atomic import _fsync_dir, backup_name

    out = Path(out)
    bak = None
    if _has_content(out):
        bak = backup_name(out)
        out.rename(bak)
    elif out.is_dir():
        out.rmdir()
    try:
        os.rename(built, out)
    except OSError:
        if bak is not None:
            bak.rename(out)  # put the previous dataset back
        raise
    _fsync_dir(out.parent)
    return bak


def generate_replacing(cfg: SynthConfig, *, force: bool, progress: bool = True,
                       build=None) -> tuple[GenerationResult, Path | None]:
    """Generate ``cfg`` into a hidden sibling of ``cfg.out`` (:func:`partial_dir`) and swap it in
    when complete (:func:`swap_in`): a run that fails, is cancelled or killed leaves the previous
    ``out`` as it was and never a half-written one (a killed run's build folder is removed by the
    next run). Refuses a non-empty ``out`` without ``force`` before any work. ``build(cfg)``
    replaces :func:`generate` (tests). Returns the result (``root`` = ``out``) and the backup path."""
    out = Path(os.path.abspath(cfg.out))  # "data/x/.." or "." have a real name and parent
    check_out_dir(out, force=force)
    build = build or (lambda c: generate(c, progress=progress))
    tmp = partial_dir(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_partials(out)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
    except OSError as e:
        raise OutputNotWritableError(f"cannot create the build folder {tmp} next to {out}: {e}") from e
    try:
        res = build(dataclasses.replace(cfg, out=tmp))
        bak = swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dataclasses.replace(res, root=Path(cfg.out)), bak


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))
