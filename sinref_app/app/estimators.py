"""The estimator registry. It lives in the app layer because it builds the learned network as well
as the classical estimators, so neither ``estimation`` nor ``model`` needs to import the other.

Estimators by name: ``geometric`` (default); the baselines ``centroid``, ``o3d-ransac``,
``o3d-ransac-tuned`` and ``asift-icp`` (see :mod:`sinref_app.estimation.baselines`); the learned
``sinref`` / ``hybrid`` from :mod:`sinref_app.model` (imported lazily: torch loads only if used)."""

from __future__ import annotations

from sinref_app.errors import EstimationError
from sinref_app.estimation.interface import PoseEstimator

DEFAULT_ESTIMATOR = "geometric"
CLASSICAL = ("geometric", "centroid", "o3d-ransac", "o3d-ransac-tuned", "asift-icp")
LEARNED = ("sinref", "hybrid")
VERIFIED = ("geometric-verified",)  # geometric + the learned verifier (sinref_app.model.verifier_estimator)


def available_estimators() -> tuple[str, ...]:
    return CLASSICAL + LEARNED + VERIFIED


def check_estimator_name(name: str) -> str:
    """``name`` if the registry knows it, else :class:`EstimationError` (before any work is done)."""
    if name not in available_estimators():
        raise EstimationError(f"unknown estimator {name!r}; choose one of {', '.join(available_estimators())}")
    return name


def make_estimator(name: str = DEFAULT_ESTIMATOR, weights: str | None = None, *,
                   reject_zero_score: bool = False) -> PoseEstimator:
    """Build an estimator by name; ``weights`` is a checkpoint path for the learned ones.

    Every estimator built here carries the plausibility gates
    (:mod:`sinref_app.estimation.plausibility`): a query depth that cannot be metric depth is
    refused, a pose behind the camera or away from the query's points is "no estimate".
    ``reject_zero_score`` adds the score gate (a pose scoring 0 is "no estimate"); it is off by
    default because the geometric estimator's score is 0 for right poses as often as for wrong
    ones (bench, first 10 targets per object: 28 such poses, 14 right; recall 76.1 -> 68.3 %)."""
    from sinref_app.estimation.plausibility import gate_estimator

    # the centroid baseline does not score its poses at all (its 0.0 means "unscored")
    return gate_estimator(_build(name, weights), score_gate=reject_zero_score and name != "centroid")


def _build(name: str, weights: str | None) -> PoseEstimator:
    if name == "geometric":
        from sinref_app.estimation.geometric import GeometricEstimator

        return GeometricEstimator()
    if name == "centroid":
        from sinref_app.estimation.baselines import CentroidBaseline

        return CentroidBaseline()
    if name == "o3d-ransac":
        from sinref_app.estimation.baselines import Open3dRansacBaseline

        return Open3dRansacBaseline()
    if name == "o3d-ransac-tuned":
        from sinref_app.estimation.baselines import TUNED_O3D_RANSAC, Open3dRansacBaseline

        return Open3dRansacBaseline(TUNED_O3D_RANSAC, name="o3d-ransac-tuned")
    if name == "asift-icp":
        from sinref_app.estimation.baselines import asift_icp_config
        from sinref_app.estimation.geometric import GeometricEstimator

        return GeometricEstimator(asift_icp_config(), name="asift-icp")
    if name == "geometric-verified":
        try:
            from sinref_app.model.verifier_estimator import VerifiedGeometricEstimator
        except ModuleNotFoundError as e:
            raise EstimationError(f"the learned estimator {name!r} is not available: {e}") from e
        return VerifiedGeometricEstimator(weights)
    if name in LEARNED:
        try:
            from sinref_app.model.estimator import make_estimator as make_learned
        except ModuleNotFoundError as e:
            raise EstimationError(f"the learned estimator {name!r} is not available: {e}") from e
        return make_learned(name, weights)
    raise EstimationError(f"unknown estimator {name!r}; choose one of {', '.join(available_estimators())}")
