"""Named model configurations of the learned SinRef-6D network.

``paper`` follows the published code (see ``shared/docs/model-notes.md`` §1.2): 2048 points,
C=256, 224 px crops, 12 Point-SSM layers, VMamba-S depths [2, 2, 15, 2], 196 sparse tokens, 3
GeoTransformer blocks per stage. ``cpu-small`` is sized for training and inference on two CPU
cores; ``tiny`` is for unit tests only.

Units: point clouds inside the network are divided by the reference radius (max distance of the
focalised reference points from the object-frame origin), so every length here
(``loss_dis_thres``, ``sigma_d``, pose-noise translations) is in radius units.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from sinref_app.errors import ModelError


@dataclass(frozen=True)
class ModelConfig:
    """Architecture hyper-parameters (everything needed to rebuild the network)."""

    name: str = "cpu-small"
    n_points: int = 512  # dense points per cloud
    n_sparse: int = 64  # FPS tokens for the GeoTransformer (plus one background token)
    dim: int = 64  # feature width C
    heads: int = 4
    blocks_per_stage: int = 2  # GeoTransformer blocks in each of the two stages (paper: 3)
    ffn_ratio: int = 2
    # Point SSM
    point_depth: int = 2
    point_knn: int = 16  # neighbours per point token (NOT 1, see model-notes §1.3)
    point_d_state: int = 4
    point_expand: int = 2
    point_d_conv: int = 4
    point_alternate: bool = True  # alternate scan direction per layer (paper code: forward only)
    morton_bits: int = 10
    # RGB SSM (VMamba-style)
    crop: int = 64  # square crop side, px
    patch: int = 4
    rgb_dims: tuple[int, int, int, int] = (24, 48, 64, 96)
    rgb_depths: tuple[int, int, int, int] = (1, 1, 1, 1)
    rgb_d_state: int = 1
    rgb_ssm_ratio: float = 2.0
    rgb_mlp_ratio: float = 2.0
    # geometric embedding (GeoTransformer)
    sigma_d: float = 0.2
    sigma_a: float = 15.0
    angle_k: int = 3
    # matching
    temperature: float = 0.1
    loss_dis_thres: float = 0.15
    # weight of the Point-SSM term in the coarse stage's features (1 = published). Why: in the coarse
    # stage the query (camera frame, centred) and the reference (object frame) are in unrelated
    # frames, so the coordinate-dependent Point-SSM features carry no matching signal there, and at
    # 4x the norm of the image features they drown them (see TRAINING.md of the shipped weights)
    coarse_point_scale: float = 1.0
    train_iterations: int = 2
    infer_iterations: int = 3
    scan_chunk: int = 8

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        if not isinstance(d, dict):
            raise ModelError(f"model config must be a JSON object, got {type(d).__name__}")
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ModelError(f"model config has unknown fields: {', '.join(unknown)}")
        kw = {}
        for k, v in d.items():
            kw[k] = _checked_field(k, names[k], tuple(v) if isinstance(v, list) else v)
        try:
            return cls(**kw)
        except TypeError as e:
            raise ModelError(f"model config is malformed: {e}") from e


#: no configuration field exceeds this (the paper configuration's largest is 2048 points): a
#: damaged config must not ask for a network of terabytes
MAX_CONFIG_INT = 8192


def _checked_field(name: str, f, v):
    """One config value, checked against the type of its default: ints in [0, MAX_CONFIG_INT],
    finite non-negative floats, bools, strings, tuples of the default's length."""
    default = f.default
    bad = ModelError(f"model config field {name}={v!r} is not a valid {type(default).__name__}")
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise bad
    elif isinstance(default, int):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_CONFIG_INT:
            raise bad
    elif isinstance(default, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v == v and 0 <= v < 1e6):
            raise bad
        v = float(v)
    elif isinstance(default, str):
        if not isinstance(v, str):
            raise bad
    elif isinstance(default, tuple):
        if not isinstance(v, tuple) or len(v) != len(default):
            raise bad
        v = tuple(_checked_field(f"{name}[{i}]", dataclasses.field(default=d0), x) for i, (d0, x) in enumerate(zip(default, v)))
    return v


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation hyper-parameters (paper: Adam 1e-4, betas (0.5, 0.999), warm-up + cosine)."""

    batch_size: int = 4
    lr: float = 1e-3
    betas: tuple[float, float] = (0.5, 0.999)
    eps: float = 1e-6
    weight_decay: float = 0.0
    warmup_steps: int = 100
    max_steps: int = 20000
    grad_clip: float = 5.0
    pose_loss_weight: float = 0.0  # optional WSVD soft-ADD term (not in the published code)
    # class weight of the background slot in both cross entropies (published: 1; see loss.py)
    bg_weight: float = 1.0
    checkpoint_every_s: float = 180.0
    log_every: int = 10
    # augmentation
    rot_noise_deg: tuple[float, ...] = (15.0, 10.0, 5.0, 1.25, 1.0)  # std choices, clamp 45 deg
    trans_noise: float = 0.2  # radius units, clamp 0.8
    depth_noise_m: float = 0.001
    shift_m: float = 0.01
    mask_morph_p: float = 0.5
    color_jitter_p: float = 0.8

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


PAPER = ModelConfig(
    name="paper", n_points=2048, n_sparse=196, dim=256, heads=4, blocks_per_stage=3, point_depth=12,
    point_knn=16, point_d_state=16, point_alternate=False, crop=224, rgb_dims=(96, 192, 384, 768),
    rgb_depths=(2, 2, 15, 2), rgb_d_state=1, rgb_mlp_ratio=4.0,
)
CPU_SMALL = ModelConfig(name="cpu-small")
TINY = ModelConfig(
    name="tiny", n_points=96, n_sparse=12, dim=16, heads=2, blocks_per_stage=1, point_depth=1, point_knn=8,
    point_d_state=4, crop=32, rgb_dims=(8, 8, 16, 16),
)

CONFIGS: dict[str, ModelConfig] = {c.name: c for c in (PAPER, CPU_SMALL, TINY)}
TRAIN_CONFIGS: dict[str, TrainConfig] = {
    "paper": TrainConfig(batch_size=6, lr=1e-4, warmup_steps=1000, max_steps=2_400_000),
    "cpu-small": TrainConfig(batch_size=2, max_steps=5000),  # shipped run: see assets/weights/cpu-small/TRAINING.md
    "tiny": TrainConfig(batch_size=2, warmup_steps=2, max_steps=20),
}


def get_config(name: str) -> ModelConfig:
    """The named :class:`ModelConfig`; raises :class:`ModelError` for unknown names."""
    try:
        return CONFIGS[name]
    except KeyError:
        raise ModelError(f"unknown model configuration {name!r}; choose one of {', '.join(CONFIGS)}") from None
