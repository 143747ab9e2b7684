"""Visible Surface Discrepancy (VSD), BOP 2019 definition (bop_toolkit ``pose_error.vsd`` with
``visib_mode="bop19"``, step cost).

VSD compares what the camera would see of the object under the estimated and the GT pose, not
the poses themselves, so it is invariant to every symmetry that looks the same from the camera
(a can turned about its axis, a box turned 180 degrees) without a list of symmetries:

- distance images (metres along the viewing ray, 0 = no surface) of the model rendered under both
  poses, ``D_est`` and ``D_gt``, and of the test depth ``D_I``;
- visibility masks: ``V_gt`` = pixels where the GT-posed model is not behind the measured surface
  by more than ``delta`` (or there is no measurement); ``V_est`` the same for the estimate, plus
  the pixels of ``V_gt`` the estimate covers;
- error(tau) = (#pixels of ``V_gt n V_est`` with ``|D_gt - D_est| >= tau``
  + #pixels of the symmetric difference) / #pixels of ``V_gt u V_est``, in [0, 1].

BOP 2019: ``delta`` = 15 mm, ``tau`` = 0.05 .. 0.5 x the object diameter, and AR_VSD is the recall
averaged over those taus and error thresholds 0.05 .. 0.5.

The model is rendered by ray casting (Open3D ``RaycastingScene``, CPU), only inside the image
box the posed model projects into.
"""

from __future__ import annotations

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics, project_points
from sinref_app.geometry.transforms import apply_T

VSD_DELTA_M = 0.015
VSD_TAUS = tuple(float(x) for x in np.arange(0.05, 0.501, 0.05))  # fractions of the diameter
VSD_THRESHOLDS = tuple(float(x) for x in np.arange(0.05, 0.501, 0.05))


def ray_norms(intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W) length of the ray direction ``((u - cx) / fx, (v - cy) / fy, 1)`` of each pixel:
    distance = depth x this."""
    K = intrinsics
    u = (np.arange(K.width) - K.cx) / K.fx
    v = (np.arange(K.height) - K.cy) / K.fy
    return np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2)


def depth_to_distance(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Depth image (metres along the optical axis, 0 = none) -> distance from the camera centre."""
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float64))
    intrinsics.check_image(depth, "depth image")  # IntrinsicsError on a size mismatch
    return depth * ray_norms(intrinsics)


class ModelRenderer:
    """Distance images of one mesh (vertices in metres, object frame) under ``T_obj2cam`` poses."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import open3d as o3d

        V = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
        F = np.asarray(faces, dtype=np.uint32).reshape(-1, 3)
        if len(F) == 0:
            raise ValueError("VSD needs a mesh with faces")
        self._vertices = V.astype(np.float64)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))

    def render_distance(self, T_obj2cam: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
        """(H, W) distance (metres) from the camera centre to the posed mesh, 0 where no surface.

        Rays are cast in the object frame (the mesh stays where it was built) and only through the
        pixels inside the projected box of the posed vertices."""
        import open3d as o3d

        K = intrinsics
        out = np.zeros((K.height, K.width))
        T = np.asarray(T_obj2cam, dtype=np.float64)
        P = apply_T(T, self._vertices)
        front = P[:, 2] > 1e-6
        if not front.any():
            return out
        u, v = project_points(P[front], K).T
        if not front.all():  # part of the model behind the camera: it may cover any pixel
            u0, v0, u1, v1 = 0, 0, K.width - 1, K.height - 1
        else:
            u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 1, K.width - 1)
            v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 1, K.height - 1)
        if u0 > u1 or v0 > v1:
            return out
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        d_cam = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu, dtype=np.float64)], axis=-1)
        d_cam /= ray_norms(K)[v0:v1 + 1, u0:u1 + 1, None]  # unit rays: t_hit is the distance
        R, t = T[:3, :3], T[:3, 3]
        origin_obj = -R.T @ t
        d_obj = d_cam.reshape(-1, 3) @ R  # R^T d for each ray
        rays = np.concatenate([np.broadcast_to(origin_obj, d_obj.shape), d_obj], axis=1).astype(np.float32)
        hit = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        hit[~np.isfinite(hit)] = 0.0
        out[v0:v1 + 1, u0:u1 + 1] = hit.reshape(uu.shape)
        return out


def _visible(dist_test: np.ndarray, dist_model: np.ndarray, delta: float) -> np.ndarray:
    """bop19 visibility: the model surface exists and is not behind the measurement by > delta
    (pixels without a measurement count as visible)."""
    return (dist_model > 0) & ((dist_model - dist_test <= delta) | (dist_test == 0))


def vsd_errors(dist_test: np.ndarray, dist_est: np.ndarray, dist_gt: np.ndarray, diameter: float,
               delta: float = VSD_DELTA_M, taus: tuple[float, ...] = VSD_TAUS) -> np.ndarray:
    """(len(taus),) VSD errors in [0, 1] of one estimate from three (H, W) distance images
    (metres, 0 = none); ``taus`` are fractions of ``diameter`` (metres)."""
    if not (dist_test.shape == dist_est.shape == dist_gt.shape):
        raise ValueError("the three distance images must have the same size")
    visib_gt = _visible(dist_test, dist_gt, delta)
    visib_est = _visible(dist_test, dist_est, delta) | (visib_gt & (dist_est > 0))
    inter = visib_gt & visib_est
    union = int(np.count_nonzero(visib_gt | visib_est))
    if union == 0:
        return np.ones(len(taus))
    complement = union - int(np.count_nonzero(inter))
    dists = np.abs(dist_gt[inter] - dist_est[inter]) / diameter
    return np.array([(np.count_nonzero(dists >= tau) + complement) / union for tau in taus])


def ar_vsd(errors: list[np.ndarray] | np.ndarray, thresholds: tuple[float, ...] = VSD_THRESHOLDS) -> float:
    """Average recall over taus and thresholds (0..1) of (n, len(taus)) errors; a missing
    estimate is a row of ones (error 1 fails every threshold)."""
    E = np.asarray(errors, dtype=np.float64)
    if E.size == 0:
        return float("nan")
    return float(np.mean([np.mean(E < th) for th in thresholds]))
