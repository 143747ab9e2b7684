"""External instance masks: CNOS-style detection JSON (COCO run-length encoded segmentations).

A CNOS / BOP detection file is a JSON list of ``{"scene_id", "image_id", "category_id" (the BOP
obj_id), "score", "bbox" ([x, y, w, h] pixels), "segmentation": {"counts", "size": [H, W]}}``
(plus optional ``"time"``). ``counts`` is COCO RLE: run lengths of alternating 0/1 pixels in
column-major (Fortran) order starting with 0, either a list of ints or the compressed string form
of pycocotools; both are read here without pycocotools.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinref_app.errors import CorruptFileError, InvalidMaskError, MissingFileError


@dataclass(frozen=True)
class Detection:
    """One external detection: BOP obj_id, score, bbox (x, y, w, h) pixels and its RLE segmentation."""

    scene_id: int
    image_id: int
    obj_id: int
    score: float
    bbox: tuple[float, float, float, float]
    rle: dict

    def mask(self) -> np.ndarray:
        """Bool (H, W) mask of the detection."""
        return rle_decode(self.rle)


def _decode_counts_string(s: str) -> list[int]:
    """pycocotools' compressed RLE string -> run lengths (its rleFrString, LEB128-like, 5 bits a char)."""
    counts: list[int] = []
    p = 0
    while p < len(s):
        x = 0
        k = 0
        more = True
        while more:
            if p >= len(s):
                raise CorruptFileError("truncated compressed RLE string")
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def _encode_counts_string(counts: list[int]) -> str:
    """Run lengths -> pycocotools' compressed RLE string (its rleToString)."""
    out = []
    for i, c in enumerate(counts):
        x = int(c)
        if i > 2:
            x -= int(counts[i - 2])
        more = True
        while more:
            ch = x & 0x1F
            x >>= 5
            more = (x != -1) if (ch & 0x10) else (x != 0)
            if more:
                ch |= 0x20
            out.append(chr(ch + 48))
    return "".join(out)


def rle_decode(rle: dict) -> np.ndarray:
    """COCO RLE ({"counts": list or str, "size": [H, W]}) -> bool (H, W) mask."""
    try:
        H, W = (int(v) for v in rle["size"])
        counts = rle["counts"]
    except (KeyError, TypeError, ValueError) as e:
        raise CorruptFileError(f"RLE segmentation needs 'size' [H, W] and 'counts', got {rle!r:.80}") from e
    if isinstance(counts, (bytes, bytearray)):
        counts = counts.decode("ascii")
    if isinstance(counts, str):
        counts = _decode_counts_string(counts)
    counts = np.asarray(counts, dtype=np.int64)
    if np.any(counts < 0) or counts.sum() != H * W:
        raise CorruptFileError(f"RLE counts sum to {int(counts.sum())}, the {W}x{H} mask needs {H * W}")
    flat = np.repeat(np.arange(len(counts)) % 2 == 1, counts)
    return flat.reshape((W, H)).T.copy()


def rle_encode(mask: np.ndarray, compressed: bool = True) -> dict:
    """Bool (H, W) mask -> COCO RLE dict (compressed string counts by default, as pycocotools writes)."""
    m = np.asarray(mask, bool)
    H, W = m.shape
    flat = m.T.ravel().astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    if flat.size and flat[0] == 1:
        runs = [0] + runs
    return {"size": [H, W], "counts": _encode_counts_string(runs) if compressed else runs}


def read_cnos_detections(path: str | Path) -> dict[tuple[int, int], list[Detection]]:
    """{(scene_id, image_id): detections, best score first} from a CNOS-style JSON file."""
    p = Path(path)
    if not p.exists():
        raise MissingFileError(f"detections file {p} does not exist")
    try:
        raw = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise CorruptFileError(f"{p}: not readable JSON ({e})") from e
    if not isinstance(raw, list):
        raise CorruptFileError(f"{p}: expected a JSON list of detections")
    out: dict[tuple[int, int], list[Detection]] = {}
    for i, d in enumerate(raw):
        try:
            det = Detection(int(d["scene_id"]), int(d["image_id"]), int(d["category_id"]), float(d.get("score", 1.0)),
                            tuple(float(v) for v in d.get("bbox", (0, 0, 0, 0))), dict(d["segmentation"]))
        except (KeyError, TypeError, ValueError) as e:
            raise CorruptFileError(f"{p}: detection {i} needs scene_id, image_id, category_id and segmentation ({e})") from e
        out.setdefault((det.scene_id, det.image_id), []).append(det)
    for v in out.values():
        v.sort(key=lambda d: -d.score)
    return out


def best_detection_mask(dets: dict[tuple[int, int], list[Detection]], scene_id: int, image_id: int, obj_id: int,
                        shape: tuple[int, int]) -> np.ndarray | None:
    """The highest-scoring detection's mask of ``obj_id`` in that frame (None if there is none)."""
    for d in dets.get((scene_id, image_id), []):
        if d.obj_id == obj_id:
            m = d.mask()
            if m.shape != tuple(shape):
                raise InvalidMaskError(f"detection of object {obj_id} in scene {scene_id} image {image_id} is "
                                       f"{m.shape[1]}x{m.shape[0]}, the frame is {shape[1]}x{shape[0]}")
            return m
    return None
