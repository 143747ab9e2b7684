"""Baseline estimators the benchmark measures next to the geometric estimator.

- ``centroid``: translation from the query centroid, rotation of the reference view
  (assumes the object is seen in the same orientation as in the reference);
- ``o3d-ransac``: plain Open3D global registration as in its tutorial (voxel downsampling,
  normals r = 2 voxels, FPFH r = 5 voxels / 100 nn, RANSAC with mutual filter, distance 1.5
  voxels, 3-point samples, edge-length 0.9 + distance checkers, 100000 iterations / 0.999,
  then point-to-plane ICP at 0.4 voxels). The tutorial's voxel of 5 cm is meant for rooms, so
  the voxel is scaled to the object (d / 20) — otherwise the baseline would not run on objects.
"""

from __future__ import annotations

import time

import numpy as np

from sinref_app.estimation.interface import PoseEstimate, validate_query
from sinref_app.geometry.camera import CameraIntrinsics, masked_point_cloud
from sinref_app.geometry.transforms import make_T
from sinref_app.io.reference import ReferenceRecord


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


class Open3dRansacBaseline:
    """Baseline (b): Open3D FPFH + RANSAC + point-to-plane ICP with the tutorial's parameters."""

    name = "o3d-ransac"

    def __init__(self, voxels_per_diameter: float = 20.0) -> None:
        self.voxels_per_diameter = voxels_per_diameter

    @staticmethod
    def _prep(points: np.ndarray, voxel: float):
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        down = pc.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        fpfh = o3d.pipelines.registration.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        return down, fpfh

    def estimate(self, reference: ReferenceRecord, query_rgb, query_depth_m, intrinsics: CameraIntrinsics, query_mask) -> PoseEstimate:
        import open3d as o3d

        t0 = time.perf_counter()
        validate_query(query_rgb, query_depth_m, intrinsics, query_mask)
        q = masked_point_cloud(query_depth_m, query_mask, intrinsics, min_points=1)
        if len(q) < 30:
            return PoseEstimate.none(f"query mask has only {len(q)} points with valid depth")
        voxel = reference.diameter_m / self.voxels_per_diameter
        P_obj, _ = reference.cloud_obj()
        src, f_src = self._prep(P_obj, voxel)
        tgt, f_tgt = self._prep(q.points, voxel)
        reg = o3d.pipelines.registration
        dist = 1.5 * voxel
        res = reg.registration_ransac_based_on_feature_matching(
            src, tgt, f_src, f_tgt, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(100000, 0.999),
        )
        icp = reg.registration_icp(src, tgt, 0.4 * voxel, res.transformation, reg.TransformationEstimationPointToPlane())
        return PoseEstimate(np.asarray(icp.transformation), float(icp.fitness), {"total_s": time.perf_counter() - t0})
