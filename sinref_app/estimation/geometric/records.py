"""Typed records of the global alignment: seeds (where a pose came from) and candidates (a
refined, scored pose), and the plain candidate records handed to a re-ranker above this layer.

A seed's :attr:`Seed.name` is the string the estimator has always reported (``prior``, ``fpfh``,
``fpfh-mutual``, ``sift``, ``rest90``, ``box12``, ``box12-icp``, ``boxface3``, ``grid5``,
``sift+flip1``, ``box12-icp+rot4``, ...) and :meth:`Seed.parse` reads one back.
"""

from __future__ import annotations

import dataclasses
import enum
import re
from dataclasses import dataclass

import numpy as np

from sinref_app.estimation.scoring import PoseScore


class SeedKind(enum.Enum):
    """Where a seed pose comes from; the value is its name's stem."""

    PRIOR = "prior"  # the reference rotation at the query centroid
    FPFH_MUTUAL = "fpfh-mutual"  # FPFH matches with the mutual filter + RANSAC
    FPFH = "fpfh"  # all FPFH matches + RANSAC
    SIFT = "sift"  # SIFT matches + RANSAC
    REST = "rest"  # the reference face down on the query's support plane (index: yaw, whole degrees)
    BOX = "box"  # the annotated box resting on a face on the query plane (index: hypothesis)
    BOXFACE = "boxface"  # the box behind the query's seen face (index: hypothesis)
    GRID = "grid"  # the rotation grid (index: grid rotation)
    FLIP = "flip"  # round 2: a 180-degree turn of the parent candidate (index: turn)
    ROT = "rot"  # round 2: a small rotation of the parent candidate (index: rotation)


#: kinds whose seeds carry an index in their name
INDEXED_KINDS = frozenset({SeedKind.REST, SeedKind.BOX, SeedKind.BOXFACE, SeedKind.GRID, SeedKind.FLIP, SeedKind.ROT})
#: the box resting poses, which stay candidates unrefined next to their ICP-refined twins
BOX_KINDS = frozenset({SeedKind.BOX, SeedKind.BOXFACE})
#: round-2 turns of a candidate (they have a parent)
TURN_KINDS = frozenset({SeedKind.FLIP, SeedKind.ROT})

_BASE = re.compile(r"(prior|fpfh-mutual|fpfh|sift|rest|boxface|box|grid)(\d+)?(-icp)?")
_TURN = re.compile(r"(flip|rot)(\d+)")


@dataclass(frozen=True, eq=False)
class Seed:
    """A seed pose of the global alignment.

    ``T_obj2cam`` (4x4, metres, object -> query camera) is the pose ICP starts from (None for a
    seed read back from its name alone); ``parent`` is the candidate seed a round-2 turn
    (``FLIP``, ``ROT``) was made from; ``refined`` marks the ICP-refined twin (``-icp``) of a box
    resting pose that also stays a candidate as it is."""

    kind: SeedKind
    T_obj2cam: np.ndarray | None = None
    index: int | None = None
    parent: Seed | None = None
    refined: bool = False

    def __post_init__(self) -> None:
        if (self.index is not None) != (self.kind in INDEXED_KINDS):
            raise ValueError(f"a {self.kind.value} seed {'needs' if self.kind in INDEXED_KINDS else 'has no'} index")
        if (self.parent is not None) != (self.kind in TURN_KINDS):
            raise ValueError(f"a {self.kind.value} seed {'needs' if self.kind in TURN_KINDS else 'has no'} parent")
        if self.refined and self.kind not in BOX_KINDS:
            raise ValueError(f"only box resting seeds have a refined twin, not {self.kind.value}")

    @property
    def name(self) -> str:
        """The seed's name as the estimator reports it (``box12-icp``, ``sift+flip1``, ...)."""
        if self.parent is not None:
            return f"{self.parent.name}+{self.kind.value}{self.index}"
        return f"{self.kind.value}{'' if self.index is None else self.index}{'-icp' if self.refined else ''}"

    @property
    def kept_unrefined(self) -> bool:
        """A box resting pose straight from its generator: it stays a candidate as it is, next to
        its ICP-refined twin (where the views barely overlap, ICP drags it off)."""
        return self.kind in BOX_KINDS and not self.refined

    def at(self, T_obj2cam: np.ndarray) -> Seed:
        """The same seed starting from another pose (a candidate refined again)."""
        return dataclasses.replace(self, T_obj2cam=T_obj2cam)

    @classmethod
    def parse(cls, name: str, T_obj2cam: np.ndarray | None = None) -> Seed:
        """The seed named ``name`` (inverse of :attr:`name`); ValueError for a name no generator makes."""
        base, *turns = name.split("+")
        m = _BASE.fullmatch(base)
        if m is None:
            raise ValueError(f"not a seed name: {name!r}")
        seed = cls(SeedKind(m[1]), None if turns else T_obj2cam, None if m[2] is None else int(m[2]), refined=m[3] is not None)
        for k, turn in enumerate(turns):
            t = _TURN.fullmatch(turn)
            if t is None:
                raise ValueError(f"not a seed name: {name!r}")
            seed = cls(SeedKind(t[1]), T_obj2cam if k == len(turns) - 1 else None, int(t[2]), parent=seed)
        return seed


@dataclass(frozen=True, eq=False)
class Candidate:
    """A refined and scored pose: ``T_obj2cam`` (4x4, metres, object -> query camera, after ICP)
    from ``seed``, its :class:`PoseScore` and ``rank`` (= ``score.rank``, what candidates are
    ordered by)."""

    seed: Seed
    rank: float
    T_obj2cam: np.ndarray
    score: PoseScore

    @property
    def name(self) -> str:
        """The seed's name."""
        return self.seed.name

    def as_seed(self) -> Seed:
        """This candidate as a seed of the next round (same seed, starting from its pose)."""
        return self.seed.at(self.T_obj2cam)

    def as_record(self) -> dict:
        """The plain record of :func:`candidate_records`."""
        return {"name": self.name, "rank": float(self.rank), "T_obj2cam": np.array(self.T_obj2cam, dtype=np.float64),
                "score": self.score}


def candidate_records(candidates: list[Candidate], at_most: int) -> list[dict]:
    """The refined candidates of the global alignment, best rank first, as plain records for a
    re-ranker above this layer (the learned verifier): ``name`` (seed), ``rank``
    (:attr:`PoseScore.rank`), ``T_obj2cam`` (4x4 float64, metres, object -> query camera, after
    ICP, before the loop's WSVD refinement) and ``score`` (:class:`PoseScore`)."""
    return [c.as_record() for c in candidates[:at_most]]
