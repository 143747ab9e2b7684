"""Class-agnostic instance proposals from one RGB-D frame (no CAD model, no ground truth).

Pipeline, all in the query camera frame (metres) and pixel grid:

1. **Support plane**: a deterministic RANSAC plane through a subsample of the valid depth
   (:func:`sinref_app.estimation.support_plane.ransac_plane`, refit by SVD); the dominant plane of
   a table-top scene is the table. Its normal is turned towards the camera.
2. **Object pixels**: valid depth at least ``min_height_m`` above the plane and at most
   ``max_height_m`` (points "far beyond the table": the gripper's fingers close to the lens, the
   room behind) and not closer to the camera than ``min_range_m``; pixels whose foot on the plane
   lies far outside the table's inliers (the floor beside the table, other furniture) are dropped.
3. **Clustering**: connected components of the object pixels in the image after cutting the
   pixel grid where neighbouring depths jump (a depth edge: one object in front of another) or
   where the surface folds inwards (a concave crease: two objects touching side by side), the
   jump threshold scaled with the pixel footprint at that depth.
4. **Clean-up**: cut pixels are given back to the adjacent component, holes closed where the depth
   is missing (dark or shiny print; not where it shows the table through a handle), components
   below ``min_points`` valid points dropped.

Colour is used where depth alone cannot tell two touching objects apart: a component larger than
any onboarded object (``colour_split_above_m``) whose pixels fall into two well separated colour
groups that are also spatially separate is split (:func:`_split_by_colour`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sinref_app.errors import InvalidDepthError
from sinref_app.estimation.support_plane import Plane, _plane_towards_camera
from sinref_app.geometry.camera import CameraIntrinsics, check_depth_valid


@dataclass(frozen=True)
class InstanceProposal:
    """One class-agnostic object candidate.

    ``mask``: bool (H, W); ``bbox``: (x, y, w, h) in pixels; ``n_points``: pixels with valid depth
    in the mask; ``centroid_cam``: mean of those points in the camera frame (metres);
    ``extent_m``: robust (2-98 %) extents of the points along their principal axes, largest first
    (metres); ``score``: in [0, 1], how complete the proposal looks (1 = well inside the image and
    resting on the support plane).
    """

    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    n_points: int
    centroid_cam: np.ndarray
    extent_m: np.ndarray
    score: float
    #: the pieces of the frame's partition this candidate is made of; two candidates that share a
    #: piece cannot both be objects (identification assigns non-overlapping ones). Empty: its own.
    atoms: frozenset = frozenset()
    #: a piece of a component that was split (support, colour or plain region): the prop under a
    #: part is such a piece, which is why identification asks more of these
    piece: bool = False


@dataclass(frozen=True)
class ProposalConfig:
    """Thresholds of :func:`propose_instances` (metres unless said otherwise)."""

    min_height_m: float = 0.006  # above the table: depth noise of an L515 at 0.5-1.2 m is ~1-3 mm
    max_height_m: float = 0.40  # taller than any graspable part: gripper, arm, room
    min_range_m: float = 0.10  # closer to the lens: the robot's own fingers
    plane_dist_m: float = 0.006  # RANSAC inlier distance for the table
    behind_m: float = 0.03  # points this far behind a plane hypothesis count against it
    table_margin_m: float = 0.30  # how far outside the table's inlier hull an object may stand
    jump_px: float = 6.0  # a depth edge: a jump larger than this many pixel footprints ...
    jump_min_m: float = 0.006  # ... and at least this much
    crease_deg: float = 60.0  # a concave fold sharper than this between neighbours cuts
    normal_step_px: int = 3  # normals from central differences over this many pixels ...
    smooth_px: int = 3  # ... of the depth box-filtered over this window (0 = raw)
    min_points_frac: float = 2.5e-4  # smallest proposal, as a fraction of the image's pixels
    min_points_abs: int = 40
    fragment_frac: float = 0.25  # a component below this share of a neighbour's area ...
    fragment_px_frac: float = 2.5e-3  # ... and below this share of the image joins it when the depth is continuous
    #: components larger than this (largest robust extent, metres) are split by colour; None = never.
    #: A single object in two colours (a bottle and its cap) must not be cut, so :func:`find_objects`
    #: sets it from the largest onboarded object only.
    colour_split_above_m: float | None = None
    max_proposals: int = 30
    #: overlapping alternatives (None = the partition only): unions of up to ``union_max_atoms``
    #: pieces that meet along continuous depth (an object cut at its own crease: the LM cat's neck,
    #: a drill's handle) when the union's largest extent stays below this (metres), and both colour
    #: halves of a component (a part standing on a prop of another colour) beside the whole.
    #: Identification picks among them; :func:`find_objects` sets it from the onboarded boxes when
    #: it is None (0 keeps the partition there too).
    alternatives_max_m: float | None = None
    union_max_atoms: int = 3
    max_alternatives: int = 30


def _object_pixels(depth: np.ndarray, xyz: np.ndarray, plane: Plane, cfg: ProposalConfig, table_inliers: np.ndarray) -> np.ndarray:
    """Bool (H, W): valid depth above the table, below ``max_height_m``, over the table."""
    valid = depth > 0
    h = xyz @ plane.normal - plane.offset
    m = valid & (h > cfg.min_height_m) & (h < cfg.max_height_m) & (depth > cfg.min_range_m)
    if not np.any(m) or len(table_inliers) < 50:
        return m
    # the table's extent: inlier feet in 2-D plane coordinates, a bounding box of robust percentiles
    n = plane.normal
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    ta = table_inliers @ a
    tb = table_inliers @ b
    lo_a, hi_a = np.percentile(ta, [0.5, 99.5])
    lo_b, hi_b = np.percentile(tb, [0.5, 99.5])
    pa = xyz @ a
    pb = xyz @ b
    mg = cfg.table_margin_m
    over = (pa > lo_a - mg) & (pa < hi_a + mg) & (pb > lo_b - mg) & (pb < hi_b + mg)
    return m & over


def fit_table_plane(depth: np.ndarray, xyz: np.ndarray, cfg: ProposalConfig) -> tuple[Plane, np.ndarray]:
    """The table: the plane hypothesis with the most inliers less the points well behind it
    (normal towards the camera), refit by SVD; and a subsample of its inliers.

    Counting the points behind a plane keeps a large box face that fills the view from winning:
    the table and everything on it lie behind that face, while behind the table lies nothing but
    the floor beyond its edge.
    """
    v, u = np.nonzero(depth > 0)
    if len(u) < 200:
        raise InvalidDepthError(f"query depth has only {len(u)} valid pixels; too few to find the table")
    sel = np.linspace(0, len(u) - 1, min(len(u), 4000)).astype(int)
    P = xyz[v[sel], u[sel]]
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(P), size=(400, 3))
    N = np.cross(P[idx[:, 1]] - P[idx[:, 0]], P[idx[:, 2]] - P[idx[:, 0]])
    norm = np.linalg.norm(N, axis=1)
    ok = norm > 1e-12
    if not np.any(ok):
        raise InvalidDepthError("query depth holds no plane (every sample collinear); cannot find the table")
    N = N[ok] / norm[ok, None]
    off = np.einsum("ij,ij->i", N, P[idx[ok, 0]])
    flip = off > 0  # normal towards the camera at the origin: n . 0 - off > 0
    N[flip] *= -1
    off[flip] *= -1
    h = P @ N.T - off  # (n_points, n_hyp) heights above each plane
    inl = (np.abs(h) < cfg.plane_dist_m).sum(axis=0)
    behind = (h < -cfg.behind_m).sum(axis=0)
    best = int(np.argmax(inl - behind))
    mask = np.abs(h[:, best]) < cfg.plane_dist_m
    c = P[mask].mean(axis=0)
    n = np.linalg.svd(P[mask] - c, full_matrices=False)[2][-1]
    plane = _plane_towards_camera(n, float(n @ c), float(mask.mean()))
    inliers = P[np.abs(P @ plane.normal - plane.offset) < cfg.plane_dist_m]
    return plane, inliers


def _cut_edges(depth: np.ndarray, xyz: np.ndarray, fx: float, cfg: ProposalConfig) -> np.ndarray:
    """Bool (H, W): pixels on a depth edge or a concave crease towards a 4-neighbour."""
    H, W = depth.shape
    cut = np.zeros((H, W), bool)
    thr = np.maximum(cfg.jump_min_m, cfg.jump_px * depth / fx)  # pixel footprint at that depth
    for axis in (0, 1):
        d0 = depth
        d1 = np.roll(depth, -1, axis=axis)
        jump = (np.abs(d1 - d0) > thr) & (d0 > 0) & (d1 > 0)
        if axis == 0:
            jump[-1, :] = False
        else:
            jump[:, -1] = False
        cut |= jump
        cut |= np.roll(jump, 1, axis=axis)
    # concave creases: normals from central differences; a fold where neighbouring normals turn
    # towards each other (surface bends away from the camera in the middle: a valley)
    N = _normals(_smoothed_xyz(xyz, depth, cfg.smooth_px), depth, cfg.normal_step_px)
    cos_t = np.cos(np.radians(cfg.crease_deg))
    for axis in (0, 1):
        s = cfg.normal_step_px
        Na = np.roll(N, s, axis=axis)
        Nb = np.roll(N, -s, axis=axis)
        Pa = np.roll(xyz, s, axis=axis)
        Pb = np.roll(xyz, -s, axis=axis)
        bend = np.einsum("hwc,hwc->hw", Na, Nb) < cos_t
        # concave: the normal at a turns towards b (n_a . (p_b - p_a) > 0)
        concave = np.einsum("hwc,hwc->hw", Na, Pb - Pa) > 0.0
        concave &= np.einsum("hwc,hwc->hw", Nb, Pa - Pb) > 0.0
        ok = (np.roll(depth, s, axis=axis) > 0) & (np.roll(depth, -s, axis=axis) > 0)
        crease = bend & concave & ok
        if axis == 0:
            crease[:s, :] = crease[-s:, :] = False
        else:
            crease[:, :s] = crease[:, -s:] = False
        cut |= crease
    return cut


def _smoothed_xyz(xyz: np.ndarray, depth: np.ndarray, k: int) -> np.ndarray:
    """xyz box-filtered over a k x k window of valid pixels (depth noise makes 2-pixel normals
    point anywhere); unchanged for k < 2."""
    import cv2

    if k < 2:
        return xyz
    valid = (depth > 0).astype(np.float32)
    w = cv2.blur(valid, (k, k))
    out = np.empty_like(xyz)
    for c in range(3):
        out[..., c] = cv2.blur((xyz[..., c] * valid).astype(np.float32), (k, k)) / np.maximum(w, 1e-6)
    out[depth <= 0] = 0.0
    return out


def _normals(xyz: np.ndarray, depth: np.ndarray, step: int = 2) -> np.ndarray:
    """(H, W, 3) unit normals towards the camera from central differences (zero where undefined)."""
    dx = np.roll(xyz, -step, axis=1) - np.roll(xyz, step, axis=1)
    dy = np.roll(xyz, -step, axis=0) - np.roll(xyz, step, axis=0)
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=2, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    flip = np.einsum("hwc,hwc->hw", n, xyz) > 0  # towards the camera at the origin
    n[flip] *= -1
    return n


def _extent(P: np.ndarray) -> np.ndarray:
    """Robust extents (2-98 %) along the principal axes, largest first (metres)."""
    if len(P) < 3:
        return np.zeros(3)
    Q = P[np.linspace(0, len(P) - 1, min(len(P), 3000)).astype(int)]
    c = Q - np.median(Q, axis=0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    s = c @ Vt.T
    lo, hi = np.percentile(s, [2.0, 98.0], axis=0)
    return np.sort(hi - lo)[::-1]


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Close small gaps and fill enclosed holes of a bool mask."""
    import cv2

    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return m > 0
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    crop = np.pad(m[y0:y1, x0:x1], 1)
    flood = crop.copy()
    ff = np.zeros((crop.shape[0] + 2, crop.shape[1] + 2), np.uint8)
    cv2.floodFill(flood, ff, (0, 0), 1)
    holes = (flood == 0)
    crop = crop | holes.astype(np.uint8)
    out = np.zeros_like(m)
    out[y0:y1, x0:x1] = crop[1:-1, 1:-1]
    return out > 0


def _split_by_colour(mask: np.ndarray, rgb: np.ndarray, min_px: int) -> list[np.ndarray]:
    """Split a component into two if its pixels form two clearly different colour groups that are
    also spatially separate (two touching objects at the same height); else return it whole.

    Chromaticity (r, g normalised by intensity) is used, so a shadow or a highlight on one object
    is not a second object. The split must leave two spatially coherent halves (each mostly one
    connected piece), otherwise a printed label is not cut out of its box.
    """
    import cv2

    ys, xs = np.nonzero(mask)
    if len(xs) < 4 * min_px:
        return [mask]
    c = rgb[ys, xs].astype(np.float64) + 1.0
    chrom = c[:, :2] / c.sum(axis=1, keepdims=True)
    chrom = np.column_stack([chrom, 0.35 * c.sum(axis=1) / 765.0])
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 1e-4)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(chrom.astype(np.float32), 2, None, crit, 2, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    sep = np.linalg.norm(centres[0] - centres[1])
    spread = np.sqrt(np.mean(np.sum((chrom - centres[labels]) ** 2, axis=1)))
    if sep < 0.08 or sep < 2.5 * spread:
        return [mask]
    parts = []
    for k in (0, 1):
        m = np.zeros_like(mask, dtype=np.uint8)
        m[ys[labels == k], xs[labels == k]] = 1
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=4)
        if n < 2:
            return [mask]
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = stats[big, cv2.CC_STAT_AREA]
        if area < min_px or area < 0.8 * (labels == k).sum():
            return [mask]  # scattered colour (a print), not an object
        parts.append(lab == big)
    # give each pixel of the original mask to the nearer part
    import cv2 as _cv2

    d0 = _cv2.distanceTransform((~parts[0]).astype(np.uint8), _cv2.DIST_L2, 3)
    d1 = _cv2.distanceTransform((~parts[1]).astype(np.uint8), _cv2.DIST_L2, 3)
    a = mask & (d0 <= d1)
    b = mask & (d1 < d0)
    return [a, b]


def _split_plain_region(mask: np.ndarray, rgb: np.ndarray, min_px: int, *, k: int = 3) -> list[np.ndarray]:
    """Split off a plain-coloured region (a painted block or wedge under a printed part): one of
    ``k`` chromaticity clusters that is tight, far from the rest's colours and one coherent piece,
    as is the rest; else return the mask whole. Unlike :func:`_split_by_colour` the other side may
    hold many colours (a printed can on a blue block)."""
    import cv2

    ys, xs = np.nonzero(mask)
    if len(xs) < 4 * min_px:
        return [mask]
    c = rgb[ys, xs].astype(np.float64) + 1.0
    chrom = c[:, :2] / c.sum(axis=1, keepdims=True)  # no brightness: a block's lit and shaded faces are one paint
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 1e-4)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(chrom.astype(np.float32), k, None, crit, 2, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    best = None
    for j in range(k):
        inside = labels == j
        n_in = int(inside.sum())
        if n_in < min_px or len(labels) - n_in < min_px:
            continue
        spread = float(np.sqrt(np.mean(np.sum((chrom[inside] - centres[j]) ** 2, axis=1))))
        # the nearest of the rest's pixels in colour: a plain region has no look-alike pixels beyond it
        d_rest = np.linalg.norm(chrom[~inside] - centres[j], axis=1)
        if np.percentile(d_rest, 10) < max(0.05, 3.0 * spread):
            continue
        if best is None or spread < best[1]:
            best = (j, spread)
    if best is None:
        return [mask]
    parts = []
    for sel in (labels == best[0], labels != best[0]):
        m = np.zeros(mask.shape, np.uint8)
        m[ys[sel], xs[sel]] = 1
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=4)
        if n < 2:
            return [mask]
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[big, cv2.CC_STAT_AREA] < max(min_px, 0.7 * sel.sum()):
            return [mask]
        parts.append(lab == big)
    d0 = cv2.distanceTransform((~parts[0]).astype(np.uint8), cv2.DIST_L2, 3)
    d1 = cv2.distanceTransform((~parts[1]).astype(np.uint8), cv2.DIST_L2, 3)
    return [mask & (d0 <= d1), mask & (d1 < d0)]


def _split_by_support(mask: np.ndarray, xyz: np.ndarray, min_px: int) -> list[np.ndarray]:
    """:func:`_support_split` on the mask's bounding box (the pieces are returned full size)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [mask]
    sl = (slice(int(ys.min()), int(ys.max()) + 1), slice(int(xs.min()), int(xs.max()) + 1))
    pieces = _support_split(mask[sl], xyz[sl], min_px)
    if len(pieces) == 1:
        return [mask]
    out = []
    for piece in pieces:
        full = np.zeros_like(mask)
        full[sl] = piece
        out.append(full)
    return out


def _support_split(mask: np.ndarray, xyz: np.ndarray, min_px: int, *, inlier_m: float = 0.004,
                      above_m: float = 0.008, min_plane_frac: float = 0.15, planes: int = 3,
                      hypotheses: int = 200) -> list[np.ndarray]:
    """Split a component into the part resting on a planar face and the rest (a part standing on
    a block, lying on a wedge, leaning on a box); else return it whole.

    The component's dominant planes (a deterministic sequential RANSAC, ``inlier_m``; each must
    hold at least ``min_plane_frac`` of the points) are tried in turn: the points more than
    ``above_m`` in front of one (towards the camera) that form one piece are the part. A convex
    object has nothing in front of its own faces, so a box alone is not cut; a concave one may be,
    which is why the caller keeps the whole as a candidate too. Several planes, because the largest
    one can be a side the part shares with its block (a box flush with the block's front).
    """
    import cv2

    valid = mask & (xyz[..., 2] > 0)
    ys, xs = np.nonzero(valid)
    if len(xs) < 4 * min_px:
        return [mask]
    sel = np.linspace(0, len(xs) - 1, min(len(xs), 2000)).astype(int)
    P = xyz[ys[sel], xs[sel]].astype(np.float64)
    left = np.ones(len(P), bool)
    rng = np.random.default_rng(0)
    total = int(mask.sum())
    for _ in range(planes):
        Pl = P[left]
        if len(Pl) < min_plane_frac * len(P) or len(Pl) < 3:
            break
        idx = rng.integers(0, len(Pl), size=(hypotheses, 3))
        N = np.cross(Pl[idx[:, 1]] - Pl[idx[:, 0]], Pl[idx[:, 2]] - Pl[idx[:, 0]])
        norm = np.linalg.norm(N, axis=1)
        ok = norm > 1e-12
        if not np.any(ok):
            break
        N = N[ok] / norm[ok, None]
        off = np.einsum("ij,ij->i", N, Pl[idx[ok, 0]])
        inl = (np.abs(Pl @ N.T - off) < inlier_m).sum(axis=0)
        best = int(np.argmax(inl))
        if inl[best] < min_plane_frac * len(P):
            break
        Q = Pl[np.abs(Pl @ N[best] - off[best]) < inlier_m]
        c = Q.mean(axis=0)
        n = np.linalg.svd(Q - c, full_matrices=False)[2][-1]
        if n @ c > 0:  # towards the camera at the origin
            n = -n
        left &= np.abs(P @ n - float(n @ c)) >= inlier_m
        h = xyz[ys, xs] @ n - float(n @ c)
        above = np.zeros(mask.shape, np.uint8)
        above[ys[h > above_m], xs[h > above_m]] = 1
        above = cv2.morphologyEx(above, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        k, lab, stats, _ = cv2.connectedComponentsWithStats(above, connectivity=4)
        if k < 2:
            continue
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = int(stats[big, cv2.CC_STAT_AREA])
        if area < min_px or area < 0.08 * total or area > 0.75 * total:
            continue
        part = lab == big
        rest = mask & ~part
        if rest.sum() >= min_px:
            return [part, rest]
    return [mask]


def propose_instances(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    *,
    config: ProposalConfig | None = None,
    plane: Plane | None = None,
) -> list[InstanceProposal]:
    """Object candidates in one RGB-D frame, most complete first (see the module docstring).

    ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) metres (0 = no measurement); ``plane``: a known
    support plane in the camera frame (else fitted). Raises :class:`InvalidDepthError` for depth
    without valid pixels and :class:`IntrinsicsError` for images that do not fit the intrinsics.
    """
    import cv2

    cfg = config or ProposalConfig()
    intrinsics.check_image(rgb, "query rgb")
    intrinsics.check_image(depth_m, "query depth")
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    depth[depth < 0] = 0.0
    check_depth_valid(depth, "query depth")
    H, W = depth.shape
    v, u = np.indices(depth.shape, dtype=np.float64)
    xyz = np.stack([(u - intrinsics.cx) * depth / intrinsics.fx, (v - intrinsics.cy) * depth / intrinsics.fy, depth], axis=-1)
    del u, v
    if plane is None:
        plane, inliers = fit_table_plane(depth, xyz, cfg)
    else:
        flat = xyz[depth > 0]
        inliers = flat[np.abs(flat @ plane.normal - plane.offset) < cfg.plane_dist_m][::7]
    obj_full = _object_pixels(depth, xyz, plane, cfg, inliers)
    if not np.any(obj_full):
        return []
    # everything below runs on the crop around the object pixels (often a fraction of the frame)
    ys, xs = np.nonzero(obj_full)
    pad = 8
    y0, y1 = max(int(ys.min()) - pad, 0), min(int(ys.max()) + pad + 1, H)
    x0, x1 = max(int(xs.min()) - pad, 0), min(int(xs.max()) + pad + 1, W)
    obj = obj_full[y0:y1, x0:x1]
    d_c = depth[y0:y1, x0:x1]
    xyz_c = xyz[y0:y1, x0:x1]
    rgb_c = np.asarray(rgb)[y0:y1, x0:x1]
    cut = _cut_edges(d_c.astype(np.float32), xyz_c.astype(np.float32), intrinsics.fx, cfg)
    core = (obj & ~cut).astype(np.uint8)
    n_lab, lab = cv2.connectedComponents(core, connectivity=4)
    min_px = max(cfg.min_points_abs, int(cfg.min_points_frac * H * W))
    # cut pixels (and object pixels in tiny pieces) join the adjacent component with the closest depth
    counts = np.bincount(lab.ravel(), minlength=n_lab)
    small = counts < max(8, min_px // 8)
    small[0] = True
    lab[small[lab]] = 0
    lab = _grow_labels(lab, obj, d_c, intrinsics.fx, cfg)
    lab = _merge_fragments(lab, d_c, intrinsics.fx, cfg, min_px)
    from scipy import ndimage

    masks: list[np.ndarray] = []
    is_piece: list[bool] = []
    areas = np.bincount(lab.ravel())
    alt = cfg.alternatives_max_m is not None and cfg.alternatives_max_m > 0  # 0: the partition only
    for k, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None or areas[k] < min_px:
            continue
        m = np.zeros(lab.shape, bool)
        m[sl] = lab[sl] == k
        big = cfg.colour_split_above_m is not None and _extent(xyz_c[m & (d_c > 0)])[0] > cfg.colour_split_above_m
        # with alternatives the whole stays a candidate (a union of its pieces), so a split costs
        # nothing: a part resting on a prop's face first, else two colours
        pieces = _split_by_support(m, xyz_c, min_px) if alt else [m]
        if len(pieces) == 1 and (big or alt):
            pieces = _split_by_colour(m, rgb_c, min_px)
        if len(pieces) == 1 and alt:
            pieces = _split_plain_region(m, rgb_c, min_px)
        masks += pieces
        is_piece += [len(pieces) > 1] * len(pieces)
    unclaimed = (d_c <= 0) | (obj & (lab == 0))  # no depth, or an object pixel no component took
    frame = (H, W, y0, y1, x0, x1)
    proposals = [replace(p, piece=is_piece[i]) for i, m in enumerate(masks)
                 if (p := _make_proposal(m, frozenset([i]), unclaimed, d_c, xyz_c, frame, min_px)) is not None]
    proposals.sort(key=lambda p: (-p.score, -p.n_points))
    proposals = proposals[: cfg.max_proposals]
    if alt and len(masks) > 1:
        proposals += _alternatives(masks, d_c, xyz_c, cfg, unclaimed, frame, min_px)
    return proposals


def _make_proposal(m: np.ndarray, atoms: frozenset, unclaimed: np.ndarray, d_c: np.ndarray, xyz_c: np.ndarray,
                   frame: tuple, min_px: int) -> InstanceProposal | None:
    """One candidate from its crop mask (holes closed where no depth shows something else)."""
    H, W, y0, y1, x0, x1 = frame
    # work on the mask's box (+4 px for the 5x5 closing): the same result, a fraction of the pixels
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return None
    sy0, sx0 = max(int(ys.min()) - 4, 0), max(int(xs.min()) - 4, 0)
    sy1, sx1 = min(int(ys.max()) + 5, m.shape[0]), min(int(xs.max()) + 5, m.shape[1])
    sub = (slice(sy0, sy1), slice(sx0, sx1))
    # close gaps and holes only where the depth does not show something else: the table seen
    # through a handle is not part of the can (its points would be metres of "object")
    ms = m[sub] | (_fill_holes(m[sub]) & unclaimed[sub])
    valid = ms & (d_c[sub] > 0)
    n = int(valid.sum())
    if n < min_px:
        return None
    P = xyz_c[sub][valid]
    my, mx = np.nonzero(ms)
    my, mx = my + sy0 + y0, mx + sx0 + x0  # frame pixels
    bx0, by0, bx1, by1 = int(mx.min()), int(my.min()), int(mx.max()), int(my.max())
    # pixels on the image border: the object probably continues outside the view
    on_border = int((my <= 1).sum() + (my >= H - 2).sum() + (mx <= 1).sum() + (mx >= W - 2).sum())
    score = float(np.clip(1.0 - 0.5 * on_border / max(1.0, np.sqrt(len(my))), 0.0, 1.0))
    full = np.zeros((H, W), bool)
    full[y0 + sy0:y0 + sy1, x0 + sx0:x0 + sx1] = ms
    return InstanceProposal(full, (bx0, by0, bx1 - bx0 + 1, by1 - by0 + 1), n, P.mean(axis=0), _extent(P), score, atoms)


def _atom_adjacency(masks: list[np.ndarray], xyz: np.ndarray, max_gap_m: float = 0.015, max_px: int = 3,
                    min_contact_px: int = 4) -> set[tuple[int, int]]:
    """Pairs (i < j) of pieces with at least ``min_contact_px`` pixel pairs at most ``max_px``
    apart along a row or column and at most ``max_gap_m`` apart in 3-D: pieces that touch (a
    crease or a colour boundary cut them) or nearly so (a band of mixed pixels between an animal's
    head and its body), not an object and the thing behind it."""
    lab = np.zeros(xyz.shape[:2], np.int32)
    for i, m in enumerate(masks, start=1):
        lab[m] = i
    valid = xyz[..., 2] > 0
    counts: dict[tuple[int, int], int] = {}
    for s in range(1, max_px + 1):
        for a, b, pa, pb, va, vb in ((lab[:, :-s], lab[:, s:], xyz[:, :-s], xyz[:, s:], valid[:, :-s], valid[:, s:]),
                                     (lab[:-s, :], lab[s:, :], xyz[:-s, :], xyz[s:, :], valid[:-s, :], valid[s:, :])):
            touch = (a > 0) & (b > 0) & (a != b) & va & vb
            if not np.any(touch):
                continue
            near = np.linalg.norm(pa[touch] - pb[touch], axis=1) < max_gap_m
            lo = np.minimum(a[touch], b[touch])[near] - 1
            hi = np.maximum(a[touch], b[touch])[near] - 1
            if len(lo) == 0:
                continue
            for key, c in zip(*np.unique(np.stack([lo, hi], axis=1), axis=0, return_counts=True)):
                k = (int(key[0]), int(key[1]))
                counts[k] = counts.get(k, 0) + int(c)
    return {k for k, c in counts.items() if c >= min_contact_px}


def _alternatives(masks: list[np.ndarray], d_c: np.ndarray, xyz_c: np.ndarray, cfg: ProposalConfig,
                  unclaimed: np.ndarray, frame: tuple, min_px: int) -> list[InstanceProposal]:
    """Unions of 2..``union_max_atoms`` pieces connected along continuous depth whose largest
    extent stays within ``alternatives_max_m`` (smaller unions first, at most ``max_alternatives``)."""
    edges = _atom_adjacency(masks, xyz_c)
    if not edges:
        return []
    nbrs: dict[int, set[int]] = {}
    for i, j in edges:
        nbrs.setdefault(i, set()).add(j)
        nbrs.setdefault(j, set()).add(i)
    level = [frozenset(e) for e in sorted(edges)]
    seen: set[frozenset] = set(level)
    out: list[InstanceProposal] = []
    for size in range(2, cfg.union_max_atoms + 1):
        kept = []
        for atoms in level:
            m = np.zeros(d_c.shape, bool)
            for i in atoms:
                m |= masks[i]
            if _extent(xyz_c[m & (d_c > 0)])[0] > cfg.alternatives_max_m:
                continue  # larger than any onboarded object: no larger union is either
            kept.append(atoms)
            p = _make_proposal(m, atoms, unclaimed, d_c, xyz_c, frame, min_px)
            if p is not None:
                out.append(p)
            if len(out) >= cfg.max_alternatives:
                return out
        if size == cfg.union_max_atoms:
            break
        level = []
        for atoms in kept:
            for i in atoms:
                for j in nbrs.get(i, ()):
                    grown = atoms | {j}
                    if j not in atoms and grown not in seen:
                        seen.add(grown)
                        level.append(grown)
        level.sort(key=sorted)
    return out


def _grow_labels(lab: np.ndarray, obj: np.ndarray, depth: np.ndarray, fx: float, cfg: ProposalConfig,
                 max_px: float = 6.0) -> np.ndarray:
    """Give unlabelled object pixels (the pixels removed as edges, small fragments) the label of
    the nearest labelled pixel within ``max_px`` (a distance transform that carries labels) when
    their depth continues that pixel's: a crease pixel joins its object, the far side of a depth
    edge (mixed pixels, the table or the object behind) does not."""
    import cv2

    lab = lab.copy()
    todo = obj & (lab == 0)
    if not np.any(todo) or not np.any(lab > 0):
        return lab
    unlabelled = (lab == 0).astype(np.uint8)
    dist, idx = cv2.distanceTransformWithLabels(unlabelled, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    # DIST_LABEL_PIXEL numbers the zero pixels (here: the labelled ones) 1.. in raster order
    lut = np.concatenate([[0], lab[unlabelled == 0]])
    lut_z = np.concatenate([[0.0], depth[unlabelled == 0]])
    thr = np.maximum(cfg.jump_min_m, cfg.jump_px * depth / fx) * (1.0 + dist)
    grow = todo & (dist <= max_px) & (np.abs(depth - lut_z[idx]) < thr)
    lab[grow] = lut[idx[grow]]
    return lab


def _merge_fragments(lab: np.ndarray, depth: np.ndarray, fx: float, cfg: ProposalConfig, min_px: int) -> np.ndarray:
    """Join small components to the neighbour they touch along continuous depth (an ear cut off a
    toy by a crease, a thin part below the height threshold); the smallest first, repeatedly.

    Two objects that touch are both large, so only a fragment (under ``fragment_frac`` of the
    neighbour's area and ``fragment_px_frac`` of the image) is ever joined.
    """
    import cv2

    lab = lab.copy()
    H, W = lab.shape
    limit_px = cfg.fragment_px_frac * H * W
    kernel = np.ones((3, 3), np.uint8)
    from scipy import ndimage

    for _ in range(50):
        areas = np.bincount(lab.ravel())
        order = [k for k in np.argsort(areas) if k > 0 and 0 < areas[k] < limit_px]
        slices = ndimage.find_objects(lab)
        merged = False
        for k in order:
            sy, sx = slices[k - 1]
            y0, y1 = max(sy.start - 2, 0), min(sy.stop + 2, H)
            x0, x1 = max(sx.start - 2, 0), min(sx.stop + 2, W)
            L = lab[y0:y1, x0:x1]
            D = depth[y0:y1, x0:x1]
            mk = (L == k).astype(np.uint8)
            ring = (cv2.dilate(mk, kernel, iterations=2) > 0) & (mk == 0) & (L > 0)
            if not np.any(ring):
                continue
            nbrs, counts = np.unique(L[ring], return_counts=True)
            best, best_count = 0, 0
            for j, c in zip(nbrs, counts):
                if areas[k] > cfg.fragment_frac * areas[j] or c <= best_count:
                    continue
                near_j = ring & (L == j)
                near_k = (cv2.dilate((L == j).astype(np.uint8), kernel, iterations=2) > 0) & (mk > 0)
                dj, dk = D[near_j], D[near_k]
                dj, dk = dj[dj > 0], dk[dk > 0]
                if len(dj) == 0 or len(dk) == 0:
                    continue
                z = float(np.median(dk))
                if abs(float(np.median(dj)) - z) < 3 * max(cfg.jump_min_m, cfg.jump_px * z / fx):
                    best, best_count = int(j), int(c)
            if best:
                lab[lab == k] = best
                merged = True
                break
        if not merged:
            break
    return lab


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (0 when both are empty)."""
    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 0.0
