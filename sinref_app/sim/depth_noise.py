"""L515-like depth sensor model: turns a noiseless z-depth image into a realistic measurement.

Effects (all driven by one ``np.random.Generator``, so a seed reproduces the image):

1. Axial noise growing with distance, ``sigma(z) = sigma0 + k * z**2`` (0.4 mm + 1.6 mm/m^2: about
   0.8 mm at 0.5 m and 2 mm at 1 m, the L515's stated precision range), partly spatially
   correlated (low-frequency "wobble") and larger on dark surfaces (weak return).
2. Missing depth at grazing incidence (angle between the surface normal and the ray beyond
   ``grazing_start_deg``, certain loss beyond ``grazing_end_deg``).
3. Missing depth along depth discontinuities (mixed-pixel rejection) on the far side of edges.
4. Missing depth on very dark (low albedo) and saturated/specular spots of the colour image.
5. Range limits (L515: 0.25 m to 9 m) and quantisation to the L515 depth unit (0.25 mm).
6. Sparse random dropouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics


@dataclass(frozen=True)
class DepthNoiseModel:
    sigma0_m: float = 0.0004
    sigma_k_m_per_m2: float = 0.0016
    correlated_fraction: float = 0.4
    dark_noise_gain: float = 1.5
    grazing_start_deg: float = 72.0
    grazing_end_deg: float = 86.0
    edge_jump_m: float = 0.012
    edge_drop_prob: float = 0.8
    dark_luma: float = 0.08
    dark_drop_prob: float = 0.6
    specular_luma: float = 0.985
    specular_drop_prob: float = 0.5
    dropout_prob: float = 0.002
    min_range_m: float = 0.25
    max_range_m: float = 9.0
    quantum_m: float = 0.00025

    def apply(self, depth_m: np.ndarray, rgb: np.ndarray | None, intr: CameraIntrinsics,
              rng: np.random.Generator) -> np.ndarray:
        """Noisy depth (H, W) float64 metres, 0 = no measurement. ``depth_m`` is not modified."""
        z = np.asarray(depth_m, dtype=np.float64)
        h, w = z.shape
        valid = z > 0
        luma = None
        if rgb is not None:
            import cv2

            luma = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0

        # 1. noise
        sigma = self.sigma0_m + self.sigma_k_m_per_m2 * z * z
        if luma is not None:
            sigma = sigma * (1.0 + self.dark_noise_gain * np.clip(0.3 - luma, 0.0, 0.3) / 0.3)
        white = rng.standard_normal((h, w))
        lh, lw = max(h // 16, 2), max(w // 16, 2)
        import cv2

        low = cv2.resize(rng.standard_normal((lh, lw)), (w, h), interpolation=cv2.INTER_CUBIC)
        c = self.correlated_fraction
        noise = np.sqrt(1.0 - c * c) * white + c * low
        out = z + sigma * noise

        drop = np.zeros((h, w), bool)
        # 2. grazing angles from the normals of the noiseless surface (float32: this is the hot loop)
        z32 = z.astype(np.float32)
        v, u = np.indices((h, w), dtype=np.float32)
        rx = (u - np.float32(intr.cx)) / np.float32(intr.fx)
        ry = (v - np.float32(intr.cy)) / np.float32(intr.fy)
        X, Y = rx * z32, ry * z32
        def cdiff(a: np.ndarray, axis: int) -> np.ndarray:
            d = np.zeros_like(a)
            if axis == 1:
                d[:, 1:-1] = a[:, 2:] - a[:, :-2]
            else:
                d[1:-1] = a[2:] - a[:-2]
            return d
        ax, ay, az = cdiff(X, 1), cdiff(Y, 1), cdiff(z32, 1)
        bx, by, bz = cdiff(X, 0), cdiff(Y, 0), cdiff(z32, 0)
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        rn = np.sqrt(rx * rx + ry * ry + 1.0)
        cosang = np.abs(nx * rx + ny * ry + nz) / np.maximum(nn * rn, 1e-12)
        cos_start = np.cos(np.radians(self.grazing_start_deg))
        cos_end = np.cos(np.radians(self.grazing_end_deg))
        p_graze = np.clip((cos_start - cosang) / (cos_start - cos_end), 0.0, 1.0)
        p_graze[nn == 0] = 0.0
        drop |= rng.random((h, w), dtype=np.float32) < p_graze

        # 3. far side of depth discontinuities (and pixels next to the background)
        zf = np.where(valid, z, np.inf)
        edge = np.zeros((h, w), bool)
        jump = np.maximum(self.edge_jump_m, 0.02 * np.minimum(zf, 10.0))
        with np.errstate(invalid="ignore"):  # inf - inf next to the background
            for axis in (0, 1):
                for shift in (1, -1):
                    edge |= (zf - np.roll(zf, shift, axis=axis)) > jump
        edge &= valid
        drop |= edge & (rng.random((h, w)) < self.edge_drop_prob)

        # 4. dark and saturated spots
        if luma is not None:
            drop |= (luma < self.dark_luma) & (rng.random((h, w)) < self.dark_drop_prob)
            drop |= (luma > self.specular_luma) & (rng.random((h, w)) < self.specular_drop_prob)
        # 6. sparse dropouts
        drop |= rng.random((h, w)) < self.dropout_prob

        # 5. range and quantisation
        out = np.round(out / self.quantum_m) * self.quantum_m
        out[~valid | drop | (z < self.min_range_m) | (z > self.max_range_m)] = 0.0
        return out
