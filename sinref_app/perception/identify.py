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

The similarity of a pair is ``shape * min(1, colour ** colour_power + w_texture * texture)`` in [0, 1]. The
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
    """Weights and thresholds of :func:`identify` (chosen on the frames of the bench set's first
    5 queries per object: proposal-level identification 66 % with a linear mix of colour and
    texture and a lenient size check, 87 % with the sharper colour power and the size intervals)."""

    colour_power: float = 4.0  # sharpens the Bhattacharyya coefficient: 0.9 -> 0.66, 0.7 -> 0.24
    w_texture: float = 0.3  # texture adds to the colour term (it fires for a fifth of true pairs only)
    texture_half: float = 6.0  # verified SIFT matches for a texture score of 0.5
    sift_ratio: float = 0.8
    # below: "not in view" (= a colour agreement of 0.63 alone). Tuned with small_sigma on seed 7 (the
    # bench preset's first 5 queries per object) and 30 non-planar grasp-trial frames (seed 2027):
    # 0.13 / 0.35 gave 76.1 % / 81.7 % identified, 0.97 / 0.37 false finds per frame; 0.16 / 0.5
    # 77.2 % / 84.5 %, 0.94 / 0.37 (colour power 3: +2 points at +0.1-0.2 false finds per frame)
    min_similarity: float = 0.16
    # the same for a piece of a split component (InstanceProposal.piece): the prop under a part is
    # such a piece and resembles some reference a little (a blue block, the blue hole puncher).
    # Seed 7 / trial frames 2027 / 2026: 0.16 gave 77.2 / 83.1 / 54.5 % found with 0.94 / 0.37 /
    # 0.65 false finds per frame, 0.21 the same found with 0.81 / 0.33 / 0.65, 0.25 loses one on 2026
    min_similarity_piece: float = 0.21
    too_big_tol: float = 1.1  # proposal extent allowed beyond the box diagonal (noise, flying pixels)
    small_sigma: float = 0.5  # log-units fall-off below the box's size (occlusion is legal)
    big_sigma: float = 0.15  # and above it


@dataclass
class ReferenceSignature:
    """What identification keeps of a reference: colour histogram, SIFT descriptors, box."""

    name: str
    hist: np.ndarray
    descriptors: np.ndarray | None  # (N, 128) float32 SIFT, None without keypoints
    keypoints_xy: np.ndarray  # (N, 2) their pixel positions in the reference image
    box_sorted_m: np.ndarray  # box side lengths, largest first (metres)
    diag_m: float
    extent_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the reference view's extents


def _hsv(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 HSV (hue over 0-255) of the lightly blurred image (one per frame)."""
    import cv2

    img = cv2.GaussianBlur(np.ascontiguousarray(rgb, dtype=np.uint8), (3, 3), 0)
    return cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL)


def colour_histogram(rgb: np.ndarray, mask: np.ndarray, *, hsv: np.ndarray | None = None) -> np.ndarray:
    """Normalised hue-saturation histogram of the masked pixels plus grey/black bins (sums to 1).

    ``hsv``: :func:`_hsv` of ``rgb`` when the caller has it (many masks of one frame)."""
    m = np.asarray(mask, bool)
    if not np.any(m):
        return np.zeros(HUE_BINS * SAT_BINS + GREY_BINS + 1)
    hsv = (_hsv(rgb) if hsv is None else hsv)[m].astype(np.float64)
    h, s, v = hsv[:, 0] / 256.0, hsv[:, 1] / 255.0, hsv[:, 2] / 255.0
    dark = v < DARK_VALUE
    grey = ~dark & (s < GREY_SAT)
    col = ~dark & ~grey
    hb = np.minimum((h[col] * HUE_BINS).astype(int), HUE_BINS - 1)
    sb = np.minimum(((s[col] - GREY_SAT) / (1 - GREY_SAT) * SAT_BINS).astype(int), SAT_BINS - 1)
    out = np.zeros(HUE_BINS * SAT_BINS + GREY_BINS + 1)
    out[: HUE_BINS * SAT_BINS] = np.bincount(hb * SAT_BINS + sb, minlength=HUE_BINS * SAT_BINS)
    gb = np.minimum(((v[grey] - DARK_VALUE) / (1 - DARK_VALUE) * GREY_BINS).astype(int), GREY_BINS - 1)
    out[HUE_BINS * SAT_BINS: HUE_BINS * SAT_BINS + GREY_BINS] = np.bincount(gb, minlength=GREY_BINS)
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
    """SIFT keypoint positions (N, 2) (x, y pixels of ``rgb``) and descriptors (N, 128) inside ``mask``.

    Detection runs on the mask's bounding box plus a margin only (the pyramid of the whole frame
    costs more than the matching), so keypoints near that crop's border may differ slightly from
    a full-frame detection."""
    import cv2

    gray = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    x0 = y0 = 0
    m = None
    if mask is not None:
        mb = np.asarray(mask, bool)
        ys, xs = np.nonzero(mb)
        if len(xs) == 0:
            return np.zeros((0, 2)), None
        pad = 24  # several descriptor radii: keypoints at the mask's edge see their surroundings
        y0, x0 = max(int(ys.min()) - pad, 0), max(int(xs.min()) - pad, 0)
        y1, x1 = min(int(ys.max()) + pad + 1, gray.shape[0]), min(int(xs.max()) + pad + 1, gray.shape[1])
        gray = np.ascontiguousarray(gray[y0:y1, x0:x1])
        m = cv2.dilate(mb[y0:y1, x0:x1].astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    kps, desc = _sift().detectAndCompute(gray, m)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2)), None
    return np.array([k.pt for k in kps], dtype=np.float64) + [x0, y0], desc.astype(np.float32)


def reference_signature(ref: ReferenceRecord) -> ReferenceSignature:
    """The signature of one reference record (computed once per reference)."""
    mask = np.asarray(ref.mask, bool)
    xy, desc = sift_descriptors(ref.rgb, mask)
    box = np.sort(np.asarray(ref.box_size_m, dtype=np.float64))[::-1]
    try:
        P = ref.cloud_cam().points
        ext = _extent(P)
    except Exception:  # noqa: BLE001 - a reference without depth still identifies by colour
        ext = np.zeros(3)
    return ReferenceSignature(ref.name, colour_histogram(ref.rgb, mask), desc, xy, box, float(np.linalg.norm(box)), ext)


def _interval_score(x: float, lo: float, hi: float, lo_sigma: float, hi_sigma: float) -> float:
    """1 inside [lo, hi], falling off as a Gaussian of log(x / bound) outside it."""
    x = max(x, 1e-4)
    if x < lo:
        return float(np.exp(-np.log(x / lo) ** 2 / (2 * lo_sigma**2)))
    if x > hi:
        return float(np.exp(-np.log(x / hi) ** 2 / (2 * hi_sigma**2)))
    return 1.0


def shape_factor(extent_m: np.ndarray, sig: ReferenceSignature, cfg: IdentifyConfig) -> float:
    """In [0, 1]: how well a proposal's extents fit the annotated box (1 = fits).

    A view of a box shows its largest extent between the box's middle side (seen end-on) and its
    diagonal, the second extent between its smallest side and its largest face's diagonal;
    occlusion makes a proposal smaller (a soft fall-off, ``lo_sigma`` in log units), nothing
    makes it larger (a steep one: the robot's arm, two objects merged, another thing).
    """
    e = np.asarray(extent_m, dtype=np.float64)
    b = sig.box_sorted_m
    face_diag = float(np.hypot(b[0], b[1]))
    return (_interval_score(e[0], b[1], cfg.too_big_tol * sig.diag_m, cfg.small_sigma, cfg.big_sigma)
            * _interval_score(e[1], b[2], cfg.too_big_tol * face_diag, cfg.small_sigma, cfg.big_sigma))


def texture_matches(sig: ReferenceSignature, q_xy: np.ndarray, q_desc: np.ndarray | None,
                    proposals: list[InstanceProposal], ratio: float) -> np.ndarray:
    """(n_proposals,) geometrically consistent SIFT matches from the reference into each proposal.

    Lowe's ratio test against every query keypoint of the frame (so a match must be distinctive
    in the whole scene), then per proposal the inliers of a RANSAC affine map between the
    reference and query positions (threshold 4 % of the proposal's size, at least 3 px): random
    descriptor matches, which grow with a proposal's size, do not line up, a face seen again does
    (an affine map is a fair local model of one face under a moderate change of view).
    """
    import cv2

    out = np.zeros(len(proposals))
    if sig.descriptors is None or q_desc is None or len(q_desc) < 2 or len(sig.descriptors) < 3:
        return out
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(sig.descriptors, q_desc, k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(pairs) < 3:
        return out
    ri = np.array([a for a, _ in pairs])
    qi = np.array([b for _, b in pairs])
    src = sig.keypoints_xy[ri].astype(np.float32)
    dst = q_xy[qi].astype(np.float32)
    xy = np.round(q_xy[qi]).astype(int)
    for j, p in enumerate(proposals):
        H, W = p.mask.shape
        inside = p.mask[np.clip(xy[:, 1], 0, H - 1), np.clip(xy[:, 0], 0, W - 1)]
        n = int(inside.sum())
        if n < 3:
            continue
        thr = max(3.0, 0.04 * float(np.hypot(p.bbox[2], p.bbox[3])))
        A, inl = cv2.estimateAffine2D(src[inside], dst[inside], method=cv2.RANSAC, ransacReprojThreshold=thr,
                                      maxIters=500, confidence=0.99)
        if A is None or inl is None:
            continue
        k = int(inl.sum())
        out[j] = float(k) if k >= 4 else 0.0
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
    hsv = _hsv(rgb)
    hists = []
    for p in proposals:  # on each candidate's box: a frame-sized boolean index per candidate adds up
        x, y, w, h = p.bbox
        hists.append(colour_histogram(rgb[y:y + h, x:x + w], p.mask[y:y + h, x:x + w], hsv=hsv[y:y + h, x:x + w]))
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
    S = shape * np.minimum(1.0, colour**cfg.colour_power + cfg.w_texture * texture)
    return S, {"colour": colour, "texture": texture, "shape": shape}


def assign(names: list[str], S: np.ndarray, min_similarity: float | np.ndarray,
           atoms: list[frozenset] | None = None) -> list[Identification]:
    """One-to-one assignment of references (rows) to proposals (columns) maximising the summed
    similarity above ``min_similarity`` (a number, or one per proposal); a reference left over or
    below it is "not in view".

    ``atoms[j]``: the pieces of the frame proposal ``j`` is made of (overlapping alternatives, see
    :class:`~sinref_app.perception.proposals.ProposalConfig`); two references never get
    proposals that share a piece: of two such pairs the weaker one is ruled out and the
    assignment solved again.
    """
    from scipy.optimize import linear_sum_assignment

    out: dict[str, Identification] = {}
    if S.size:
        thr = np.broadcast_to(np.asarray(min_similarity, dtype=np.float64), (S.shape[1],))
        gain = np.maximum(S - thr[None, :], 0.0)  # an assignment below the threshold gains nothing
        for _ in range(4 * S.size + 1):
            rows, cols = linear_sum_assignment(-gain)
            pairs = sorted(((float(S[i, j]), int(i), int(j)) for i, j in zip(rows, cols)), reverse=True)
            clash = None
            if atoms is not None:
                used: set = set()
                for s, i, j in pairs:
                    if s < thr[j]:
                        continue
                    if atoms[j] & used:
                        clash = (i, j)
                        break
                    used |= atoms[j]
            if clash is None:
                break
            gain[clash] = 0.0
            S = S.copy()
            S[clash] = min(S[clash], np.nextafter(thr[clash[1]], 0.0))  # ruled out for this reference
        for s, i, j in pairs:
            if s >= thr[j]:
                out[names[i]] = Identification(names[i], j, s)
            else:
                out[names[i]] = Identification(names[i], None, s, f"not in view (best match {s:.2f} < {thr[j]:.2f})")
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
    atoms = [p.atoms or frozenset([("own", j)]) for j, p in enumerate(proposals)]
    thr = np.array([cfg.min_similarity_piece if p.piece else cfg.min_similarity for p in proposals])
    return assign([s.name for s in sigs], S, thr, atoms), S
