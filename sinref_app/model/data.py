"""Training pairs from any BOP dataset: (query view, reference view of the same object).

Sampling: every annotated instance with enough valid, visible pixels is a candidate query; its
reference is a uniformly random *other* instance of the same ``obj_id`` (another frame when one
exists), taken with its GT pose, i.e. exactly a "single reference view with a known pose".
The reference cloud is focalised into the object frame (``P_r^o = R_r^T (P_r - t_r)``); the
query cloud stays in its camera frame and its label is the query's GT ``T_obj2cam``.

Augmentation (training only): reference-view perturbation (a random rotation of the object
frame applied to the reference cloud and to the GT, so the network cannot rely on a canonical
frame, plus small annotation noise of the reference pose), depth noise and a random shift of the
query, mask erosion/dilation of both views, bounding-box jitter and colour jitter of both crops.

All clouds are divided by the reference radius (max distance of the focalised reference points
from the object-frame origin) before they enter the network.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from sinref_app.errors import DatasetError, SinrefError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.pointcloud import farthest_point_sample_indices
from sinref_app.geometry.transforms import random_rotation, rotvec_to_R

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclass
class ViewCrop:
    """One object instance cut out of its frame (a margin around the visible mask).

    ``rgb`` (h, w, 3) uint8, ``depth_m`` (h, w) float32 metres, ``mask`` (h, w) bool; ``K`` is the
    3x3 camera matrix of the *crop* (principal point shifted by the crop origin);
    ``T_obj2cam`` metres.
    """

    obj_id: int
    key: tuple[int, int, int]  # (scene_id, im_id, gt_index)
    rgb: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    T_obj2cam: np.ndarray


def crop_view(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics,
              T_obj2cam: np.ndarray, obj_id: int = 0, key: tuple[int, int, int] = (0, 0, 0), margin: float = 0.25) -> ViewCrop:
    """Cut the mask's bounding box (plus ``margin`` of its size on each side) out of a frame."""
    m = np.asarray(mask) > 0
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        raise DatasetError(f"instance {key} has an empty mask")
    h, w = m.shape
    bw, bh = xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
    pad = int(np.ceil(margin * max(bw, bh))) + 4
    x0, y0 = max(0, xs.min() - pad), max(0, ys.min() - pad)
    x1, y1 = min(w, xs.max() + 1 + pad), min(h, ys.max() + 1 + pad)
    K = intrinsics.K.copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return ViewCrop(obj_id, key, np.ascontiguousarray(rgb[y0:y1, x0:x1, :3]), depth_m[y0:y1, x0:x1].astype(np.float32),
                    m[y0:y1, x0:x1].copy(), K, np.asarray(T_obj2cam, np.float64))


def _morph(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    import cv2

    r = int(rng.integers(1, 4))
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    op = cv2.erode if rng.random() < 0.5 else cv2.dilate
    out = op(mask.astype(np.uint8), k) > 0
    return out if np.count_nonzero(out) >= 16 else mask


def _color_jitter(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """img float32 (S, S, 3) in [0, 1]: brightness, contrast, saturation and per-channel gain."""
    img = img * rng.uniform(0.7, 1.3) + rng.uniform(-0.08, 0.08)
    mean = img.mean()
    img = (img - mean) * rng.uniform(0.7, 1.3) + mean
    grey = img.mean(-1, keepdims=True)
    img = (img - grey) * rng.uniform(0.6, 1.4) + grey
    img = img * rng.uniform(0.9, 1.1, size=3)
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def square_crop(rgb: np.ndarray, mask: np.ndarray, u: np.ndarray, v: np.ndarray, crop: int,
                rng: np.random.Generator | None = None, *, augment: bool = False,
                color_jitter_p: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Masked square crop around ``mask`` resized to ``crop`` px, and the points' crop coordinates.

    Returns ``img`` (3, crop, crop) float32 ImageNet-normalised (background zeroed, as the
    published ``rgb_mask_flag``) and ``uv`` (n, 2) in [-1, 1] (``grid_sample``,
    ``align_corners=False``) for the pixels (u, v) of the points.
    """
    import cv2

    rng = rng or np.random.default_rng(0)
    ys, xs = np.nonzero(mask)
    cx, cy = (xs.min() + xs.max() + 1) / 2.0, (ys.min() + ys.max() + 1) / 2.0
    side = max(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) * 1.1
    if augment:
        side *= rng.uniform(0.95, 1.25)
        cx += rng.uniform(-0.05, 0.05) * side
        cy += rng.uniform(-0.05, 0.05) * side
    side = max(side, 8.0)
    x0, y0 = cx - side / 2, cy - side / 2
    # output pixel centre (i + 0.5) samples the input at x0 + (i + 0.5) * side / crop (pixel centres at +0.5)
    s = side / crop
    M = np.array([[s, 0, x0 + 0.5 * s - 0.5], [0, s, y0 + 0.5 * s - 0.5]], np.float64)
    masked = np.where(mask[..., None], rgb[..., :3], 0).astype(np.uint8)
    img = cv2.warpAffine(masked, M, (crop, crop), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderValue=(0, 0, 0))
    img = img.astype(np.float32) / 255.0
    if augment and rng.random() < color_jitter_p:
        img = _color_jitter(img, rng)
    img = ((img - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1).astype(np.float32)
    uv = np.stack([(u + 0.5 - x0) / side * 2 - 1, (v + 0.5 - y0) / side * 2 - 1], axis=1).astype(np.float32)
    return img, uv


def view_tensors(view: ViewCrop, n_points: int, crop: int, rng: np.random.Generator | None, *, augment: bool = False,
                 mask_morph_p: float = 0.5, color_jitter_p: float = 0.8, depth_noise_m: float = 0.0) -> dict:
    """Sample ``n_points`` points of the view and its square masked crop.

    Returns numpy arrays: ``pts_cam`` (n, 3) metres, ``uv`` (n, 2) in [-1, 1] crop coordinates
    (``grid_sample``, align_corners=False), ``img`` (3, crop, crop) ImageNet-normalised,
    ``pix`` (n, 2) pixel (u, v) of the view crop. Raises :class:`DatasetError` with no valid point.
    """
    rng = rng or np.random.default_rng(0)
    mask = view.mask
    if augment and rng.random() < mask_morph_p:
        mask = _morph(mask, rng)
    valid = mask & (view.depth_m > 0)
    v, u = np.nonzero(valid)
    if len(u) < 3:
        raise DatasetError(f"instance {view.key} has fewer than 3 valid depth pixels in its mask")
    sel = rng.choice(len(u), n_points, replace=len(u) < n_points)
    u, v = u[sel], v[sel]
    z = view.depth_m[v, u].astype(np.float64)
    K = view.K
    if augment and depth_noise_m > 0:
        z = z + rng.normal(0.0, depth_noise_m, size=z.shape)
    pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    img, uv = square_crop(view.rgb, mask, u, v, crop, rng, augment=augment, color_jitter_p=color_jitter_p)
    return {"pts_cam": pts, "uv": uv, "img": img, "pix": np.stack([u, v], 1)}


def make_pair(query: ViewCrop, reference: ViewCrop, n_points: int, crop: int, n_sparse: int, rng: np.random.Generator,
              *, augment: bool = True, depth_noise_m: float = 0.001, shift_m: float = 0.01, mask_morph_p: float = 0.5,
              color_jitter_p: float = 0.8, ref_pose_noise_deg: float = 2.0, ref_pose_noise_m: float = 0.003) -> dict:
    """One training sample (numpy, radius units) for :func:`sinref_app.model.loss.training_forward`."""
    kw = dict(augment=augment, mask_morph_p=mask_morph_p, color_jitter_p=color_jitter_p)
    qv = view_tensors(query, n_points, crop, rng, depth_noise_m=depth_noise_m, **kw)
    rv = view_tensors(reference, n_points, crop, rng, depth_noise_m=depth_noise_m, **kw)
    T_r = reference.T_obj2cam.copy()
    if augment and ref_pose_noise_deg > 0:  # annotation noise of the reference pose
        T_r[:3, :3] = rotvec_to_R(rng.normal(0, np.deg2rad(ref_pose_noise_deg) / np.sqrt(3), 3)) @ T_r[:3, :3]
        T_r[:3, 3] += rng.normal(0, ref_pose_noise_m / np.sqrt(3), 3)
    r_obj = (rv["pts_cam"] - T_r[:3, 3]) @ T_r[:3, :3]
    R_gt, t_gt = query.T_obj2cam[:3, :3].copy(), query.T_obj2cam[:3, 3].copy()
    q_cam = qv["pts_cam"]
    if augment:
        # arbitrary object frame: p_obj' = Q p_obj, so R_gt' = R_gt Q^T
        Q = random_rotation(rng)
        r_obj = r_obj @ Q.T
        R_gt = R_gt @ Q.T
        if shift_m > 0:
            d = rng.uniform(-shift_m, shift_m, 3)
            q_cam = q_cam + d
            t_gt = t_gt + d
    radius = float(np.max(np.linalg.norm(r_obj, axis=1)))
    if not radius > 1e-6:
        raise DatasetError(f"reference {reference.key} has a degenerate cloud")
    return {
        "q_pts": (q_cam / radius).astype(np.float32), "r_pts": (r_obj / radius).astype(np.float32),
        "R_gt": R_gt.astype(np.float32), "t_gt": (t_gt / radius).astype(np.float32),
        "q_img": qv["img"], "r_img": rv["img"], "q_uv": qv["uv"], "r_uv": rv["uv"],
        "q_sidx": farthest_point_sample_indices(q_cam, n_sparse), "r_sidx": farthest_point_sample_indices(r_obj, n_sparse),
        "radius": np.float32(radius),
    }


def collate(samples: list[dict]):
    """Stack samples into a dict of torch tensors."""
    import torch

    return {k: torch.from_numpy(np.stack([s[k] for s in samples])) for k in samples[0]}


def held_out_scene(scene_id: int, every: int) -> bool:
    """The held-out scenes of a training set: every ``every``-th (ids ``every - 1``, ``2 every - 1``,
    ...), spread over the set so that they exist early in a generation run; ``every`` 0 = none."""
    return every > 0 and scene_id % every == every - 1


class BopPairSampler:
    """Loads every usable instance of a BOP split into memory (crops only) and samples pairs."""

    def __init__(self, root: str | os.PathLike, split: str | None = None, *, min_visib_px: int = 150,
                 min_visib_fract: float = 0.3, max_instances: int | None = None, progress: bool = True,
                 scene_filter: Callable[[int], bool] | None = None) -> None:
        """``scene_filter(scene_id)`` False drops a scene (see :func:`held_out_scene`)."""
        from sinref_app.io.bop import BopDataset

        self.ds = BopDataset(root)
        self.root = Path(root)
        self.split = split or self._default_split()
        self.views: list[ViewCrop] = []
        scenes = [sid for sid in self.ds.scene_ids(self.split) if scene_filter is None or scene_filter(int(sid))]
        if not scenes:
            raise DatasetError(f"no scene of {self.root / self.split} passes the scene filter")
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover
            tqdm = None
        it = [(sid, im) for sid in scenes for im in self.ds.scene(sid, self.split).image_ids()]
        bar = tqdm(it, desc=f"loading {self.split}", disable=not progress or tqdm is None) if tqdm else it
        for sid, im in bar:
            if max_instances is not None and len(self.views) >= max_instances:
                break
            sc = self.ds.scene(sid, self.split)
            gts = sc.gt(im)
            infos = sc.gt_info(im)
            keep = []
            for gi, inst in enumerate(gts):
                info = infos[gi] if gi < len(infos) else {}
                if info and (info.get("px_count_visib", 1e9) < min_visib_px or info.get("visib_fract", 1.0) < min_visib_fract):
                    continue
                if sc.mask_visib_path(im, gi).exists():
                    keep.append((gi, inst))
            if not keep:
                continue
            try:
                rgb, depth, cam = sc.load_rgb(im), sc.load_depth_m(im), sc.camera(im)
                for gi, inst in keep:
                    m = sc.load_mask_visib(im, gi)
                    if np.count_nonzero(m & (depth > 0)) < min_visib_px:
                        continue
                    self.views.append(crop_view(rgb, depth, m, cam.intrinsics, inst.T_obj2cam, inst.obj_id, (sid, im, gi)))
            except SinrefError:
                continue  # unreadable frame: skip it, the rest of the split is still usable
        if not self.views:
            raise DatasetError(f"no usable instance (visible mask >= {min_visib_px} px with depth) in {self.root / self.split}")
        self.by_obj: dict[int, list[int]] = {}
        for i, v in enumerate(self.views):
            self.by_obj.setdefault(v.obj_id, []).append(i)

    def _default_split(self) -> str:
        for s in ("train_pbr", "train", "train_primesense", "test"):
            if (self.root / s).is_dir():
                return s
        raise DatasetError(f"{self.root} has no train_pbr/, train/ or test/ split folder")

    def __len__(self) -> int:
        return len(self.views)

    def sample_indices(self, rng: np.random.Generator) -> tuple[int, int]:
        """(query index, reference index): reference = another instance of the same object."""
        qi = int(rng.integers(len(self.views)))
        q = self.views[qi]
        cands = [i for i in self.by_obj[q.obj_id] if self.views[i].key[:2] != q.key[:2]]
        if not cands:
            cands = self.by_obj[q.obj_id]
        return qi, int(cands[int(rng.integers(len(cands)))])
