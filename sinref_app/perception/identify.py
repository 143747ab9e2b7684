"""Which proposal is which onboarded object, from one reference view each (no CAD, no ground truth).

The single-reference analogue of CNOS' template matching: each reference record (its masked RGB-D
view) is compared with each class-agnostic proposal (:mod:`sinref_app.perception.proposals`) by

- **colour**: a hue-saturation histogram of the masked pixels (grey pixels, whose hue is
  meaningless, in a few value bins of their own), compared by the Bhattacharyya coefficient; hue
  and saturation do not change when the light gets brighter or dimmer;
- **texture**: SIFT matches (Lowe's ratio test) between the reference's masked image and the
  query keypoints inside the proposal, as a saturating count;
- **shape**: the proposal's metric extents (camera-frame points, principal axes) against the
  annotated box: a proposal larger than the box's diagonal is another thing (the robot's arm, two
  objects merged), one far smaller than the box's smallest side is a fragment.

The similarity of a pair is ``shape * (w_colour * colour + w_texture * texture)`` in [0, 1]. The
one-to-one assignment maximises the summed similarity (Hungarian,
:func:`scipy.optimize.linear_sum_assignment`); a reference whose assigned similarity is below
``min_similarity`` is "not in view".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sinref_app.io.reference import ReferenceRecord
from sinref_app.perception.proposals import InstanceProposal, _extent

HUE_BINS = 18
SAT_BINS = 4
GREY_BINS = 4
GREY_SAT = 0.18  # saturation below which a pixel counts as grey (hue undefined)
DARK_VALUE = 0.12  # value below which a pixel counts as black (hue and saturation undefined)


@dataclass(frozen=True)
class IdentifyConfig:
    """Weights and thresholds of :func:`identify`."""

    w_colour: float = 0.6
    w_texture: float = 0.4
    texture_half: float = 8.0  # SIFT matches for a texture score of 0.5
    sift_ratio: float = 0.8
    min_similarity: float = 0.35  # below: "not in view"
    too_big_tol: float = 1.15  # proposal extent allowed beyond the box diagonal (noise, flying pixels)


@dataclass
class ReferenceSignature:
    """What identification keeps of a reference: colour histogram, SIFT descriptors, box."""

    name: str
    hist: np.ndarray
    descriptors: np.ndarray | None  # (N, 128) float32 SIFT, None without keypoints
    box_sorted_m: np.ndarray  # box side lengths, largest first (metres)
    diag_m: float
    extent_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the reference view's extents


def colour_histogram(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Normalised hue-saturation histogram of the masked pixels plus grey/black bins (sums to 1)."""
    import cv2

    m = np.asarray(mask, bool)
    if not np.any(m):
        return np.zeros(HUE_BINS * SAT_BINS + GREY_BINS + 1)
    img = cv2.GaussianBlur(np.ascontiguousarray(rgb, dtype=np.uint8), (3, 3), 0)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL)[m].astype(np.float64)
    h, s, v = hsv[:, 0] / 256.0, hsv[:, 1] / 255.0, hsv[:, 2] / 255.0
    dark = v < DARK_VALUE
    grey = ~dark & (s < GREY_SAT)
    col = ~dark & ~grey
    hb = np.minimum((h[col] * HUE_BINS).astype(int), HUE_BINS - 1)
    sb = np.minimum(((s[col] - GREY_SAT) / (1 - GREY_SAT) * SAT_BINS).astype(int), SAT_BINS - 1)
    out = np.zeros(HUE_BINS * SAT_BINS + GREY_BINS + 1)
    np.add.at(out, hb * SAT_BINS + sb, 1.0)
    gb = np.minimum(((v[grey] - DARK_VALUE) / (1 - DARK_VALUE) * GREY_BINS).astype(int), GREY_BINS - 1)
    np.add.at(out, HUE_BINS * SAT_BINS + gb, 1.0)
    out[-1] = dark.sum()
    # neighbouring hue bins share a little (hue shifts under coloured light, bins are hard edges)
    hs = out[: HUE_BINS * SAT_BINS].reshape(HUE_BINS, SAT_BINS)
    hs = 0.6 * hs + 0.2 * np.roll(hs, 1, axis=0) + 0.2 * np.roll(hs, -1, axis=0)
    out[: HUE_BINS * SAT_BINS] = hs.ravel()
    return out / max(out.sum(), 1e-12)


def bhattacharyya(p: np.ndarray, q: np.ndarray) -> float:
    """Bhattacharyya coefficient of two normalised histograms, in [0, 1] (1 = identical)."""
    return float(np.sum(np.sqrt(np.asarray(p) * np.asarray(q))))


def _sift():
    import cv2

    return cv2.SIFT_create(nfeatures=1500, contrastThreshold=0.02)


def sift_descriptors(rgb: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """SIFT keypoint positions (N, 2) (x, y pixels) and descriptors (N, 128) inside ``mask``."""
    import cv2

    gray = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    m = None if mask is None else (np.asarray(mask, bool).astype(np.uint8) * 255)
    if m is not None:
        m = cv2.dilate(m, np.ones((5, 5), np.uint8))
    kps, desc = _sift().detectAndCompute(gray, m)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2)), None
    return np.array([k.pt for k in kps], dtype=np.float64), desc.astype(np.float32)


def reference_signature(ref: ReferenceRecord) -> ReferenceSignature:
    """The signature of one reference record (computed once per reference)."""
    mask = np.asarray(ref.mask, bool)
    _, desc = sift_descriptors(ref.rgb, mask)
    box = np.sort(np.asarray(ref.box_size_m, dtype=np.float64))[::-1]
    try:
        P = ref.cloud_cam().points
        ext = _extent(P)
    except Exception:  # noqa: BLE001 - a reference without depth still identifies by colour
        ext = np.zeros(3)
    return ReferenceSignature(ref.name, colour_histogram(ref.rgb, mask), desc, box, float(np.linalg.norm(box)), ext)


def shape_factor(extent_m: np.ndarray, sig: ReferenceSignature, cfg: IdentifyConfig) -> float:
    """In [0, 1]: how well a proposal's extents fit the annotated box (1 = fits, 0 = far too big)."""
    e = np.asarray(extent_m, dtype=np.float64)
    d = sig.diag_m
    over = max(0.0, e[0] - cfg.too_big_tol * d) / (0.15 * d)
    # the middle extent of a partial view is at most the box's longest side (seen diagonally: the
    # diagonal of its largest face)
    face_diag = float(np.hypot(sig.box_sorted_m[0], sig.box_sorted_m[1]))
    over2 = max(0.0, e[1] - cfg.too_big_tol * face_diag) / (0.15 * face_diag)
    big = float(np.exp(-(over + over2)))
    # a fragment: smaller than half the box's smallest side; mildly penalised (occlusion is legal)
    small = float(np.clip(e[0] / max(0.5 * sig.box_sorted_m[-1], 1e-3), 0.0, 1.0))
    return big * (0.6 + 0.4 * small)


def texture_matches(sig: ReferenceSignature, q_xy: np.ndarray, q_desc: np.ndarray | None,
                    proposals: list[InstanceProposal], ratio: float) -> np.ndarray:
    """(n_proposals,) count of ratio-test SIFT matches from the reference into each proposal."""
    import cv2

    out = np.zeros(len(proposals))
    if sig.descriptors is None or q_desc is None or len(q_desc) < 2 or len(sig.descriptors) < 1:
        return out
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(sig.descriptors, q_desc, k=2)
    good = [m[0].trainIdx for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not good:
        return out
    xy = np.round(q_xy[np.array(good)]).astype(int)
    for j, p in enumerate(proposals):
        H, W = p.mask.shape
        x = np.clip(xy[:, 0], 0, W - 1)
        y = np.clip(xy[:, 1], 0, H - 1)
        out[j] = float(p.mask[y, x].sum())
    return out


@dataclass(frozen=True)
class Identification:
    """One reference's answer: the proposal index (None = not in view), the similarity, why."""

    name: str
    proposal: int | None
    similarity: float
    reason: str = ""


def similarity_matrix(sigs: list[ReferenceSignature], proposals: list[InstanceProposal], rgb: np.ndarray,
                      cfg: IdentifyConfig | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(n_refs, n_proposals) similarities in [0, 1] and their parts (``colour``, ``texture``, ``shape``)."""
    cfg = cfg or IdentifyConfig()
    R, P = len(sigs), len(proposals)
    colour = np.zeros((R, P))
    texture = np.zeros((R, P))
    shape = np.zeros((R, P))
    if R == 0 or P == 0:
        return np.zeros((R, P)), {"colour": colour, "texture": texture, "shape": shape}
    hists = [colour_histogram(rgb, p.mask) for p in proposals]
    union = np.zeros(proposals[0].mask.shape, bool)
    for p in proposals:
        union |= p.mask
    q_xy, q_desc = sift_descriptors(rgb, union)
    for i, s in enumerate(sigs):
        n = texture_matches(s, q_xy, q_desc, proposals, cfg.sift_ratio)
        texture[i] = n / (n + cfg.texture_half)
        for j, p in enumerate(proposals):
            colour[i, j] = bhattacharyya(s.hist, hists[j])
            shape[i, j] = shape_factor(p.extent_m, s, cfg)
    S = shape * (cfg.w_colour * colour + cfg.w_texture * texture)
    return S, {"colour": colour, "texture": texture, "shape": shape}


def assign(names: list[str], S: np.ndarray, min_similarity: float) -> list[Identification]:
    """One-to-one assignment of references (rows) to proposals (columns) maximising the summed
    similarity; a reference left over or below ``min_similarity`` is "not in view"."""
    from scipy.optimize import linear_sum_assignment

    out: dict[str, Identification] = {}
    if S.size:
        rows, cols = linear_sum_assignment(-S)
        for i, j in zip(rows, cols):
            s = float(S[i, j])
            if s >= min_similarity:
                out[names[i]] = Identification(names[i], int(j), s)
            else:
                out[names[i]] = Identification(names[i], None, s, f"not in view (best match {s:.2f} < {min_similarity:.2f})")
    for n in names:
        if n not in out:
            why = "not in view (no object candidate in the frame)" if S.shape[1] == 0 else "not in view (every candidate went to another object)"
            out[n] = Identification(n, None, 0.0, why)
    return [out[n] for n in names]


def identify(sigs: list[ReferenceSignature], proposals: list[InstanceProposal], rgb: np.ndarray,
             cfg: IdentifyConfig | None = None) -> tuple[list[Identification], np.ndarray]:
    """Identify every reference among the proposals; returns (answers in ``sigs`` order, similarity matrix)."""
    cfg = cfg or IdentifyConfig()
    S, _ = similarity_matrix(sigs, proposals, rgb, cfg)
    return assign([s.name for s in sigs], S, cfg.min_similarity), S
