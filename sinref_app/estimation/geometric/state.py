"""What the geometric backend prepares once per reference and once per query.

Both are built by keyword in :mod:`.backend`; the query state also caches the feature and SIFT
matches (computed on first use by the seeds, ICP and the score) and collects the candidates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sinref_app.estimation.appearance import ReferenceTexture
from sinref_app.estimation.features import PreparedCloud
from sinref_app.estimation.geometric.records import Candidate
from sinref_app.estimation.keypoints import Keypoints3D, match_keypoints
from sinref_app.estimation.scoring import PoseScore, QueryImage, ReferenceHull
from sinref_app.estimation.support_plane import Plane


def even_indices(n: int, at_most: int = 100) -> np.ndarray:
    """At most ``at_most`` evenly spread indices into ``n`` items (the coarse scores' subsample)."""
    return np.linspace(0, n - 1, min(n, at_most)).astype(int)


@dataclass
class ReferenceState:
    """The focalised reference, object frame, metres."""

    cloud: PreparedCloud  # downsampled points, normals, colours, features (object frame)
    keypoints: Keypoints3D  # SIFT keypoints lifted to 3-D (object frame)
    d: float  # object size: the annotated box diagonal, metres
    voxel: float  # downsampling voxel, metres
    R_ref: np.ndarray  # reference camera rotation (object -> reference camera)
    centroid_obj: np.ndarray  # centroid of ``cloud.points``
    flips: list[np.ndarray]  # 4x4 T_obj2obj 180-degree turns tried in round 2 (GeometricConfig.flip_axes)
    hull: ReferenceHull | None = None  # where the reference view and the box allow the object to be
    box_center: np.ndarray = field(default_factory=lambda: np.zeros(3))  # annotated box, object frame, metres
    box_half: np.ndarray = field(default_factory=lambda: np.zeros(3))  # its half extents, metres
    up_obj: np.ndarray | None = None  # reference support-plane normal in the object frame
    origin_height: float = 0.0  # object origin above the reference support plane, metres
    texture: ReferenceTexture | None = None  # reference pixels for the dense appearance check
    feature_tree: object = None  # scipy cKDTree over cloud.features, built on first use (not stored)

    @property
    def sub_index(self) -> np.ndarray:
        """Indices of at most 100 evenly picked reference points for the batched coarse scores."""
        return even_indices(len(self.cloud.points))


@dataclass
class QueryState:
    """The query, camera frame, metres, and what the global alignment found for it."""

    cloud: PreparedCloud  # downsampled points, normals, colours, features (camera frame)
    keypoints: Keypoints3D  # SIFT keypoints lifted to 3-D (camera frame)
    image: QueryImage  # depth, mask, colour and intrinsics the score checks against
    plane: Plane | None = None  # the support plane under the object, camera frame
    tree: object = None  # scipy cKDTree over cloud.points
    rgb_blur: np.ndarray | None = None  # blurred query image in [0, 1] for the appearance check
    feature_pairs: tuple[np.ndarray, np.ndarray] | None = None  # cache of :func:`feature_pairs`
    keypoint_matches: tuple[np.ndarray, np.ndarray] | None = None  # cache of :func:`keypoint_matches`
    best: np.ndarray | None = None  # T_obj2cam the global alignment chose
    best_score: PoseScore | None = None  # its score
    candidates: list[Candidate] = field(default_factory=list)  # refined candidates of all rounds, best rank first
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage of the global alignment

    @property
    def hypotheses(self) -> list[tuple[str, float]]:
        """(seed name, rank) of the refined candidates, best first (diagnostics)."""
        return [(c.name, c.rank) for c in self.candidates]

    @property
    def points_cam(self) -> np.ndarray:
        """The downsampled camera-frame query points the loop solves the pose for."""
        return self.cloud.points

    @property
    def sub_points(self) -> np.ndarray:
        """At most 100 evenly picked query points (camera frame) for the batched coarse scores."""
        return self.cloud.points[even_indices(len(self.cloud.points))]


def feature_pairs(ref: ReferenceState, q: QueryState) -> tuple[np.ndarray, np.ndarray]:
    """(mutual, all) index pairs (ref, query) of nearest neighbours in feature space (cached per query)."""
    if q.feature_pairs is None:
        from scipy.spatial import cKDTree

        fr, fq = ref.cloud.features, q.cloud.features
        _, r2q = cKDTree(fq).query(fr, k=1)
        if ref.feature_tree is None:  # the reference side of the matching: once per reference, not per query
            ref.feature_tree = cKDTree(fr)
        _, q2r = ref.feature_tree.query(fq, k=1)
        fwd = np.stack([np.arange(len(fr)), r2q], axis=1)
        bwd = np.stack([q2r, np.arange(len(fq))], axis=1)
        mutual = fwd[q2r[r2q] == np.arange(len(fr))]
        q.feature_pairs = (mutual, np.unique(np.concatenate([fwd, bwd]), axis=0))
    return q.feature_pairs


def keypoint_matches(ref: ReferenceState, q: QueryState) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test SIFT matches as two (M, 3) point arrays: reference (object frame, metres) and
    query (camera frame, metres); matched once per query, used by the RANSAC seed, ICP and every score."""
    if q.keypoint_matches is None:
        pairs = match_keypoints(ref.keypoints, q.keypoints, min_separation_m=ref.voxel)
        q.keypoint_matches = (ref.keypoints.points[pairs[:, 0]], q.keypoints.points[pairs[:, 1]])
    return q.keypoint_matches
