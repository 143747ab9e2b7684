"""Scene fusion (issue 36, "see around things"): two ray-cast views of a known scene fused; a part
hidden behind a block in the first view is proposed from the fusion and a view that sees it is chosen."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.fusion import SceneFusion, best_view_of, fused_parts, visible_fraction
from sinref_app.geometry.transforms import look_at

K = CameraIntrinsics(280.0, 280.0, 159.5, 119.5, 320, 240)
BLOCK = (np.array([0.45, -0.08, 0.0]), np.array([0.55, 0.08, 0.20]))  # a tall block
PART = (np.array([0.58, -0.02, 0.0]), np.array([0.62, 0.02, 0.04]))  # a small part right behind it


def render_depth(T_cam2base: np.ndarray, boxes) -> np.ndarray:
    """Depth (m) of a table (z = 0, |x|, |y| < 1 m) and axis-aligned boxes, ray-cast per pixel."""
    v, u = np.mgrid[0:K.height, 0:K.width]
    d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    R, o = T_cam2base[:3, :3], T_cam2base[:3, 3]
    d = d_cam @ R.T  # ray directions in the base frame, unit camera depth per step
    t_best = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_tab = -o[2] / d[:, 2]
        hit = (t_tab > 0) & (np.abs(o[0] + t_tab * d[:, 0]) < 1) & (np.abs(o[1] + t_tab * d[:, 1]) < 1)
        t_best[hit] = t_tab[hit]
        for lo, hi in boxes:
            t1, t2 = (lo - o) / d, (hi - o) / d
            tn, tf = np.nanmax(np.minimum(t1, t2), axis=1), np.nanmin(np.maximum(t1, t2), axis=1)
            h = (tn <= tf) & (tn > 0)
            t_best[h] = np.minimum(t_best[h], tn[h])
    t_best[~np.isfinite(t_best)] = 0.0
    return t_best.reshape(K.height, K.width)  # t is the camera depth: d_cam has z = 1


def part_points(lo, hi, n=2000, seed=0) -> np.ndarray:
    """Points on the visible faces (not the bottom) of a box."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(lo, hi, (n, 3))
    face = rng.integers(0, 5, n)
    for i, (ax, val) in enumerate([(0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1]), (2, hi[2])]):
        P[face == i, ax] = val
    return P


@pytest.fixture(scope="module")
def views():
    T1 = look_at([0.20, 0.0, 0.30], [0.55, 0.0, 0.05])  # from in front of the block: the part is behind it
    T2 = look_at([0.90, 0.05, 0.35], [0.60, 0.0, 0.02])  # from the other side
    rgb = np.full((K.height, K.width, 3), 128, np.uint8)
    return [(rgb, render_depth(T, [BLOCK, PART]), T) for T in (T1, T2)]


def test_the_first_view_does_not_see_the_part(views):
    _, depth1, T1 = views[0]
    _, depth2, T2 = views[1]
    P = part_points(*PART)
    assert visible_fraction(P, depth1, K, T1) < 0.05
    assert visible_fraction(P, depth2, K, T2) > 0.3


def test_fused_views_propose_the_hidden_part(views):
    fusion = SceneFusion()
    fusion.integrate(*views[0][:2], K, views[0][2])
    only_first = fused_parts(fusion.points_base())
    assert not any(np.linalg.norm(p.centroid[:2] - [0.60, 0.0]) < 0.02 for p in only_first)
    fusion.integrate(*views[1][:2], K, views[1][2])
    parts = fused_parts(fusion.points_base())
    near = [p for p in parts if np.linalg.norm(p.centroid[:2] - [0.60, 0.0]) < 0.02]
    # the block and the part touch nowhere (2.5 cm apart): the part is its own cluster
    assert len(near) == 1
    part = near[0]
    assert part.extent[2] == pytest.approx(0.04, abs=0.012)
    # proposed from the fusion: the find view saw (almost) none of it
    assert visible_fraction(part.points_base, views[0][1], K, views[0][2]) < 0.1
    # and the view chosen to look at it is not the side where the block hides it
    T = best_view_of(part, fusion.points_base(), lambda T: True, K=K)
    assert T is not None
    assert visible_fraction(part.points_base, render_depth(T, [BLOCK, PART]), K, T) > 0.3
    assert T[0, 3] > 0.55  # from behind the part, not through the block


def test_fusion_refuses_mismatched_frames():
    with pytest.raises(ValueError):
        SceneFusion().integrate(np.zeros((10, 10, 3), np.uint8), np.zeros((12, 10)), K, np.eye(4))


def test_a_part_that_went_away_is_carved_from_the_fusion():
    T = look_at([0.30, 0.0, 0.35], [0.60, 0.0, 0.02])
    rgb = np.full((K.height, K.width, 3), 128, np.uint8)
    fusion = SceneFusion()
    fusion.integrate(rgb, render_depth(T, [PART]), K, T)
    assert any(np.linalg.norm(p.centroid[:2] - [0.60, 0.0]) < 0.02 for p in fused_parts(fusion.points_base()))
    T2 = look_at([0.85, 0.1, 0.40], [0.60, 0.0, 0.02])
    fusion.integrate(rgb, render_depth(T2, []), K, T2)  # the part was picked: the new view sees the table there
    assert not any(np.linalg.norm(p.centroid[:2] - [0.60, 0.0]) < 0.02 for p in fused_parts(fusion.points_base()))
    assert fusion.frames == 2
