"""Geometry core (NumPy only, no Qt or torch): transforms, cameras, point clouds.

Convention: ``T_a2b`` maps points in frame a into frame b; metres and radians.
"""

from sinref_app.geometry.camera import (
    CameraIntrinsics,
    MaskedCloud,
    backproject_depth,
    check_depth_valid,
    depth_to_metres,
    masked_point_cloud,
    project_points,
)
from sinref_app.geometry.pointcloud import (
    farthest_point_sample_indices,
    sample_to_n_indices,
    voxel_downsample_indices,
)
from sinref_app.geometry.transforms import (
    R_to_quat_xyzw,
    R_to_rotvec,
    apply_T,
    check_T,
    compose,
    identity,
    invert_T,
    look_at,
    make_T,
    orthonormalize,
    quat_xyzw_to_R,
    random_rotation,
    rotation_angle,
    rotation_error_deg,
    rotation_errors_deg,
    rotvec_to_R,
    skew,
    translation_error,
)

__all__ = [
    "CameraIntrinsics", "MaskedCloud", "backproject_depth", "check_depth_valid", "depth_to_metres",
    "masked_point_cloud", "project_points", "farthest_point_sample_indices", "sample_to_n_indices", "voxel_downsample_indices", "R_to_quat_xyzw",
    "R_to_rotvec", "apply_T", "check_T", "compose", "identity", "invert_T", "look_at", "make_T",
    "orthonormalize", "quat_xyzw_to_R", "random_rotation", "rotation_angle", "rotation_error_deg", "rotation_errors_deg",
    "rotvec_to_R", "skew", "translation_error",
]
