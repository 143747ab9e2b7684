"""The geometric estimator's reference side, computed once and kept in the reference record.

What :meth:`GeometricBackend.prepare_reference` derives from the reference view alone (the
downsampled cloud with its normals, colours and FPFH + colour features, the SIFT / ASIFT keypoints
lifted to 3-D, the support plane, the appearance check's pixels) is flattened into named arrays
(:func:`reference_arrays`) and stored under :func:`config_key` in
:attr:`sinref_app.io.reference.ReferenceRecord.precomputed`, which ``save_reference`` writes to
the record's ``precomputed.npz``. :func:`state_from_arrays` rebuilds the
:class:`ReferenceState` from them; what is cheap and follows from them or from the record (the
centroid, the round-2 turns, the free-space hull, the feature KD-tree) is rebuilt, not stored.

Frames and units as in :class:`ReferenceState`: object frame, metres. A group is used only if its
``fingerprint`` equals the record's :meth:`~sinref_app.io.reference.ReferenceRecord.content_fingerprint`
(the same images, pose and box) and its key is the configuration's; otherwise, and for records
written before this existed, the estimator computes the state on the fly and keeps it in the
record in memory, so the next save stores it (a migration on first use).
"""

from __future__ import annotations

import hashlib

import numpy as np

from sinref_app.estimation.appearance import ReferenceTexture
from sinref_app.estimation.features import PreparedCloud
from sinref_app.estimation.geometric.config import GeometricConfig
from sinref_app.estimation.keypoints import ASIFT_VIEWS, Keypoints3D
from sinref_app.io.reference import ReferenceRecord

#: bump when what is stored, or how it is computed, changes: older groups are then recomputed
PRECOMPUTE_VERSION = 1

#: the configuration fields the reference side depends on (the key changes with any of them)
_REFERENCE_FIELDS = ("voxels_per_diameter", "color_feature_weight", "use_keypoints", "use_affine_views",
                     "use_support_plane", "use_appearance", "erode_px")


def config_key(cfg: GeometricConfig) -> str:
    """The record's key for the reference data of ``cfg``: ``geometric-v<version>-<hash>``
    (the hash covers the fields the reference side depends on and the ASIFT views)."""
    text = repr([(f, getattr(cfg, f)) for f in _REFERENCE_FIELDS] + [ASIFT_VIEWS])
    return f"geometric-v{PRECOMPUTE_VERSION}-{hashlib.sha1(text.encode()).hexdigest()[:12]}"


def reference_arrays(state, fingerprint: str) -> dict[str, np.ndarray]:
    """The stored part of a :class:`ReferenceState` as named arrays (see module docstring)."""
    out = {
        "fingerprint": np.array(fingerprint), "d": np.array(state.d), "voxel": np.array(state.voxel),
        "cloud_points": state.cloud.points, "cloud_normals": state.cloud.normals, "cloud_colors": state.cloud.colors,
        "cloud_features": state.cloud.features,
        "kp_points": state.keypoints.points, "kp_descriptors": state.keypoints.descriptors,
        "origin_height": np.array(state.origin_height),
    }
    if state.up_obj is not None:
        out["up_obj"] = np.asarray(state.up_obj)
    if state.texture is not None:
        out.update(texture_points=state.texture.points_obj, texture_colors=state.texture.colors,
                   texture_facet=state.texture.facet)
    return {k: np.array(v) for k, v in out.items()}  # copies: the record never aliases the live state


def unpack(arrays: dict[str, np.ndarray]) -> dict:
    """The :class:`ReferenceState` fields stored in ``arrays`` (the rest is rebuilt by the caller);
    raises KeyError or ValueError for an incomplete or malformed group."""
    P = np.asarray(arrays["cloud_points"], np.float64).reshape(-1, 3)
    n = len(P)
    cloud = PreparedCloud(P, np.asarray(arrays["cloud_normals"], np.float64).reshape(n, 3),
                          np.asarray(arrays["cloud_colors"], np.float64).reshape(n, 3),
                          np.asarray(arrays["cloud_features"], np.float64).reshape(n, -1), None)
    kp = Keypoints3D(np.asarray(arrays["kp_points"], np.float64).reshape(-1, 3),
                     np.asarray(arrays["kp_descriptors"], np.float32).reshape(-1, 128))
    fields = {"cloud": cloud, "keypoints": kp, "d": float(arrays["d"]), "voxel": float(arrays["voxel"]),
              "origin_height": float(arrays["origin_height"]),
              "up_obj": np.asarray(arrays["up_obj"], np.float64).reshape(3) if "up_obj" in arrays else None,
              "texture": None}
    if "texture_points" in arrays:
        m = len(np.asarray(arrays["texture_facet"]))
        fields["texture"] = ReferenceTexture(np.asarray(arrays["texture_points"], np.float64).reshape(m, 3),
                                             np.asarray(arrays["texture_colors"], np.float64).reshape(m, 3),
                                             np.asarray(arrays["texture_facet"]).reshape(m))
    if len(kp.points) != len(kp.descriptors):
        raise ValueError("keypoint points and descriptors differ in number")
    return fields


def stored_group(record: ReferenceRecord, cfg: GeometricConfig) -> dict[str, np.ndarray] | None:
    """The record's group for ``cfg`` if it was computed from this very view, else None."""
    group = record.precomputed.get(config_key(cfg))
    if not group or "fingerprint" not in group:
        return None
    return group if str(group["fingerprint"]) == record.content_fingerprint() else None
