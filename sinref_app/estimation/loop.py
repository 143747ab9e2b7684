"""The SinRef-6D iterative alignment loop, generic over the point-wise matching backend.

Paper (SinRef-6D): focalise the reference into the object frame, ``P_r^o = R_r^T (P_r - t_r)``;
start the query pose at ``R_0 = I``, ``t_0 = centroid(P_q)``; for ``i = 1..T``: focalise the query
with the current pose, ``P_q^i = R_i^T (P_q - t_i)``, compute point-wise features of both clouds
and an affinity between them, solve the pose with a weighted SVD, update. Each iteration
re-solves the *absolute* pose from the original camera-frame query points (as the published
code does), so errors do not accumulate by composition.

A backend (:class:`AlignmentBackend`) turns the focalised clouds into weighted soft
correspondences: for query point ``q_k`` a target point in the object frame (e.g. ``A_k P_r^o``
for a row-normalised affinity ``A``) and a weight. The geometric backend (FPFH + RANSAC at the
first iteration, nearest neighbours after) and the learned network are both backends.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics, masked_point_cloud
from sinref_app.geometry.registration import weighted_procrustes
from sinref_app.geometry.transforms import make_T


@dataclass
class CloudView:
    """A masked coloured cloud plus the image it came from (for image-feature backbones).

    ``points``: (N, 3) metres, in the frame stated by whoever built it; ``colors``: (N, 3) in
    [0, 1]; ``pixels``: (N, 2) integer (u, v); ``rgb``/``depth_m``/``mask``/``intrinsics``: the
    source image (depth in metres).
    """

    points: np.ndarray
    colors: np.ndarray
    pixels: np.ndarray
    rgb: np.ndarray | None = None
    mask: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None
    depth_m: np.ndarray | None = None


@dataclass
class Correspondences:
    """Weighted soft correspondences: query point ``query_idx[k]`` (camera frame) should map onto
    ``targets_obj[k]`` (object frame) with weight ``weights[k] >= 0``."""

    query_idx: np.ndarray
    targets_obj: np.ndarray
    weights: np.ndarray
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(np.count_nonzero(self.weights > 0))


class AlignmentBackend(Protocol):
    """Point-wise matching inside the SinRef loop."""

    def prepare_reference(self, reference_obj: CloudView) -> Any:
        """Cache what depends on the reference only (features of the focalised reference)."""
        ...

    def prepare_query(self, query_cam: CloudView) -> Any:
        """Cache what depends on the query image only (e.g. RGB features). If the returned state
        has ``points_cam`` (M, 3), the loop solves poses for those points instead of ``query_cam.points``."""
        ...

    def correspond(self, ref_state: Any, query_state: Any, query_focal: np.ndarray, iteration: int) -> Correspondences:
        """Soft correspondences for the focalised query points ``query_focal`` (N, 3)."""
        ...


@dataclass
class LoopResult:
    """Final pose (or None with ``reason``), the pose after each iteration (``iterations[0]`` is
    the initial pose), the last correspondences, the backend's query state, timings (s)."""

    T_obj2cam: np.ndarray | None
    iterations: list[np.ndarray]
    last: Correspondences | None
    reason: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    query_state: Any = None


def masked_query_view(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray,
                      erode_px: int) -> CloudView:
    """The query as every backend's loop sees it: the points of ``mask`` eroded by ``erode_px``
    (camera frame, metres; NaN depth read as missing) with their colours, plus the images the
    scorers check against. A mask without enough valid depth gives few or no points, which the
    estimators report as "no estimate" (not as bad input)."""
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float64))
    cloud = masked_point_cloud(depth, mask, intrinsics, rgb, min_points=0, erode_px=erode_px)
    return CloudView(cloud.points, cloud.colors, cloud.pixels, rgb, np.asarray(mask) > 0, intrinsics, depth)


def focalise(points_cam: np.ndarray, T_obj2cam: np.ndarray) -> np.ndarray:
    """``P^o = R^T (P - t)``: camera-frame points expressed in the (estimated) object frame."""
    R = T_obj2cam[:3, :3]
    t = T_obj2cam[:3, 3]
    return (np.asarray(points_cam) - t) @ R


def run_sinref_loop(
    backend: AlignmentBackend,
    reference_obj: CloudView,
    query_cam: CloudView,
    iterations: int = 3,
    T_init: np.ndarray | None = None,
    min_correspondences: int = 3,
) -> LoopResult:
    """Run the loop; returns the final absolute pose ``T_obj2cam`` or ``None`` with a reason."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    ref_state = backend.prepare_reference(reference_obj)
    t1 = time.perf_counter()
    query_state = backend.prepare_query(query_cam)
    t2 = time.perf_counter()
    timings["prepare_reference"] = t1 - t0
    timings["prepare_query"] = t2 - t1
    # A backend may work on a subsample of the query (e.g. voxel-downsampled); it then exposes
    # those camera-frame points as ``query_state.points_cam`` and indexes correspondences into them.
    P_q = np.asarray(getattr(query_state, "points_cam", query_cam.points), dtype=np.float64)
    T = make_T(np.eye(3), P_q.mean(axis=0)) if T_init is None else np.asarray(T_init, dtype=np.float64)
    history = [T]
    corr: Correspondences | None = None
    for i in range(iterations):
        ti = time.perf_counter()
        corr = backend.correspond(ref_state, query_state, focalise(P_q, T), i)
        keep = corr.weights > 0
        if np.count_nonzero(keep) < min_correspondences:
            timings[f"iteration_{i + 1}"] = time.perf_counter() - ti
            return LoopResult(None, history, corr, f"iteration {i + 1}: only {int(np.count_nonzero(keep))} correspondences", timings, query_state)
        # p_cam = R p_obj + t: solve T_obj2cam from object-frame targets onto camera-frame query points
        T = weighted_procrustes(corr.targets_obj[keep], P_q[corr.query_idx[keep]], corr.weights[keep])
        history.append(T)
        timings[f"iteration_{i + 1}"] = time.perf_counter() - ti
    return LoopResult(T, history, corr, "", timings, query_state)
