"""Pinhole-exact rendering with pybullet's CPU TinyRenderer.

Convention
----------
Cameras are OpenCV cameras (x right, y down, z forward) given by ``T_cam2world`` (metres) and
:class:`~sinref_app.geometry.camera.CameraIntrinsics` (pixel centres at integer coordinates).
The OpenGL projection built here maps pixel ``u`` to the NDC interval of pixel column ``u``, so
a model point projected with ``project_points(K)`` lands on the pixel where the renderer draws it.
The returned depth is the metric z coordinate (not the ray length), 0 where nothing was hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import invert_T

#: L515-like colour camera at 640x480 (RealSense L515 RGB stream, 4:3 mode; typical factory values)
L515_COLOR_640x480 = CameraIntrinsics(fx=607.5, fy=607.4, cx=321.2, cy=244.6, width=640, height=480)

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# TinyRenderer's rasteriser puts pixel column u at NDC 2u/W - 1 (no half-pixel centre) and
# counts rows from the bottom before flipping them, which shifts rows by one pixel. These
# offsets were measured by comparing rendered silhouettes with OpenCV-rasterised projections
# (tests/integration/test_sim_render.py checks the centroids agree within 0.3 px).
_DU = 0.0
_DV = 1.0


def projection_matrix(intr: CameraIntrinsics, near: float, far: float, crop: tuple[int, int, int, int] | None = None
                      ) -> list[float]:
    """Column-major OpenGL projection for pybullet matching OpenCV intrinsics exactly.

    Derivation: x_ndc = 2 (u + du) / W - 1 with u = fx x/z + cx (rows counted from the top), with
    TinyRenderer's pixel offsets ``_DU``, ``_DV``.
    ``crop`` = (x0, y0, w, h) renders only that window of the image (same pixel grid).
    """
    W, H = intr.width, intr.height
    cx, cy = intr.cx, intr.cy
    if crop is not None:
        cx, cy, W, H = cx - crop[0], cy - crop[1], crop[2], crop[3]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intr.fx / W
    P[0, 2] = 1.0 - 2.0 * (cx + _DU) / W
    P[1, 1] = 2.0 * intr.fy / H
    P[1, 2] = 2.0 * (cy + _DV) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P.T.ravel().tolist()


def view_matrix(T_cam2world: np.ndarray) -> list[float]:
    """Column-major OpenGL view matrix (world -> GL eye) of an OpenCV camera pose."""
    V = _GL_FROM_CV @ invert_T(T_cam2world)
    return V.T.ravel().tolist()


@dataclass(frozen=True)
class Light:
    """TinyRenderer light: direction (world, towards the light), colour, coefficients, shadows."""

    direction: tuple[float, float, float] = (0.4, -0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    distance: float = 3.0
    ambient: float = 0.55
    diffuse: float = 0.55
    specular: float = 0.12
    shadow: bool = False

    def kwargs(self) -> dict:
        return {
            "lightDirection": list(self.direction), "lightColor": list(self.color), "lightDistance": self.distance,
            "lightAmbientCoeff": self.ambient, "lightDiffuseCoeff": self.diffuse,
            "lightSpecularCoeff": self.specular, "shadow": int(self.shadow),
        }


@dataclass(frozen=True)
class RenderResult:
    """rgb (H, W, 3) uint8; depth_m (H, W) float64 z in metres (0 = background beyond ``far``);
    seg (H, W) int32 pybullet body unique id per pixel (-1 = nothing)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    seg: np.ndarray


def render(client: int, intr: CameraIntrinsics, T_cam2world: np.ndarray, *, light: Light | None = None,
           near: float = 0.05, far: float = 6.0, segmentation: bool = True) -> RenderResult:
    """Render one view with TinyRenderer (DIRECT mode, CPU)."""
    import pybullet as p

    light = light or Light()
    flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
    w, h, rgba, zbuf, seg = p.getCameraImage(
        intr.width, intr.height, view_matrix(T_cam2world), projection_matrix(intr, near, far),
        renderer=p.ER_TINY_RENDERER, flags=flags, physicsClientId=client, **light.kwargs(),
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
    zb = np.asarray(zbuf, dtype=np.float64).reshape(h, w)
    depth = far * near / (far - (far - near) * zb)
    depth[zb >= 1.0 - 1e-7] = 0.0
    seg_a = np.asarray(seg, dtype=np.int64).reshape(h, w) if segmentation else np.full((h, w), -1, np.int64)
    seg_a = np.where(seg_a >= 0, seg_a & ((1 << 24) - 1), -1).astype(np.int32)
    return RenderResult(np.ascontiguousarray(rgba[..., :3]), depth, seg_a)


def render_silhouette(client: int, intr: CameraIntrinsics, T_cam2world: np.ndarray, body: int,
                      bbox: tuple[int, int, int, int], *, near: float = 0.05, far: float = 6.0) -> np.ndarray:
    """Full-size bool mask of ``body`` rendered only inside ``bbox`` = (x0, y0, w, h).

    Callers hide occluders first; this is how the unoccluded silhouette (BOP ``mask``) is made
    cheaply: only the object's window is rasterised.
    """
    import pybullet as p

    x0, y0, w, h = bbox
    out = np.zeros((intr.height, intr.width), bool)
    if w <= 0 or h <= 0:
        return out
    _, _, _, _, seg = p.getCameraImage(
        w, h, view_matrix(T_cam2world), projection_matrix(intr, near, far, bbox),
        renderer=p.ER_TINY_RENDERER, physicsClientId=client, lightDirection=[0, 0, 1], shadow=0,
    )
    seg = np.asarray(seg, dtype=np.int64).reshape(h, w)
    out[y0:y0 + h, x0:x0 + w] = (seg >= 0) & ((seg & ((1 << 24) - 1)) == body)
    return out


def projected_bbox(points_cam: np.ndarray, intr: CameraIntrinsics, margin: int = 2) -> tuple[int, int, int, int]:
    """Integer (x0, y0, w, h) window covering the projection of camera-frame points, clipped."""
    from sinref_app.geometry.camera import project_points

    P = np.asarray(points_cam, float)
    P = P[P[:, 2] > 1e-3]
    if len(P) == 0:
        return (0, 0, 0, 0)
    uv = project_points(P, intr)
    x0 = int(np.clip(np.floor(uv[:, 0].min()) - margin, 0, intr.width))
    x1 = int(np.clip(np.ceil(uv[:, 0].max()) + margin + 1, 0, intr.width))
    y0 = int(np.clip(np.floor(uv[:, 1].min()) - margin, 0, intr.height))
    y1 = int(np.clip(np.ceil(uv[:, 1].max()) + margin + 1, 0, intr.height))
    return (x0, y0, x1 - x0, y1 - y0)
