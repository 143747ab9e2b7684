"""Point-cloud preparation and hand-crafted features for the geometric backend (open3d).

Every size is relative to the object's size ``d`` (metres; the reference box diagonal), never
a fixed number of metres: voxel = d / ``voxels_per_diameter``, normal radius = 2 voxels,
FPFH radius = 5 voxels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PreparedCloud:
    """Downsampled cloud with normals (oriented towards ``viewpoint``), colours and FPFH+colour features."""

    points: np.ndarray  # (N, 3) metres
    normals: np.ndarray  # (N, 3)
    colors: np.ndarray  # (N, 3) in [0, 1]
    features: np.ndarray  # (N, F)
    o3d_cloud: object  # open3d.geometry.PointCloud with points, normals, colours

    def __len__(self) -> int:
        return len(self.points)


def prepare_cloud(
    points: np.ndarray,
    colors: np.ndarray,
    voxel: float,
    viewpoint: np.ndarray,
    color_weight: float = 0.0,
) -> PreparedCloud:
    """Voxel-downsample, estimate normals (towards ``viewpoint``, in the cloud's frame) and FPFH.

    ``color_weight`` > 0 appends the point's chromaticity (scaled) to the 33-D FPFH so that
    feature matching prefers correspondences of the same colour.
    """
    import open3d as o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    pc.colors = o3d.utility.Vector3dVector(np.clip(np.asarray(colors, dtype=np.float64), 0, 1))
    down = pc.voxel_down_sample(voxel)
    down = remove_flying_points(down, voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel, max_nn=30))
    down.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100)
    )
    feats = np.asarray(fpfh.data, dtype=np.float64).T  # (N, 33), each histogram sums to ~200
    if color_weight > 0:
        from sinref_app.estimation.scoring import chromaticity

        chroma = chromaticity(np.asarray(down.colors))
        feats = np.concatenate([feats, color_weight * 100.0 * chroma], axis=1)
    return PreparedCloud(np.asarray(down.points), np.asarray(down.normals), np.asarray(down.colors), feats, down)


def remove_flying_points(cloud, voxel: float):
    """Drop isolated points (mixed depth at object edges, speckle) and far-away stray clusters.

    A downsampled point needs at least 2 neighbours within 2.5 voxels; points farther than
    3 robust radii from the median are dropped too. Falls back to the input if too little remains.
    """
    import open3d as o3d

    if len(cloud.points) < 20:
        return cloud
    kept, _ = cloud.remove_radius_outlier(nb_points=3, radius=2.5 * voxel)
    if len(kept.points) < 0.5 * len(cloud.points):
        kept = cloud
    P = np.asarray(kept.points)
    med = np.median(P, axis=0)
    r = np.linalg.norm(P - med, axis=1)
    sel = np.nonzero(r < 3.0 * np.median(r) + 2 * voxel)[0]
    return kept.select_by_index(o3d.utility.IntVector(sel.tolist())) if len(sel) >= 10 else kept
