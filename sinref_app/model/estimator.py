"""The learned SinRef-6D estimator (``sinref``) and the hybrid (``hybrid``) as PoseEstimators.

``sinref``: the network is one :class:`~sinref_app.estimation.loop.AlignmentBackend` of the SinRef
loop. The reference's features (Point SSM of the focalised reference + RGB SSM, structure
embedding) are computed once per reference record and cached; the query's RGB features and
structure embedding once per query; every loop iteration re-runs the Point SSM on the focalised
query and the stage for that iteration (coarse at 0, refine after), and returns the soft
correspondences of the dual-softmax affinity (background-assigned points get weight 0; if that
leaves fewer than 5 % of the points, the ungated foreground mass is used and the iteration is listed in
``details["fallback_iterations"]``). The loop's weighted SVD solves the pose. Score (as SAM-6D;
the published SinRef-6D returns 1): the fraction of query points within ``0.15 r`` of the
reference under the final pose, times the soft foreground fraction (mean probability of not
being background; SAM-6D uses the hard fraction, which is 0 for every query of a network that
calls everything background).

``hybrid``: the learned pose, then geometric point-to-plane refinement (the refine iterations of
:class:`~sinref_app.estimation.geometric.GeometricBackend`); the geometric render-free score
picks the better of the two.

Weights: ``make_estimator(name, weights=None)`` loads the shipped ``assets/weights/cpu-small``
checkpoint, or ``weights`` (a checkpoint folder or its ``model.safetensors``). Nothing is
downloaded.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sinref_app.errors import EstimationError, ModelError
from sinref_app.assets import asset_path
from sinref_app.estimation.interface import PoseEstimate, validate_query
from sinref_app.estimation.loop import CloudView, Correspondences, focalise, masked_query_view, run_sinref_loop
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.pointcloud import farthest_point_sample_indices
from sinref_app.io.reference import ReferenceRecord
from sinref_app.model.checkpoint import load_checkpoint
from sinref_app.model.data import square_crop
from sinref_app.model.network import SinRefNet
from sinref_app.model.wsvd import soft_correspondences, soft_foreground, ungated_correspondences

#: the shipped checkpoint (trained here by ``sinref train``; see TRAINING.md beside it), found
#: through the sinref_app.assets package so the path is right in a checkout and in an installed wheel
DEFAULT_WEIGHTS = asset_path("weights", "cpu-small")


def default_weights_path() -> Path:
    """The shipped cpu-small checkpoint folder (``sinref_app.assets`` package data)."""
    return DEFAULT_WEIGHTS


@dataclass
class _RefState:
    pts_obj: np.ndarray  # (N, 3) metres, object frame
    radius: float
    r_n: torch.Tensor  # (1, N, 3) radius units
    d_r: torch.Tensor  # (1, N+1, C)
    geo_r: torch.Tensor
    idx_r: torch.Tensor
    d_r_coarse: torch.Tensor | None = None  # the coarse stage's features when its Point-SSM weight is not 1


@dataclass
class _QueryState:
    points_cam: np.ndarray  # (N, 3) metres: the loop solves the pose for these points
    f_img: torch.Tensor
    geo_q: torch.Tensor
    idx_q: torch.Tensor
    fg_frac: list[float] = field(default_factory=list)
    soft_fg: list[float] = field(default_factory=list)
    fallback: list[int] = field(default_factory=list)


class LearnedBackend:
    """AlignmentBackend around a :class:`SinRefNet` (see module docstring)."""

    def __init__(self, net: SinRefNet, seed: int = 0, min_correspondences: int | None = None) -> None:
        self.net = net
        self.cfg = net.cfg
        self.seed = seed
        # below this many gated correspondences (default 5 % of the points) the pose would rest
        # on a handful of points: use the ungated fallback instead
        self.min_correspondences = max(3, int(0.05 * self.cfg.n_points)) if min_correspondences is None else min_correspondences
        self._radius: float | None = None

    def _sample(self, n_avail: int) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        return rng.choice(n_avail, self.cfg.n_points, replace=n_avail < self.cfg.n_points)

    @torch.no_grad()
    def prepare_reference(self, reference_obj: CloudView) -> _RefState:
        if reference_obj.rgb is None or reference_obj.mask is None:
            raise EstimationError("the learned estimator needs the reference RGB image and mask")
        sel = self._sample(len(reference_obj.points))
        pts = np.asarray(reference_obj.points, np.float64)[sel]
        radius = float(np.max(np.linalg.norm(pts, axis=1)))
        if not radius > 1e-6:
            raise EstimationError("reference cloud is degenerate (all points at the object origin)")
        self._radius = radius
        pix = reference_obj.pixels[sel]
        img, uv = square_crop(reference_obj.rgb, np.asarray(reference_obj.mask) > 0, pix[:, 0], pix[:, 1], self.cfg.crop)
        r_n = torch.from_numpy(pts / radius).float()[None]
        f_img = self.net.encode_image(torch.from_numpy(img)[None], torch.from_numpy(uv)[None])
        sidx = torch.from_numpy(farthest_point_sample_indices(pts, self.cfg.n_sparse))[None]
        geo_r, idx_r = self.net.encode_geometry(r_n, sidx)
        d_r = self.net.dense_features(r_n, f_img)
        ps0 = self.net.point_scale(0)
        d_r0 = self.net.dense_features(r_n, f_img, ps0) if ps0 != 1.0 else None
        return _RefState(pts, radius, r_n, d_r, geo_r, idx_r, d_r0)

    @torch.no_grad()
    def prepare_query(self, query_cam: CloudView) -> _QueryState:
        if self._radius is None:
            raise EstimationError("prepare_reference must run before prepare_query")
        if query_cam.rgb is None or query_cam.mask is None:
            raise EstimationError("the learned estimator needs the query RGB image and mask")
        sel = self._sample(len(query_cam.points))
        pts = np.asarray(query_cam.points, np.float64)[sel]
        pix = query_cam.pixels[sel]
        img, uv = square_crop(query_cam.rgb, np.asarray(query_cam.mask) > 0, pix[:, 0], pix[:, 1], self.cfg.crop)
        f_img = self.net.encode_image(torch.from_numpy(img)[None], torch.from_numpy(uv)[None])
        q_n = torch.from_numpy(pts / self._radius).float()[None]
        sidx = torch.from_numpy(farthest_point_sample_indices(pts, self.cfg.n_sparse))[None]
        geo_q, idx_q = self.net.encode_geometry(q_n, sidx)  # rigid-invariant: camera frame is fine
        return _QueryState(pts, f_img, geo_q, idx_q)

    @torch.no_grad()
    def correspond(self, ref: _RefState, q: _QueryState, query_focal: np.ndarray, iteration: int) -> Correspondences:
        qf = torch.from_numpy(np.asarray(query_focal) / ref.radius).float()[None]
        d_q = self.net.dense_features(qf, q.f_img, self.net.point_scale(iteration))
        d_r = ref.d_r_coarse if iteration == 0 and ref.d_r_coarse is not None else ref.d_r
        S = self.net.match(iteration, d_q, q.idx_q, q.geo_q, d_r, ref.idx_r, ref.geo_r)[-1]
        S = S.double()
        targets, w, fg = soft_correspondences(S, ref.r_n.double())
        q.fg_frac.append(float(fg.double().mean()))
        q.soft_fg.append(float(soft_foreground(S)[0]))
        if int((w[0] > 0).sum()) < self.min_correspondences:
            # the argmax masks call (almost) every point background: fall back to the ungated
            # foreground mass (the pose is then flagged and scores low through soft_fg)
            targets, w = ungated_correspondences(S, ref.r_n.double())
            q.fallback.append(iteration)
        return Correspondences(np.arange(len(q.points_cam)), targets[0].numpy() * ref.radius, w[0].numpy(),
                               {"fg_frac": q.fg_frac[-1], "soft_fg": q.soft_fg[-1]})


def inlier_score(T_obj2cam: np.ndarray, query_pts_cam: np.ndarray, ref_pts_obj: np.ndarray, radius: float,
                 fg_frac: float, thres: float = 0.15) -> tuple[float, float]:
    """(score, inlier ratio): query points within ``thres * radius`` of the reference under the pose."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(ref_pts_obj).query(focalise(query_pts_cam, T_obj2cam), k=1)
    inl = float(np.mean(d < thres * radius))
    return inl * float(fg_frac), inl


class SinRefEstimator:
    """PoseEstimator using the learned SinRef-6D network (``name = "sinref"``).

    ``threads``: torch intra-op threads during an estimate (default 1). On a loaded machine
    (other processes on the same cores) OpenMP's spin-waiting makes 2 threads several times
    slower than 1 for this small network (measured: 9 s vs 0.3 s per object on 2 shared cores);
    on an idle machine 2 threads are somewhat faster (see ``sinref bench model``).
    """

    name = "sinref"

    def __init__(self, net: SinRefNet, iterations: int | None = None, *, erode_px: int = 1, min_query_points: int = 30,
                 threads: int | None = 1, seed: int = 0, weights_path: str | None = None, cache_size: int = 16) -> None:
        self.net = net.eval()
        self.iterations = int(iterations or net.cfg.infer_iterations)
        self.erode_px, self.min_query_points, self.threads, self.seed = erode_px, min_query_points, threads, seed
        self.weights_path = weights_path
        self._cache: OrderedDict[int, tuple[ReferenceRecord, LearnedBackend, _RefState, CloudView]] = OrderedDict()
        self._cache_size = cache_size

    def _reference(self, reference: ReferenceRecord) -> tuple[LearnedBackend, _RefState, CloudView]:
        key = id(reference)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is reference:
            self._cache.move_to_end(key)
            return hit[1], hit[2], hit[3]
        c = reference.cloud_cam(min_points=3, erode_px=self.erode_px)
        from sinref_app.geometry.transforms import apply_T, invert_T

        view = CloudView(apply_T(invert_T(reference.T_obj2cam), c.points), c.colors, c.pixels, reference.rgb,
                         np.asarray(reference.mask) > 0, reference.intrinsics, reference.depth_m)
        backend = LearnedBackend(self.net, self.seed)
        state = backend.prepare_reference(view)
        self._cache[key] = (reference, backend, state, view)
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return backend, state, view

    def run(self, reference: ReferenceRecord, query_rgb: np.ndarray, query_depth_m: np.ndarray,
            intrinsics: CameraIntrinsics, query_mask: np.ndarray):
        """(PoseEstimate, query CloudView) — the view is reused by the hybrid."""
        t0 = time.perf_counter()
        validate_query(query_rgb, query_depth_m, intrinsics, query_mask)
        qview = masked_query_view(query_rgb, query_depth_m, intrinsics, query_mask, self.erode_px)
        if len(qview.points) < self.min_query_points:
            return PoseEstimate.none(f"query mask has only {len(qview.points)} points with valid depth (need {self.min_query_points})"), None
        old_threads = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(self.threads)
        try:
            backend, ref_state, ref_view = self._reference(reference)
            cached = _CachedReference(backend, ref_state)
            result = run_sinref_loop(cached, ref_view, qview, self.iterations)
        finally:
            torch.set_num_threads(old_threads)
        timings = {f"{k}_s": v for k, v in result.timings.items()}
        timings["total_s"] = time.perf_counter() - t0
        q: _QueryState | None = result.query_state
        if result.T_obj2cam is None or q is None:
            return PoseEstimate.none(result.reason or "no pose found", timings), qview
        fg = q.soft_fg[-1] if q.soft_fg else 0.0
        score, inl = inlier_score(result.T_obj2cam, q.points_cam, ref_state.pts_obj, ref_state.radius, fg)
        details = {"inlier_ratio": inl, "soft_fg": fg, "fg_frac_per_iteration": list(q.fg_frac),
                   "fallback_iterations": list(q.fallback), "config": self.net.cfg.name, "weights": self.weights_path}
        return PoseEstimate(result.T_obj2cam, score, timings, "", details), qview

    def estimate(self, reference: ReferenceRecord, query_rgb: np.ndarray, query_depth_m: np.ndarray,
                 intrinsics: CameraIntrinsics, query_mask: np.ndarray) -> PoseEstimate:
        return self.run(reference, query_rgb, query_depth_m, intrinsics, query_mask)[0]


class _CachedReference:
    """Wraps a backend so the loop's ``prepare_reference`` returns the cached reference state."""

    def __init__(self, backend: LearnedBackend, state: _RefState) -> None:
        self.backend, self.state = backend, state

    def prepare_reference(self, reference_obj: CloudView) -> _RefState:
        self.backend._radius = self.state.radius
        return self.state

    def prepare_query(self, query_cam: CloudView) -> _QueryState:
        return self.backend.prepare_query(query_cam)

    def correspond(self, ref, q, query_focal, iteration):
        return self.backend.correspond(ref, q, query_focal, iteration)


class HybridEstimator:
    """Learned coarse alignment + geometric point-to-plane refinement (``name = "hybrid"``)."""

    name = "hybrid"

    def __init__(self, learned: SinRefEstimator, refine_iterations: int = 2) -> None:
        from sinref_app.estimation.geometric import GeometricConfig

        self.learned = learned
        self.refine_iterations = refine_iterations
        self.geo_config = GeometricConfig(use_keypoints=False)  # refinement only: no global search

    def estimate(self, reference: ReferenceRecord, query_rgb: np.ndarray, query_depth_m: np.ndarray,
                 intrinsics: CameraIntrinsics, query_mask: np.ndarray) -> PoseEstimate:
        from sinref_app.estimation.geometric import GeometricBackend

        t0 = time.perf_counter()
        est, qview = self.learned.run(reference, query_rgb, query_depth_m, intrinsics, query_mask)
        if not est.ok or qview is None:
            return est
        geo = GeometricBackend(self.geo_config, reference)
        pts, cols = reference.cloud_obj(min_points=1, erode_px=self.geo_config.erode_px)
        ref_view = CloudView(pts, cols, np.zeros((len(pts), 2), np.int64))
        refine = _RefineOnly(geo)
        result = run_sinref_loop(refine, ref_view, qview, self.refine_iterations, T_init=est.T_obj2cam)
        ref_state, q_state = refine.ref_state, result.query_state
        s_learned = geo.score(ref_state, q_state, est.T_obj2cam)
        T, s, which = est.T_obj2cam, s_learned, "learned"
        if result.T_obj2cam is not None:
            s_ref = geo.score(ref_state, q_state, result.T_obj2cam)
            if s_ref.rank >= s_learned.rank:
                T, s, which = result.T_obj2cam, s_ref, "refined"
        timings = dict(est.timings)
        timings["refine_s"] = time.perf_counter() - t0 - est.timings.get("total_s", 0.0)
        timings["total_s"] = time.perf_counter() - t0
        details = dict(est.details, chosen=which, learned_score=est.score, geometric_score=s.as_dict())
        return PoseEstimate(T, float(s.score), timings, "", details)


class _RefineOnly:
    """The geometric backend's refine iterations only (iteration i of this loop = geometric i + 1)."""

    def __init__(self, geo) -> None:
        self.geo = geo
        self.ref_state = None

    def prepare_reference(self, reference_obj: CloudView):
        self.ref_state = self.geo.prepare_reference(reference_obj)
        return self.ref_state

    def prepare_query(self, query_cam: CloudView):
        return self.geo.prepare_query(query_cam)

    def correspond(self, ref, q, query_focal, iteration):
        return self.geo.correspond(ref, q, query_focal, iteration + 1)


def load_network(weights: str | None = None) -> tuple[SinRefNet, str]:
    """The network from ``weights`` (checkpoint folder / model.safetensors) or the shipped one."""
    path = Path(weights) if weights else default_weights_path()
    if not weights and not (path / "model.safetensors").is_file():
        raise ModelError(f"no shipped weights found at {path}; train with `sinref train` and pass --weights")
    net, _ = load_checkpoint(path)
    return net, str(path)


def make_estimator(name: str, weights: str | None = None, **kwargs) -> SinRefEstimator | HybridEstimator:
    """``"sinref"`` (learned) or ``"hybrid"`` (learned + geometric refinement)."""
    if name not in ("sinref", "hybrid"):
        raise EstimationError(f"unknown learned estimator {name!r}; choose sinref or hybrid")
    net, path = load_network(weights)
    learned = SinRefEstimator(net, weights_path=path, **kwargs)
    return learned if name == "sinref" else HybridEstimator(learned)
