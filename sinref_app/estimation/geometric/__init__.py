"""The geometric single-reference estimator: a classical backend of the SinRef loop.

Iteration 1 (global alignment) refines and scores seeds (:mod:`.seeds`) from
  (1) colour-augmented FPFH matching + deterministic 3-point RANSAC, with and without the mutual
      filter (two restarts),
  (2) SIFT matches between the reference (plus simulated affine views of it, as ASIFT) and the
      query image, lifted to 3-D + 3-point RANSAC,
  (3) the reference rotation placed at the query centroid (the "same orientation" prior),
  (4) resting-pose hypotheses: the object on the query's support plane with the reference's
      face down, yaw sampled (:mod:`sinref_app.estimation.support_plane`),
  (5) an exhaustive near-uniform rotation grid, ranked by a vectorised score, best few kept;
  (6) box resting poses: the annotated box on each of its faces on the query plane, yaw sampled,
      the best of each face and the best few overall by a score that rewards poses the data
      cannot contradict, slid on the plane (the object turned onto a side or upside down, where
      the query shows what the reference never saw); they stay candidates unrefined too, since
      ICP drags them where nothing overlaps;
  (7) the same box poses behind the query's seen face (the dominant plane of the object's own
      points) instead of on the table: a box stacked, leaning or with no table in view;
each seed is refined by visibility-aware robust point-to-plane ICP (:mod:`.icp`, agreeing SIFT
matches as anchors) and scored render-free (:meth:`GeometricBackend.score`) against the query's
depth, mask (silhouette) and colour, the query's points against the reference view's free space
and the annotated box (:mod:`sinref_app.estimation.scoring`), the SIFT matches the pose maps onto
each other (the print tells a box from its flip), and the reference's pixels against the query
image where the pose shows them (:mod:`sinref_app.estimation.appearance`). A second round refines
the best few plus their 180-degree turns about the annotated box's axes and small rotations
(boxes, cans: geometry cannot tell, appearance and the silhouette can); a final polish at a
tighter distance picks the pose (:mod:`.backend`). Iterations 2..T (refine): point-to-plane soft
correspondences, solved by the loop's weighted SVD. :mod:`.estimator` wraps it all.

Modules: :mod:`.config` (parameters; their tuning history in ``docs/geometric-tuning.md``),
:mod:`.state` (prepared reference and query), :mod:`.seeds`, :mod:`.icp`, :mod:`.backend`,
:mod:`.records` (candidates), :mod:`.estimator`.
"""

from sinref_app.estimation.geometric.backend import GeometricBackend
from sinref_app.estimation.geometric.config import REFINE_KEEP_MARGIN, GeometricConfig
from sinref_app.estimation.geometric.estimator import GeometricEstimator
from sinref_app.estimation.geometric.records import Candidate, Seed, SeedKind, candidate_records
from sinref_app.estimation.geometric.seeds import box_flips, perturbations, principal_flips
from sinref_app.estimation.geometric.state import QueryState, ReferenceState

__all__ = [
    "Candidate", "GeometricBackend", "GeometricConfig", "GeometricEstimator", "QueryState", "REFINE_KEEP_MARGIN",
    "ReferenceState", "Seed", "SeedKind", "box_flips", "candidate_records", "perturbations", "principal_flips",
]
