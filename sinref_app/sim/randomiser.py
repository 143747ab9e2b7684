"""Seeded scene randomisation: layouts (planar and non-planar placements), support props,
camera viewpoints reachable by the arm, lights and table textures.

Everything takes an explicit ``np.random.Generator``; a scene's generator is derived from
``(seed, scene_id)`` so scenes are reproducible independently of each other.

Placement kinds
---------------
- ``planar``: resting on one of its six bounding-box faces, random yaw (includes upside down).
- ``inverted``: the model's +z axis pointing down (upside-down version of its natural pose).
- ``tilted``: lying on a static wedge inclined 12-25 degrees.
- ``leaning``: tilted 25-50 degrees against a static block, resting on the table edge-first.
- ``stacked``: on top of a static block (another item) 4-12 cm high.
After settling, an object counts as *planar* only if it touches the table and keeps its pose when
every other body is removed (:func:`~sinref_app.sim.scene.rests_alone`): it rests on a face by
itself. Objects held up or tilted by props or other objects are *non-planar*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.transforms import look_at, make_T, rotvec_to_R
from sinref_app.sim.objects import ObjectAsset
from sinref_app.sim.render import Light
from sinref_app.sim.scene import SCENE_CENTRE, Placement, Prop

#: the MOTOMAN-MH12 reach (m) that camera viewpoints must respect (shoulder at SHOULDER_Z)
MH12_REACH_M = 1.44
SHOULDER_Z = 0.45

PLANAR_KINDS = ("planar", "inverted")
NONPLANAR_KINDS = ("tilted", "leaning", "stacked")


def scene_rng(seed: int, scene_id: int, stream: int = 0) -> np.random.Generator:
    """Independent generator for one scene (and a sub-stream, e.g. 1 = rendering noise)."""
    return np.random.default_rng([int(seed), int(scene_id), int(stream)])


def _Rz(yaw: float) -> np.ndarray:
    return rotvec_to_R([0.0, 0.0, yaw])


def face_down_rotation(face: int) -> np.ndarray:
    """Rotation taking model axis ``face`` (0..5 = +x, -x, +y, -y, +z, -z) to world -z."""
    axes = np.eye(3)
    a = axes[face // 2] * (1.0 if face % 2 == 0 else -1.0)
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(a, target)
    s = np.linalg.norm(v)
    c = float(a @ target)
    if s < 1e-9:
        return np.eye(3) if c > 0 else rotvec_to_R([np.pi, 0.0, 0.0])
    return rotvec_to_R(v / s * np.arctan2(s, c))


def rest_height(asset: ObjectAsset, R: np.ndarray) -> float:
    """Height of the model origin above the support when the lowest vertex touches it."""
    return float(-(asset.hull_vertices @ R.T)[:, 2].min())


def footprint_radius(asset: ObjectAsset, R: np.ndarray) -> float:
    P = asset.hull_vertices @ R.T
    return float(np.linalg.norm(P[:, :2], axis=1).max())


@dataclass(frozen=True)
class LayoutConfig:
    radius_m: float = 0.2  # objects are placed within this radius of the scene centre
    clutter: float = 0.5  # 0 = well separated, 1 = touching (more occlusion)
    nonplanar_fraction: float = 0.0


def _place_xy(rng, taken: list[tuple[np.ndarray, float]], r: float, cfg: LayoutConfig, centre) -> np.ndarray:
    gap = 0.003 + 0.03 * (1.0 - cfg.clutter)
    for attempt in range(300):
        grow = 1.0 + 0.25 * (attempt // 20)  # widen the layout rather than overlap
        rho = cfg.radius_m * grow * np.sqrt(rng.random())
        phi = rng.uniform(0, 2 * np.pi)
        xy = centre[:2] + rho * np.array([np.cos(phi), np.sin(phi)])
        if all(np.linalg.norm(xy - c) > r + rc + gap for c, rc in taken):
            return xy
    return centre[:2] + rng.uniform(-cfg.radius_m, cfg.radius_m, 2)


def sample_layout(rng: np.random.Generator, targets: list[ObjectAsset], distractors: list[ObjectAsset],
                  cfg: LayoutConfig, centre=SCENE_CENTRE, nonplanar_ids: set[int] | None = None
                  ) -> tuple[list[Placement], list[Prop]]:
    """Initial poses for targets and distractors plus the static props non-planar kinds need.

    ``nonplanar_ids`` fixes which targets get a non-planar kind; otherwise each target does with
    probability ``cfg.nonplanar_fraction``. Distractors are always placed planar.
    """
    placements: list[Placement] = []
    props: list[Prop] = []
    taken: list[tuple[np.ndarray, float]] = []
    centre = np.asarray(centre, float)
    items = [(a, "target") for a in targets] + [(a, "distractor") for a in distractors]
    for asset, role in items:
        draw = rng.random()  # drawn for every item so fixed kinds keep the random stream aligned
        if nonplanar_ids is not None:
            nonplanar = role == "target" and asset.obj_id in nonplanar_ids
        else:
            nonplanar = role == "target" and draw < cfg.nonplanar_fraction
        kind = str(rng.choice(NONPLANAR_KINDS)) if nonplanar else ("inverted" if rng.random() < 0.15 else "planar")
        yaw = rng.uniform(-np.pi, np.pi)
        if kind == "inverted":
            R = _Rz(yaw) @ rotvec_to_R([np.pi, 0.0, 0.0])
        else:
            R = _Rz(yaw) @ face_down_rotation(int(rng.integers(6)))
        r = footprint_radius(asset, R)
        if kind in ("planar", "inverted"):
            xy = _place_xy(rng, taken, r, cfg, centre)
            z = rest_height(asset, R) + 0.003
        elif kind == "tilted":
            ang = np.radians(rng.uniform(12.0, 25.0))
            half = (max(r, 0.06) + 0.03, max(r, 0.06) + 0.03, 0.01)
            reserve = float(np.hypot(half[0], half[1])) + 0.01  # the slab's corners
            xy = _place_xy(rng, taken, reserve, cfg, centre)
            Rw = _Rz(yaw) @ rotvec_to_R([ang, 0.0, 0.0])
            # wedge: a thin slab rotated about its local x; its lower edge rests on the table
            zc = half[1] * np.sin(ang) + half[2] * np.cos(ang)
            T_w = make_T(Rw, [xy[0], xy[1], zc])
            props.append(Prop(half, T_w, _prop_colour(rng)))
            top_n = Rw[:, 2]
            R = Rw @ face_down_rotation(int(rng.integers(6)))
            R = Rw @ _Rz(rng.uniform(-np.pi, np.pi)) @ Rw.T @ R
            p0 = T_w[:3, 3] + top_n * half[2]
            pos = p0 + top_n * (rest_along(asset, R, top_n) + 0.003)
            placements.append(Placement(asset, kind, make_T(R, pos), role))
            taken.append((xy, reserve))
            continue
        elif kind == "leaning":
            h = rng.uniform(0.08, 0.15)
            half = (0.02, 0.06, h / 2)
            reserve = 0.06 + 2.0 * r + 0.02  # block (12 cm long) plus the object lying against it
            xy = _place_xy(rng, taken, reserve, cfg, centre)
            T_b = make_T(_Rz(yaw), [xy[0], xy[1], h / 2])
            props.append(Prop(half, T_b, _prop_colour(rng)))
            ang = np.radians(rng.uniform(25.0, 50.0))
            # tilt towards the block (block on local +x side of the object)
            R = _Rz(yaw) @ rotvec_to_R([0.0, ang, 0.0]) @ _Rz(-yaw) @ R
            d = footprint_radius(asset, R)
            pos = T_b[:3, 3] - _Rz(yaw)[:, 0] * (half[0] + d * 0.8)
            pos[2] = rest_height(asset, R) + 0.005
            placements.append(Placement(asset, kind, make_T(R, pos), role))
            taken.append((xy, reserve))
            continue
        else:  # stacked
            h = rng.uniform(0.04, 0.12)
            half = (max(r, 0.05) + 0.01, max(r, 0.05) + 0.01, h / 2)
            reserve = float(np.hypot(half[0], half[1]))
            xy = _place_xy(rng, taken, reserve, cfg, centre)
            props.append(Prop(half, make_T(_Rz(yaw), [xy[0], xy[1], h / 2]), _prop_colour(rng)))
            z = h + rest_height(asset, R) + 0.003
            r = reserve
        taken.append((xy, r))
        placements.append(Placement(asset, kind, make_T(R, [xy[0], xy[1], z]), role))
    return placements, props


def rest_along(asset: ObjectAsset, R: np.ndarray, n: np.ndarray) -> float:
    """Offset of the origin along ``n`` so the lowest point along ``n`` touches the plane."""
    return float(-((asset.hull_vertices @ R.T) @ n).min())


def _prop_colour(rng) -> tuple[float, float, float, float]:
    c = rng.uniform(0.2, 0.9, 3)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


# --------------------------------------------------------------------------------------------
# Viewpoints


def reachable(eye: np.ndarray, reach_m: float = MH12_REACH_M) -> bool:
    """Camera position within the arm's reach (distance from the shoulder) and above the table."""
    return bool(np.linalg.norm(eye - np.array([0.0, 0.0, SHOULDER_Z])) < reach_m and eye[2] > 0.12)


def sample_viewpoint(rng: np.random.Generator, target: np.ndarray, *, dist=(0.4, 0.75), elev_deg=(25.0, 85.0),
                     azim_deg=(-180.0, 180.0), roll_deg: float = 25.0, jitter_m: float = 0.04,
                     reach_m: float = MH12_REACH_M) -> np.ndarray:
    """``T_cam2world`` looking at ``target`` (+ jitter) from a random reachable direction."""
    target = np.asarray(target, float)
    for _ in range(100):
        d = rng.uniform(*dist)
        el = np.radians(rng.uniform(*elev_deg))
        az = np.radians(rng.uniform(*azim_deg))
        look = target + rng.uniform(-jitter_m, jitter_m, 3) * np.array([1, 1, 0.5])
        eye = look + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        if reachable(eye, reach_m):
            break
    T = look_at(eye, look)
    roll = np.radians(rng.uniform(-roll_deg, roll_deg))
    return T @ make_T(rotvec_to_R([0.0, 0.0, roll]), [0.0, 0.0, 0.0])


def reference_viewpoint(rng: np.random.Generator, target: np.ndarray) -> np.ndarray:
    """A typical robot-manipulation reference view: oblique (elevation 40-60 deg), 0.45-0.55 m,
    approaching from the robot's side (like the paper's 50th-120th template range), small roll."""
    return sample_viewpoint(rng, target, dist=(0.45, 0.55), elev_deg=(40.0, 60.0), azim_deg=(150.0, 210.0),
                            roll_deg=8.0, jitter_m=0.0)


# --------------------------------------------------------------------------------------------
# Lights and textures


def sample_light(rng: np.random.Generator) -> Light:
    az = rng.uniform(0, 2 * np.pi)
    el = np.radians(rng.uniform(35.0, 85.0))
    d = (np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el))
    tint = 1.0 - rng.uniform(0.0, 0.15, 3)
    return Light(direction=tuple(map(float, d)), color=tuple(map(float, tint)), distance=float(rng.uniform(2, 4)),
                 ambient=float(rng.uniform(0.4, 0.7)), diffuse=float(rng.uniform(0.3, 0.7)),
                 specular=float(rng.uniform(0.0, 0.3)), shadow=False)


def table_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A random procedural table-top texture (wood stripes, speckle, checker or plain), RGB uint8."""
    kind = int(rng.integers(4))
    base = rng.uniform(60, 220, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    if kind == 0:  # wood-like stripes
        f = rng.uniform(0.05, 0.2)
        v = 0.5 + 0.5 * np.sin(f * xx + 3.0 * np.sin(0.02 * yy + rng.uniform(0, 6)))
        img = base[None, None] * (0.75 + 0.25 * v[..., None])
    elif kind == 1:  # speckle
        n = rng.random((size // 8, size // 8))
        import cv2

        v = cv2.resize(n, (size, size), interpolation=cv2.INTER_CUBIC)
        img = base[None, None] * (0.7 + 0.3 * v[..., None])
    elif kind == 2:  # checker
        k = int(rng.integers(4, 16))
        v = ((xx // (size // k) + yy // (size // k)) % 2)
        other = rng.uniform(60, 220, 3)
        img = np.where(v[..., None] > 0, base[None, None], other[None, None])
    else:
        img = np.broadcast_to(base, (size, size, 3)).copy()
    img = img + rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)
