"""Parameters of the geometric estimator and its module-level tuning constants.

Why each value is what it is (the tuning-set measurements that chose it) is recorded in
``docs/geometric-tuning.md``; the comments here only say what each one does.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the refinement's pose replaces the global alignment's unless that one scores or ranks more than
#: this much higher (the loop's WSVD made the fit worse); see docs/geometric-tuning.md
REFINE_KEEP_MARGIN = 0.05
GRID_P2P_WEIGHT = 1.0  # point-to-point weight of the grid's translation steps (plane term = 1)
GRID_ICP_STEPS = 3  # translation-only ICP steps that place each grid rotation
GRID_ICP_STRIDE = 4  # every how many of the (at most 100) scored reference points take part in those steps


@dataclass(frozen=True)
class GeometricConfig:
    """Parameters of the geometric estimator (sizes are fractions of the object size ``d``).

    Tuning history of the defaults: ``docs/geometric-tuning.md``."""

    iterations: int = 3  # loop iterations: 1 global alignment + refinements
    voxels_per_diameter: float = 22.0  # downsampling voxel = d / this
    color_feature_weight: float = 0.6  # weight of the colour part of the FPFH features
    ransac_hypotheses: int = 3000  # RANSAC hypotheses of each FPFH seed
    use_keypoints: bool = True  # SIFT matches: a RANSAC seed, ICP anchors and a score term
    use_affine_views: bool = True  # ASIFT-style simulated views of the reference for the SIFT matches
    keypoint_ransac_hypotheses: int = 500  # RANSAC hypotheses of the SIFT seed
    keypoint_score_weight: float = 1.0  # weight of the SIFT matches a pose agrees with in its score (0 = off)
    keypoint_score_full: int = 8  # agreeing SIFT matches at which the score's keypoint term saturates
    keep_sift_seed: bool = True  # refine the SIFT seed even if the cheap pre-score ranks it out
    use_support_plane: bool = True  # resting-pose seeds on the query's support plane
    n_yaw: int = 16  # yaw samples of the reference-face-down resting seeds
    box_rest_yaw: int = 24  # yaw samples of each box face resting on the query plane (0 = off)
    box_rest_keep: int = 12  # box-face resting hypotheses kept (the best of each face, then the best by the cheap score)
    box_rest_support_prior: float = 0.3  # support pseudo-count (share of reference points) of that cheap score
    box_rest_per_face: int = 1  # at least this many of the kept box hypotheses per box face (0 = best overall only)
    box_rest_protect: bool = True  # box resting seeds skip the cheap pre-score cut (like the SIFT seed)
    box_face_keep: int = 12  # box hypotheses behind the query's seen face (a box off the table; 0 = off)
    try_flips: bool = True  # the second round tries the 180-degree turns of the best few
    # the second round's 180-degree turns: "box" about the annotated box's axes through its centre,
    # "principal" about the reference cloud's principal axes through its centroid, "both"
    flip_axes: str = "box"
    n_flip_seeds: int = 2  # best candidates whose turns and small rotations the second round tries
    n_refine: int = 5  # best candidates of the first round refined again in the second
    perturb_deg: float = 20.0  # angle of the second round's small rotations about the box axes
    ransac_restarts: int = 2  # FPFH RANSAC restarts (each with and without the mutual filter)
    score_color_sigma: float = 0.06  # chromaticity difference scale of the colour agreement
    max_seeds: int = 20  # refine only the best seeds by the cheap score (0 = all)
    n_grid: int = 600  # rotations of the exhaustive grid search (0 = off)
    use_hull: bool = True  # check query points against the reference view's free space and the box
    use_appearance: bool = True  # dense photometric check (:mod:`sinref_app.estimation.appearance`)
    grid_keep: int = 16  # best grid rotations kept as seeds
    icp_max_iteration: int = 15  # ICP iterations of the final polish (the rounds before run a third)
    icp_solver: str = "plane"  # "plane": Gauss-Newton point-to-plane; "foot": Procrustes onto tangent-plane feet
    icp_point_weight: float = 0.1  # point-to-point share of the plane solver (conditions flat views)
    icp_keypoint_weight: float = 5.0  # weight of each agreeing SIFT match in the plane solver (0 = off)
    icp_tolerance: float = 3e-4  # ICP stops when |dt| (m) + |dR| (Frobenius) falls below this
    erode_px: int = 2  # mask erosion (pixels) before the points are read
    min_query_points: int = 30  # fewer query points with depth: no estimate
    min_score: float = 0.0  # a best pose scoring below this: no estimate
    seed: int = 0  # RANSAC random seed (same input, same pose)
    threads: int = 2  # worker threads of the rotation-grid search (1 = in the calling thread)
    max_candidates: int = 32  # refined candidates returned in ``PoseEstimate.details["candidates"]``

    def __post_init__(self) -> None:
        if self.flip_axes not in ("principal", "box", "both"):
            raise ValueError(f"flip_axes must be 'principal', 'box' or 'both', got {self.flip_axes!r}")
        if self.icp_solver not in ("plane", "foot"):
            raise ValueError(f"icp_solver must be 'plane' or 'foot', got {self.icp_solver!r}")
        if self.threads < 1:
            raise ValueError(f"threads must be at least 1, got {self.threads}")
