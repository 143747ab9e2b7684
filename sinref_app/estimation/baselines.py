"""Baseline estimators the benchmark measures next to the geometric estimator.

- ``centroid``: translation from the query centroid, rotation of the reference view
  (assumes the object is seen in the same orientation as in the reference);
- ``o3d-ransac``: plain Open3D global registration as in its tutorial (voxel downsampling,
  normals r = 2 voxels, FPFH r = 5 voxels / 100 nn, RANSAC with mutual filter, distance 1.5
  voxels, 3-point samples, edge-length 0.9 + distance checkers, 100000 iterations / 0.999,
  then point-to-plane ICP at 0.4 voxels). The tutorial's voxel of 5 cm is meant for rooms, so
  the voxel is scaled to the object (d / 20) — otherwise the baseline would not run on objects;
- ``o3d-ransac-tuned``: the same pipeline with its parameters tuned on the tuning sets (seeds 7 and
  8, never the bench's), :data:`TUNED_O3D_RANSAC`: what a practitioner gets out of it, which puts
  a benchmark set's difficulty on the scale of other sets;
- ``asift-icp``: a practitioner's texture-aware pipeline, as the geometric estimator without its
  searches and checks (:func:`asift_icp_config`): ASIFT matches lifted to 3-D + 3-point RANSAC,
  colour-FPFH RANSAC and the reference rotation as seeds, ICP with the matches as anchors, the
  render-free score; no resting-pose, box or rotation-grid seeds, no 180-degree turns, no
  reference-hull or dense appearance check. An ablation that shows what those add.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sinref_app.estimation.interface import PoseEstimate, validate_query
from sinref_app.geometry.camera import CameraIntrinsics, masked_point_cloud
from sinref_app.geometry.transforms import make_T
from sinref_app.io.reference import ReferenceRecord

if TYPE_CHECKING:
    from sinref_app.estimation.geometric import GeometricConfig


class CentroidBaseline:
    """Baseline (a): query centroid + reference rotation."""

    name = "centroid"

    def estimate(self, reference: ReferenceRecord, query_rgb, query_depth_m, intrinsics: CameraIntrinsics, query_mask) -> PoseEstimate:
        t0 = time.perf_counter()
        validate_query(query_rgb, query_depth_m, intrinsics, query_mask)
        q = masked_point_cloud(query_depth_m, query_mask, intrinsics, min_points=1)
        if len(q) < 3:
            return PoseEstimate.none(f"query mask has only {len(q)} points with valid depth")
        P_obj, _ = reference.cloud_obj()
        R = reference.T_obj2cam[:3, :3]
        T = make_T(R, q.points.mean(0) - R @ P_obj.mean(0))
        return PoseEstimate(T, 0.0, {"total_s": time.perf_counter() - t0})


@dataclass(frozen=True)
class Open3dRansacConfig:
    """Parameters of baseline (b); lengths in voxels (the voxel is ``d / voxels_per_diameter``,
    ``d`` the reference's annotated box diagonal, metres). The defaults are the Open3D global
    registration tutorial's, with its room-sized 5 cm voxel scaled to the object."""

    voxels_per_diameter: float = 20.0
    normal_radius: float = 2.0  # normals: hybrid search radius (voxels), at most 30 neighbours
    fpfh_radius: float = 5.0  # FPFH: hybrid search radius (voxels)
    fpfh_max_nn: int = 100
    mutual_filter: bool = True
    ransac_distance: float = 1.5  # inlier distance of RANSAC and of its distance checker (voxels)
    edge_length_check: float = 0.9
    ransac_iterations: int = 100000
    ransac_confidence: float = 0.999
    icp_distance: float = 0.4  # point-to-plane ICP correspondence distance (voxels)
    icp_iterations: int = 30


class Open3dRansacBaseline:
    """Baseline (b): Open3D FPFH + RANSAC + point-to-plane ICP (geometry only).

    Not deterministic: Open3D's RANSAC threads draw from one generator in whatever order they
    run (reseeding it before each estimate still gave other poses from run to run).

    ``Open3dRansacBaseline()`` is ``o3d-ransac``, the tutorial's parameters;
    :data:`TUNED_O3D_RANSAC` is ``o3d-ransac-tuned``, the same pipeline with its parameters tuned
    on the tuning sets (seeds 7 and 8, never the bench's): what a practitioner gets out of it.
    """

    name = "o3d-ransac"

    def __init__(self, config: Open3dRansacConfig | None = None, name: str | None = None, **overrides) -> None:
        self.config = dataclasses.replace(config or Open3dRansacConfig(), **overrides)
        if name:
            self.name = name

    def _prep(self, points: np.ndarray, voxel: float):
        import open3d as o3d

        cfg = self.config
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        down = pc.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius * voxel, max_nn=30))
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.fpfh_radius * voxel, max_nn=cfg.fpfh_max_nn))
        return down, fpfh

    def estimate(self, reference: ReferenceRecord, query_rgb, query_depth_m, intrinsics: CameraIntrinsics, query_mask) -> PoseEstimate:
        import open3d as o3d

        cfg = self.config
        t0 = time.perf_counter()
        validate_query(query_rgb, query_depth_m, intrinsics, query_mask)
        q = masked_point_cloud(query_depth_m, query_mask, intrinsics, min_points=1)
        if len(q) < 30:
            return PoseEstimate.none(f"query mask has only {len(q)} points with valid depth")
        voxel = reference.diameter_m / cfg.voxels_per_diameter
        P_obj, _ = reference.cloud_obj()
        src, f_src = self._prep(P_obj, voxel)
        tgt, f_tgt = self._prep(q.points, voxel)
        reg = o3d.pipelines.registration
        dist = cfg.ransac_distance * voxel
        res = reg.registration_ransac_based_on_feature_matching(
            src, tgt, f_src, f_tgt, cfg.mutual_filter, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(cfg.edge_length_check), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(cfg.ransac_iterations, cfg.ransac_confidence),
        )
        icp = reg.registration_icp(src, tgt, cfg.icp_distance * voxel, res.transformation, reg.TransformationEstimationPointToPlane(),
                                   reg.ICPConvergenceCriteria(max_iteration=cfg.icp_iterations))
        return PoseEstimate(np.asarray(icp.transformation), float(icp.fitness), {"total_s": time.perf_counter() - t0})


# Tuned on the tuning sets (seeds 7 / 8, 20 queries per object, ADD(-S)-0.1d %): tutorial
# parameters 19.7 / 17.2; voxel d/30 26.7 / 25.3; d/40 30.8 / 29.4 (d/50 29.7, d/15 7.2); + ICP at
# 1 voxel 31.1 / 29.7; + RANSAC up to 1e6 iterations at confidence 0.99999 34.2 / 31.7 at a median
# 0.26 / 0.34 s. No effect or worse: the mutual filter off, FPFH radius 4 or 7-8 voxels, RANSAC
# distance 1.0 or 2.5 voxels, edge-length check 0.8.
TUNED_O3D_RANSAC = Open3dRansacConfig(voxels_per_diameter=40.0, icp_distance=1.0, ransac_iterations=1_000_000,
                                      ransac_confidence=0.99999)


def asift_icp_config() -> GeometricConfig:
    """:class:`sinref_app.estimation.geometric.GeometricConfig` of the ``asift-icp`` ablation."""
    from sinref_app.estimation.geometric import GeometricConfig

    return GeometricConfig(use_support_plane=False, box_rest_yaw=0, box_face_keep=0, n_grid=0, try_flips=False,
                           n_flip_seeds=0, use_hull=False, use_appearance=False)
