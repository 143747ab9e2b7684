"""Procedurally generated training objects: textured boxes and cylinders with varied print.

The learned verifier (:mod:`sinref_app.model.verifier`) must never see a benchmark object, so its
training scenes use pybullet_data's meshes and these: boxes and cans like the YCB groceries, but
with random print (a background gradient, blocks, stripes, discs, lines and text in random colours).
Each object is written as ``<folder>/<name>/textured.obj`` with ``textured.mtl`` and
``texture.png``, the layout :func:`sinref_app.sim.objects.find_meshes` reads, so
``sinref synth --objects <folder> --mesh-units m`` renders them like any user mesh.

Everything is deterministic from ``seed``: object ``k`` draws from ``np.random.default_rng([seed, k])``.
Units: metres; the mesh is centred on its bounding box (box: faces at +-size/2; cylinder: axis z).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinref_app.errors import InputError
from sinref_app.io.atomic import atomic_write_json

TEXTURE_PX = 256  # side of one texture cell (a box face, a can's cap), pixels
BOX_SIDES_M = (0.04, 0.20)  # range of each box side
CYL_RADIUS_M = (0.025, 0.055)
CYL_HEIGHT_M = (0.06, 0.20)
GRID = 6  # subdivisions per box face edge / cylinder side rows: vertex colours carry the print too
CYL_SEGMENTS = 48


@dataclass(frozen=True)
class ProceduralObject:
    """One generated object: ``kind`` "box" or "cylinder", ``size_m`` (box: x, y, z sides;
    cylinder: radius, radius, height) and where its mesh was written."""

    name: str
    kind: str
    size_m: tuple[float, float, float]
    mesh_path: Path


def _random_print(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """(h, w, 3) uint8 RGB: a random label-like print."""
    import cv2

    c0, c1 = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
    t = np.linspace(0.0, 1.0, h if rng.random() < 0.5 else w)[:, None]
    grad = (c0[None] * (1 - t) + c1[None] * t).astype(np.uint8)
    img = np.ascontiguousarray(np.broadcast_to(grad[:, None] if len(grad) == h else grad[None], (h, w, 3)))
    for _ in range(int(rng.integers(3, 10))):
        col = tuple(int(x) for x in rng.integers(0, 256, 3))
        kind = rng.integers(0, 5)
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        if kind == 0:  # block
            x1, y1 = int(rng.integers(0, w)), int(rng.integers(0, h))
            cv2.rectangle(img, (x0, y0), (x1, y1), col, -1)
        elif kind == 1:  # disc or ring
            cv2.circle(img, (x0, y0), int(rng.integers(5, max(6, min(h, w) // 3))), col,
                       -1 if rng.random() < 0.6 else int(rng.integers(2, 8)))
        elif kind == 2:  # line
            cv2.line(img, (x0, y0), (int(rng.integers(0, w)), int(rng.integers(0, h))), col, int(rng.integers(2, 12)))
        elif kind == 3:  # stripe across
            y1 = min(h, y0 + int(rng.integers(4, max(5, h // 5))))
            img[y0:y1] = col
        else:  # text
            letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789"
            s = "".join(letters[i] for i in rng.integers(0, len(letters), int(rng.integers(2, 7))))
            cv2.putText(img, s, (x0 // 2, max(20, y0)), int(rng.integers(0, 8)), float(rng.uniform(0.6, 2.0)),
                        col, int(rng.integers(1, 5)), cv2.LINE_AA)
    return img


def _grid(n: int):
    """(n+1)^2 grid coordinates in [0, 1]^2 and their 2 n^2 triangles (counter-clockwise in (a, b))."""
    a, b = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1), indexing="xy")
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    i00, i01, i10, i11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack([i00, i01, i11], -1).reshape(-1, 3), np.stack([i00, i11, i10], -1).reshape(-1, 3)])
    return a.ravel(), b.ravel(), tris


def box_mesh(size_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V (N, 3) m, UV (N, 2) into a 3x2 atlas, F (M, 3) outward-facing): a subdivided box centred at 0."""
    hx, hy, hz = (float(s) / 2 for s in size_m)
    # each face: origin corner, the two edge vectors (u x v points outwards)
    faces = [
        ((hx, -hy, -hz), (0, 2 * hy, 0), (0, 0, 2 * hz)),  # +x
        ((-hx, hy, -hz), (0, -2 * hy, 0), (0, 0, 2 * hz)),  # -x
        ((hx, hy, -hz), (-2 * hx, 0, 0), (0, 0, 2 * hz)),  # +y
        ((-hx, -hy, -hz), (2 * hx, 0, 0), (0, 0, 2 * hz)),  # -y
        ((-hx, -hy, hz), (2 * hx, 0, 0), (0, 2 * hy, 0)),  # +z
        ((-hx, hy, -hz), (2 * hx, 0, 0), (0, -2 * hy, 0)),  # -z
    ]
    a, b, tris = _grid(GRID)
    V, UV, F = [], [], []
    for k, (o, u, v) in enumerate(faces):
        o, u, v = np.asarray(o, float), np.asarray(u, float), np.asarray(v, float)
        col, row = k % 3, k // 3
        F.append(tris + sum(len(x) for x in V))
        V.append(o[None] + a[:, None] * u[None] + b[:, None] * v[None])
        # a small inset keeps the nearest-texel sampling inside the face's cell
        UV.append(np.stack([(col + 0.02 + 0.96 * a) / 3.0, 1.0 - (row + 0.02 + 0.96 * (1 - b)) / 2.0], -1))
    return np.concatenate(V), np.concatenate(UV), np.concatenate(F)


def cylinder_mesh(radius_m: float, height_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V, UV, F): a closed cylinder about z centred at 0; the side takes the atlas's top half, the
    caps the two bottom quarters."""
    n, hz = CYL_SEGMENTS, height_m / 2
    ang = np.linspace(0, 2 * np.pi, n + 1)  # the seam vertex is doubled for its uv
    V, UV, F = [], [], []
    rows = np.linspace(-hz, hz, GRID + 1)
    for j, z in enumerate(rows):
        for i, t in enumerate(ang):
            V.append((radius_m * np.cos(t), radius_m * np.sin(t), z))
            UV.append((i / n, 0.5 + 0.5 * j / GRID))
    for j in range(GRID):
        for i in range(n):
            p00, p01 = j * (n + 1) + i, j * (n + 1) + i + 1
            p10, p11 = p00 + (n + 1), p01 + (n + 1)
            F += [(p00, p01, p11), (p00, p11, p10)]
    for cap, (z, u0) in enumerate(((hz, 0.0), (-hz, 0.5))):
        c = len(V)
        V.append((0.0, 0.0, z))
        UV.append((u0 + 0.25, 0.25))
        for t in ang[:-1]:
            V.append((radius_m * np.cos(t), radius_m * np.sin(t), z))
            UV.append((u0 + 0.25 + 0.24 * np.cos(t), 0.25 + 0.24 * np.sin(t)))
        for i in range(n):
            a, b = c + 1 + i, c + 1 + (i + 1) % n
            F.append((c, a, b) if cap == 0 else (c, b, a))
    return np.asarray(V, float), np.asarray(UV, float), np.asarray(F, np.int64)


def _write_obj(folder: Path, V: np.ndarray, UV: np.ndarray, F: np.ndarray, texture: np.ndarray) -> Path:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "texture.png"), cv2.cvtColor(texture, cv2.COLOR_RGB2BGR))
    (folder / "textured.mtl").write_text("newmtl print\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd texture.png\n")
    lines = ["mtllib textured.mtl"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in UV]
    lines.append("usemtl print")
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in F]
    path = folder / "textured.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def make_object(k: int, seed: int, out: Path) -> ProceduralObject:
    """Object ``k`` of ``seed`` (alternately a box and a cylinder) written under ``out``."""
    rng = np.random.default_rng([seed, k])
    s = TEXTURE_PX
    if k % 2 == 0:
        size = tuple(float(x) for x in rng.uniform(*BOX_SIDES_M, 3))
        name = f"pbox_s{seed}_{k:03d}"
        atlas = np.concatenate([np.concatenate([_random_print(rng, s, s) for _ in range(3)], 1) for _ in range(2)], 0)
        V, UV, F = box_mesh(size)
        kind = "box"
    else:
        r, h = float(rng.uniform(*CYL_RADIUS_M)), float(rng.uniform(*CYL_HEIGHT_M))
        size = (r, r, h)
        name = f"pcyl_s{seed}_{k:03d}"
        label = _random_print(rng, s, 2 * s)
        caps = np.concatenate([_random_print(rng, s, s), _random_print(rng, s, s)], 1)
        atlas = np.concatenate([label, caps], 0)  # top half: label (v 0.5..1), bottom: caps
        V, UV, F = cylinder_mesh(r, h)
        kind = "cylinder"
    return ProceduralObject(name, kind, size, _write_obj(out / name, V, UV, F, atlas))


def write_objects(out: Path, n: int, seed: int) -> list[ProceduralObject]:
    """Write ``n`` objects (boxes and cylinders alternately) of ``seed`` under ``out`` and an
    ``procedural.json`` listing them (seed, names, kinds, sizes in metres); returns them."""
    if n < 1:
        raise InputError(f"need at least one object, got {n}")
    out = Path(out)
    objs = [make_object(k, seed, out) for k in range(n)]
    atomic_write_json(out / "procedural.json",
                      {"seed": seed, "objects": [{"name": o.name, "kind": o.kind, "size_m": list(o.size_m)} for o in objs]},
                      indent=1)
    return objs
