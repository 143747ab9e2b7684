"""Camera model for calibration: pinhole intrinsics plus OpenCV distortion, and its file readers.

Convention: pixels (u, v) = (column, row); distortion coefficients in OpenCV order
``k1, k2, p1, p2[, k3[, k4, k5, k6]]``. A model without distortion has ``dist == ()``.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sinref_app.calibration.store import load_calibration
from sinref_app.errors import CorruptFileError, IntrinsicsError, MissingFileError
from sinref_app.geometry.camera import CameraIntrinsics


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics (pixels) and distortion coefficients (OpenCV order)."""

    intrinsics: CameraIntrinsics
    dist: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.dist) not in (0, 4, 5, 8, 12, 14):
            raise IntrinsicsError(f"distortion must have 0, 4, 5, 8, 12 or 14 coefficients, got {len(self.dist)}")
        if not all(np.isfinite(self.dist)):
            raise IntrinsicsError("distortion coefficients must be finite")

    @property
    def K(self) -> NDArray[np.float64]:
        return self.intrinsics.K

    @property
    def dist_array(self) -> NDArray[np.float64]:
        """Distortion as a float64 array (five zeros when there is none)."""
        return np.asarray(self.dist, dtype=np.float64) if self.dist else np.zeros(5)

    @classmethod
    def from_K(cls, K, width: int, height: int, dist=()) -> "CameraModel":
        d = tuple(float(x) for x in np.asarray(dist, dtype=np.float64).ravel())
        if d and not any(d):
            d = ()
        return cls(CameraIntrinsics.from_K(K, width, height), d)

    def to_dict(self) -> dict:
        i = self.intrinsics
        return {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy, "width": i.width, "height": i.height,
                "dist": list(self.dist), "dist_model": "opencv k1 k2 p1 p2 k3..."}


def camera_from_dict(d: dict, source: str = "intrinsics") -> CameraModel:
    """Build from ``{"fx", "fy", "cx", "cy", "width", "height", "dist"?}`` or ``{"K": 3x3, ...}``."""
    try:
        if "K" in d:
            return CameraModel.from_K(d["K"], int(d["width"]), int(d["height"]), d.get("dist", ()))
        K = [[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1]]
        return CameraModel.from_K(K, int(d["width"]), int(d["height"]), d.get("dist", ()))
    except KeyError as e:
        raise IntrinsicsError(f"{source}: missing intrinsics field {e}") from e
    except (TypeError, ValueError, OverflowError) as e:
        raise IntrinsicsError(f"{source}: bad intrinsics ({e})") from e


def load_camera(path: str | os.PathLike, image_size: tuple[int, int] | None = None) -> CameraModel:
    """Read intrinsics from a SinRef calibration JSON, a plain intrinsics JSON or an OpenCV YAML/XML.

    OpenCV FileStorage files need ``camera_matrix`` (+ ``distortion_coefficients``,
    ``image_width``/``image_height``) or, as in ROS-I ``cal_data.yaml``, an ``intrinsics`` map with
    fx, fy, cx, cy. ``image_size`` (width, height) fills a missing size.
    """
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"intrinsics file not found: {p}")
    if p.suffix.lower() == ".json":
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CorruptFileError(f"cannot read intrinsics {p}: {e}") from e
        if isinstance(d, dict) and d.get("schema") == "sinref.calibration":
            d = load_calibration(p, kind="intrinsics")["result"]["camera"]
        if isinstance(d, dict) and image_size is not None:
            d = {"width": image_size[0], "height": image_size[1], **d}
        if not isinstance(d, dict):
            raise IntrinsicsError(f"{p}: expected a JSON object with intrinsics")
        return camera_from_dict(d, str(p))
    if p.suffix.lower() in (".yml", ".yaml"):
        # OpenCV's FileStorage aborts the whole process (C++ abort) on some damaged YAML files, so
        # YAML is read here in Python; FileStorage only reads XML
        return _camera_from_yaml(p, image_size)
    import cv2

    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError, UnicodeDecodeError) as e:  # OpenCV's parser asserts on damaged files
        raise CorruptFileError(f"cannot read intrinsics {p} (not OpenCV YAML/XML): {str(e).strip().splitlines()[-1]}") from e
    if not fs.isOpened():
        raise CorruptFileError(f"cannot read intrinsics {p} (not OpenCV YAML/XML)")
    try:
        return _camera_from_storage(fs, p, image_size)
    except (cv2.error, SystemError, UnicodeDecodeError, OverflowError, ValueError) as e:
        raise CorruptFileError(f"cannot read intrinsics {p}: {str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__}") from e
    finally:
        fs.release()


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _yaml_scalar(text: str, key: str, indented: bool = False) -> float | None:
    lead = r"[ \t]+" if indented else ""
    m = re.search(rf"^{lead}{key}[ \t]*:[ \t]*({_NUM})[ \t]*(?:#.*)?$", text, re.M)
    return float(m.group(1)) if m else None


def _yaml_matrix(text: str, key: str) -> np.ndarray | None:
    """An OpenCV ``!!opencv-matrix`` entry: rows, cols and the data list."""
    m = re.search(rf"^{key}[ \t]*:[ \t]*!!opencv-matrix(.*?)data[ \t]*:[ \t]*\[(.*?)\]", text, re.M | re.S)
    if not m:
        return None
    rows, cols = _yaml_scalar(m.group(1), "rows", True), _yaml_scalar(m.group(1), "cols", True)
    vals = [float(x) for x in re.split(r"[\s,]+", m.group(2).strip()) if x]
    if rows is None or cols is None or rows * cols != len(vals):
        raise IntrinsicsError(f"{key}: {len(vals)} numbers for a {rows}x{cols} matrix")
    return np.asarray(vals, dtype=np.float64).reshape(int(rows), int(cols))


def _camera_from_yaml(p: Path, image_size) -> CameraModel:
    """OpenCV calibration YAML (``camera_matrix``, ``distortion_coefficients``, ``image_width``,
    ``image_height``) or ROS-I ``cal_data.yaml`` (an ``intrinsics:`` map with fx, fy, cx, cy)."""
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"cannot read intrinsics {p}: {e}") from e
    try:
        w, h = _yaml_scalar(text, "image_width"), _yaml_scalar(text, "image_height")
        w = int(w) if w else (image_size[0] if image_size else 0)
        h = int(h) if h else (image_size[1] if image_size else 0)
        if not (w and h):
            raise IntrinsicsError(f"{p}: no image size in the file; give the image size")
        K = _yaml_matrix(text, "camera_matrix")
        if K is not None:
            dist = _yaml_matrix(text, "distortion_coefficients")
            return CameraModel.from_K(K, w, h, () if dist is None else dist.ravel())
        block = re.search(r"^intrinsics[ \t]*:[ \t]*(?:#.*)?\n((?:[ \t]+.*\n?|[ \t]*\n)*)", text, re.M)
        if block:
            vals = {k: _yaml_scalar(block.group(1), k, True) for k in ("fx", "fy", "cx", "cy")}
            missing = [k for k, v in vals.items() if v is None]
            if missing:
                raise IntrinsicsError(f"{p}: intrinsics lacks {', '.join(missing)}")
            return camera_from_dict({**vals, "width": w, "height": h}, str(p))
    except (ValueError, OverflowError) as e:
        raise CorruptFileError(f"cannot read intrinsics {p}: {e}") from e
    raise IntrinsicsError(f"{p}: no camera_matrix or intrinsics entry")


def _camera_from_storage(fs, p: Path, image_size) -> CameraModel:
    """Intrinsics from an open OpenCV FileStorage (``camera_matrix`` or ROS-I ``intrinsics``)."""
    w = int(fs.getNode("image_width").real()) or (image_size[0] if image_size else 0)
    h = int(fs.getNode("image_height").real()) or (image_size[1] if image_size else 0)
    if not (w and h):
        raise IntrinsicsError(f"{p}: no image size in the file; give the image size")
    Kn = fs.getNode("camera_matrix")
    if not Kn.empty():
        K = Kn.mat()
        dn = fs.getNode("distortion_coefficients")
        dist = () if dn.empty() else dn.mat().ravel()
        return CameraModel.from_K(K, w, h, dist)
    ino = fs.getNode("intrinsics")
    if not ino.empty():
        vals = {k: ino.getNode(k).real() for k in ("fx", "fy", "cx", "cy")}
        return camera_from_dict({**vals, "width": w, "height": h}, str(p))
    raise IntrinsicsError(f"{p}: no camera_matrix or intrinsics entry")
