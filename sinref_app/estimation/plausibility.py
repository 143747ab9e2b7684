"""Plausibility gates: a query depth that cannot be metric depth is refused, an estimate that
cannot be the object's pose is "no estimate" — with the reason, never a silent wrong pose.

Applied to every estimator that :func:`sinref_app.app.estimators.make_estimator` builds
(:func:`gate_estimator`), so ``estimate``, ``predict``, the benchmarks, the grasp demo and the app
all get the same gates.

Depth (metres, OpenCV camera frame, 0 / NaN = no measurement) is refused
(:class:`~sinref_app.errors.InvalidDepthError`) when

- every valid pixel holds the same value and they cover most of the image
  (:data:`FLAT_FRACTION`): no sensor returns one depth over a whole scene, a depth
  *visualisation* saved as PNG does;
- the median valid depth lies outside [:data:`SENSOR_MIN_M`, :data:`SENSOR_MAX_M`]: no RGB-D
  sensor measures there, so the depth scale is wrong (millimetres read as metres, or a float
  image in metres given a millimetre scale).

An estimate becomes ``PoseEstimate.none(reason)`` when

- its pose is not a finite rigid transform;
- its object centre (the annotated box centre, posed) lies at z <= :data:`MIN_Z_M` (behind or
  in the camera);
- the centre's depth lies outside the depth range of the query's own masked points, widened by
  the object's half-diagonal and :data:`DEPTH_MARGIN_M` (a pose that cannot explain the points
  it was fitted to);
- (with the score gate, ``make_estimator(..., reject_zero_score=True)``) its score is 0.

The score gate is not on by default: measured on the bench set (first 10 targets per object, 180
queries), the geometric estimator returned 28 poses scoring exactly 0, 14 of them right (ADD(-S)
< 0.1 d): the gate would take recall from 76.1 to 68.3 %. The other gates rejected no pose there.
"""

from __future__ import annotations

import functools

import numpy as np

from sinref_app.errors import InvalidDepthError

#: the nearest / farthest median depth (metres) any RGB-D sensor in use gives (the L515 is
#: 0.25-9 m, D4xx 0.1-10 m, D405 from 7 cm; a factor of ~3 of slack on each side)
SENSOR_MIN_M = 0.03
SENSOR_MAX_M = 30.0
#: "one value everywhere" is implausible once it covers this many pixels and this fraction of the
#: image: a sensor's depth always varies (noise, slant) over a scene; a test fixture may hold one
#: flat patch on an empty background, an exported visualisation covers the whole image
MIN_PIXELS_FOR_FLAT = 100
FLAT_FRACTION = 0.5
#: an object centre at z at or below this (metres) is behind or inside the camera
MIN_Z_M = 0.0
#: slack (metres) on the query points' depth range beyond the object's half-diagonal (sensor
#: noise and the masks' edge pixels)
DEPTH_MARGIN_M = 0.05


def check_metric_depth(depth_m: np.ndarray, what: str = "query depth") -> None:
    """Raise :class:`InvalidDepthError` when ``depth_m`` (metres) cannot be a sensor's metric depth."""
    d = np.asarray(depth_m)
    if d.dtype == np.bool_ or not np.issubdtype(d.dtype, np.number):
        raise InvalidDepthError(f"{what} has dtype {d.dtype}; expected metric depth (float metres)")
    d = d.astype(np.float64, copy=False)
    valid = d[np.isfinite(d) & (d > 0)]
    if valid.size == 0:
        raise InvalidDepthError(f"{what} has no valid pixel (all zero or NaN); check the file and the depth scale")
    if valid.size >= max(MIN_PIXELS_FOR_FLAT, FLAT_FRACTION * d.size) and float(valid.min()) == float(valid.max()):
        raise InvalidDepthError(
            f"{what} holds one value ({valid[0]:.4g} m) at all {valid.size} valid pixels: that is not a depth sensor's"
            " image (a depth visualisation or an 8-bit export?); expected a 16-bit depth PNG in depth-scale units"
            " (e.g. millimetres) or a float image/.npy in the camera file's units")
    med = float(np.median(valid))
    if not SENSOR_MIN_M <= med <= SENSOR_MAX_M:
        raise InvalidDepthError(
            f"{what} has a median depth of {med:.4g} m; RGB-D sensors measure {SENSOR_MIN_M}-{SENSOR_MAX_M:g} m, so the"
            " depth scale is likely wrong (camera file depth_scale is mm per unit, depth_scale_m metres per unit)")


def _box_centre_and_radius(reference) -> tuple[np.ndarray, float]:
    centre = np.asarray(getattr(reference, "box_center_m", np.zeros(3)), np.float64).reshape(3)
    box = np.asarray(getattr(reference, "box_size_m", np.zeros(3)), np.float64).reshape(-1)
    radius = 0.5 * float(np.linalg.norm(box)) if box.size == 3 and np.all(np.isfinite(box)) else 0.0
    return centre, radius


def implausible_reason(estimate, reference, depth_m: np.ndarray, mask: np.ndarray, *, score_gate: bool = True) -> str:
    """Why ``estimate`` (a :class:`~sinref_app.estimation.interface.PoseEstimate` with a pose)
    cannot be the object's pose in this query, or "" when it passes every gate. ``score_gate``
    False for an estimator that does not score its poses (its 0.0 means "unscored")."""
    T = np.asarray(estimate.T_obj2cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return "the estimator returned a pose that is not a finite 4x4 transform"
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) <= 0:
        return "the estimator returned a pose whose rotation is not a rotation"
    centre_obj, radius = _box_centre_and_radius(reference)
    c = R @ centre_obj + T[:3, 3]
    if c[2] <= MIN_Z_M:
        return f"the pose puts the object {-c[2] * 1000:.0f} mm behind the camera (centre z = {c[2]:.4f} m)"
    d = np.asarray(depth_m, dtype=np.float64)
    m = np.asarray(mask) > 0
    if d.shape == m.shape:
        z = d[m & np.isfinite(d) & (d > 0)]
        if z.size:
            lo, hi = float(z.min()) - radius - DEPTH_MARGIN_M, float(z.max()) + radius + DEPTH_MARGIN_M
            if not lo <= c[2] <= hi:
                return (f"the pose puts the object centre at {c[2]:.3f} m, outside the depth range of the query's points"
                        f" ({z.min():.3f}-{z.max():.3f} m, with the object's size {lo:.3f}-{hi:.3f} m)")
    score = float(estimate.score)
    if not np.isfinite(score) or (score_gate and score <= 0.0):
        return f"the pose scores {score:g}: nothing of the posed object agrees with the query"
    return ""


def gate_estimate(estimate, reference, depth_m: np.ndarray, mask: np.ndarray, *, score_gate: bool = True):
    """``estimate`` itself when plausible, else "no estimate" with the reason (timings kept,
    the rejected pose and score in ``details`` for diagnostics)."""
    if not estimate.ok:
        return estimate
    reason = implausible_reason(estimate, reference, depth_m, mask, score_gate=score_gate)
    if not reason:
        return estimate
    from sinref_app.estimation.interface import PoseEstimate

    details = dict(estimate.details)
    details["rejected"] = {"T_obj2cam": np.asarray(estimate.T_obj2cam).tolist(), "score": float(estimate.score)}
    return PoseEstimate(None, 0.0, dict(estimate.timings), f"implausible pose rejected: {reason}", details)


def gate_estimator(estimator, *, score_gate: bool = False):
    """Put the gates around ``estimator.estimate``: the query depth is checked first
    (:func:`check_metric_depth`), the result after (:func:`gate_estimate`).

    The instance's ``estimate`` is replaced rather than the estimator wrapped, so the object keeps
    its class, ``name`` and ``config`` for everything that inspects them. Idempotent.
    ``score_gate`` False for an estimator that does not score its poses (the centroid baseline).
    """
    if getattr(estimator, "plausibility_gated", False):
        return estimator
    inner = estimator.estimate

    @functools.wraps(inner)
    def estimate(reference, query_rgb, query_depth_m, intrinsics, query_mask):
        check_metric_depth(query_depth_m, "query depth")
        est = inner(reference, query_rgb, query_depth_m, intrinsics, query_mask)
        return gate_estimate(est, reference, query_depth_m, query_mask, score_gate=score_gate)

    estimator.estimate = estimate
    estimator.plausibility_gated = True
    return estimator
