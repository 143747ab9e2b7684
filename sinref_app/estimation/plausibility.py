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

Depth in the wrong unit *within* the sensor range (10x too small puts an object at 38 cm at
3.8 cm; 10x too large at 3.8 m) passes that test but makes the object the wrong size. It is
refused (:class:`~sinref_app.errors.DepthUnitError`, :func:`check_depth_unit`) when both of
the query's own measures disagree with the reference by more than :data:`UNIT_RATIO`, in the same
direction: the masked points' spatial extent (5-95 percentile box diagonal) against the annotated
box's diagonal, and their median depth against the reference view's. Either alone can be far off
for a valid query (a small visible sliver, a query taken much nearer than the reference); a unit
error moves both by the same factor. The message gives the factor and, where known, the depth
scale that would fit.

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

from sinref_app.errors import DepthUnitError, InvalidDepthError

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
#: a query whose extent (vs the annotated box diagonal) AND median depth (vs the reference view's)
#: are both off by more than this factor, the same way, has its depth in the wrong unit
UNIT_RATIO = 3.0
#: fewer masked query points than this: no unit check (the estimator reports too few points)
UNIT_MIN_POINTS = 50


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


def _masked_depth(depth_m, mask) -> tuple[np.ndarray, np.ndarray] | None:
    """(valid masked pixels' (rows, cols), their depths), or None when the shapes do not match."""
    d = np.asarray(depth_m)
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    if d.ndim != 2 or d.shape != m.shape or not np.issubdtype(d.dtype, np.number):
        return None
    d = d.astype(np.float64, copy=False)
    ok = (m > 0) & np.isfinite(d) & (d > 0)
    return np.nonzero(ok), d[ok]


def _robust_extent(pix, z: np.ndarray, intrinsics) -> float:
    """Diagonal (metres) of the 5-95 percentile box of the back-projected points."""
    v, u = pix
    x = (u - float(intrinsics.cx)) * z / float(intrinsics.fx)
    y = (v - float(intrinsics.cy)) * z / float(intrinsics.fy)
    lo, hi = np.percentile(np.stack([x, y, z], axis=1), [5.0, 95.0], axis=0)
    return float(np.linalg.norm(hi - lo))


def _scale_hint(factor: float) -> float:
    """The depth-scale multiplier to suggest: the nearest power of ten when ``factor`` is within 2x of
    one (unit mix-ups are 10x, 1000x; 0.1 mm vs 1 mm units), else ``factor`` itself (2 digits)."""
    p10 = 10.0 ** round(np.log10(factor))
    return p10 if p10 != 1.0 and abs(np.log10(factor / p10)) < np.log10(2.0) else float(f"{factor:.2g}")


def check_depth_unit(reference, depth_m: np.ndarray, intrinsics, mask: np.ndarray, *,
                     depth_scale_m: float | None = None, what: str = "query depth") -> None:
    """Raise :class:`~sinref_app.errors.DepthUnitError` when ``depth_m`` (metres) looks like it is in
    the wrong unit for this object (see the module docstring); ``depth_scale_m`` (metres per raw
    unit of the depth file) makes the message name the scale that would fit. Inputs it cannot judge
    (shapes that do not match, too few points, a reference without depth) pass: other checks report them.
    """
    box = np.asarray(getattr(reference, "box_size_m", ()), np.float64).reshape(-1)
    ref_depth, ref_mask = getattr(reference, "depth_m", None), getattr(reference, "mask", None)
    if box.size != 3 or not np.all(np.isfinite(box) & (box > 0)) or ref_depth is None or ref_mask is None:
        return
    q = _masked_depth(depth_m, mask)
    r = _masked_depth(ref_depth, ref_mask)
    if q is None or r is None or q[1].size < UNIT_MIN_POINTS or r[1].size == 0:
        return
    diag = float(np.linalg.norm(box))
    extent = _robust_extent(q[0], q[1], intrinsics)
    if not extent > 0:
        return
    q_med, r_med = float(np.median(q[1])), float(np.median(r[1]))
    size_ratio, depth_ratio = extent / diag, q_med / r_med
    if size_ratio < 1.0 / UNIT_RATIO and depth_ratio < 1.0 / UNIT_RATIO:
        how = "small"
    elif size_ratio > UNIT_RATIO and depth_ratio > UNIT_RATIO:
        how = "large"
    else:
        return
    factor = 1.0 / float(np.sqrt(size_ratio * depth_ratio))  # what would bring both near 1
    k = _scale_hint(factor)
    fix = f"multiply the depth scale by {k:g}"
    if depth_scale_m is not None and np.isfinite(depth_scale_m) and depth_scale_m > 0:
        fix += (f": depth_scale {depth_scale_m * 1000:g} -> {depth_scale_m * 1000 * k:g} mm per unit"
                f" (depth_scale_m {depth_scale_m:g} -> {depth_scale_m * k:g}) in the camera file")
    raise DepthUnitError(
        f"{what} looks like the wrong unit (about {max(factor, 1.0 / factor):.2g}x too {how}): the masked object"
        f" spans {extent:.3f} m at a median depth of {q_med:.3f} m, but its reference box is {diag:.3f} m across and"
        f" the reference view's median depth is {r_med:.3f} m; {fix}")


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
    (:func:`check_metric_depth`, :func:`check_depth_unit`), the result after (:func:`gate_estimate`).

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
        check_depth_unit(reference, query_depth_m, intrinsics, query_mask)
        est = inner(reference, query_rgb, query_depth_m, intrinsics, query_mask)
        return gate_estimate(est, reference, query_depth_m, query_mask, score_gate=score_gate)

    estimator.estimate = estimate
    estimator.plausibility_gated = True
    return estimator
