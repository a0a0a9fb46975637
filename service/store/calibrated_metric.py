"""A metric calibrated on the collection, without labels: one scale per descriptor block.

The calibrated kinds (:data:`solver.blocks.CALIBRATED_KINDS`) concatenate blocks of unlike
units (eigenvalues, heat features, squared conductances, a handle count). Searched as they are,
whichever block happens to spread most decides the ranking. A collection's calibration divides
each block by its *typical distance over that collection*, so that every block weighs alike:

    scale_b = 1 / max(mean_{i<j} |x_i,b - x_j,b|, floor_b)

over the collection's stored vectors (no label is read); ``floor_b``
(:data:`solver.blocks.BLOCK_FLOORS`) keeps a block that is zero on most meshes (genus 0) from
being amplified by its rarity: a thin strap on one of many genus-0 shapes is not the largest
difference of the collection. A block that is constant over the collection (all genus 0)
keeps scale 1: it adds the same to every mesh.

The calibration is a diagonal scaling applied to the stored and the queried vectors alike, so
exact search, hnswlib, faiss and pgvector all search one metric. Each (collection, kind,
config hash) has its own, stored with a version that grows with every recomputation
(:mod:`service.store.calibrations`): computed again as the collection grows, frozen once it has
:data:`FREEZE_MESHES` meshes (recomputed only by ``phasedna calibrate``), and the identity (the
raw vectors, weighted as the configuration says) below :data:`MIN_MESHES`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from solver.blocks import BLOCK_FLOORS, CALIBRATED_KINDS, Block

#: Below this many meshes a collection searches the raw vectors (scale 1 everywhere).
MIN_MESHES = 8
#: From this many meshes on the calibration is frozen (recomputed by ``phasedna calibrate``).
FREEZE_MESHES = 200
#: Rows a calibration is measured on at most (an even sample of a larger collection).
SAMPLE_ROWS = 2000
#: How the scales are measured (stored with each calibration).
METHOD = "block-mean-distance"


@dataclass(frozen=True)
class BlockScale:
    """The scale of one block: the vector's ``[start, stop)`` is multiplied by ``scale``."""

    name: str
    start: int
    stop: int
    scale: float
    mean_distance: float
    floor: float

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "start": self.start,
            "stop": self.stop,
            "scale": self.scale,
            "mean_distance": self.mean_distance,
            "floor": self.floor,
        }


@dataclass(frozen=True)
class Calibration:
    """The diagonal metric of one (collection, kind, config hash).

    Attributes
    ----------
    collection, kind, config_hash : str
    version : int
        Grows by one with every recomputation (0: the default, never stored).
    n_meshes : int
        Meshes it was measured on (0 for the default).
    frozen : bool
        True once measured on FREEZE_MESHES or more meshes (or by ``phasedna calibrate``).
    method : str
    blocks : tuple of BlockScale
    """

    collection: str
    kind: str
    config_hash: str
    version: int
    n_meshes: int
    frozen: bool
    method: str
    blocks: tuple[BlockScale, ...]

    @property
    def dim(self) -> int:
        return self.blocks[-1].stop if self.blocks else 0

    @property
    def is_identity(self) -> bool:
        return all(b.scale == 1.0 for b in self.blocks)

    def scales(self) -> np.ndarray:
        """(dim,) float64 diagonal of the metric."""
        out = np.ones(self.dim)
        for b in self.blocks:
            out[b.start : b.stop] = b.scale
        return out

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``x`` (..., dim) in the calibrated metric, float32 (what is searched)."""
        a = np.asarray(x)
        if a.shape[-1] != self.dim:
            raise ValueError(
                f"vector has {a.shape[-1]} values but the calibration of {self.kind!r} in "
                f"collection {self.collection!r} has {self.dim}; compute the query with the "
                "same configuration"
            )
        if self.is_identity:
            return np.asarray(a, dtype=np.float32)
        scaled: np.ndarray = (a.astype(np.float64) * self.scales()).astype(np.float32)
        return scaled

    def to_json(self) -> dict[str, Any]:
        return {
            "collection": self.collection,
            "kind": self.kind,
            "config_hash": self.config_hash,
            "version": self.version,
            "n_meshes": self.n_meshes,
            "frozen": self.frozen,
            "method": self.method,
            "blocks": [b.to_json() for b in self.blocks],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Calibration:
        return cls(
            collection=str(d["collection"]),
            kind=str(d["kind"]),
            config_hash=str(d["config_hash"]),
            version=int(d["version"]),
            n_meshes=int(d["n_meshes"]),
            frozen=bool(d["frozen"]),
            method=str(d["method"]),
            blocks=tuple(BlockScale(**b) for b in d["blocks"]),
        )


def mean_pairwise_distance(x: np.ndarray) -> float:
    """Mean Euclidean distance over the unordered pairs of rows of ``x`` (n, d); 0 for n < 2."""
    a = np.asarray(x, dtype=np.float64)
    n = len(a)
    if n < 2:
        return 0.0
    sq = np.einsum("ij,ij->i", a, a)
    total = 0.0
    for s in range(0, n, 512):  # bounded (512, n) blocks of the distance matrix
        d2 = sq[s : s + 512, None] + sq[None, :] - 2.0 * (a[s : s + 512] @ a.T)
        total += float(np.sqrt(np.maximum(d2, 0.0)).sum())
    # the diagonal's rounding residue is at most a few ulps of |x|^2 per row: negligible
    return total / (n * (n - 1))


def even_sample(n: int, limit: int = SAMPLE_ROWS) -> np.ndarray:
    """At most ``limit`` row indices spread evenly over ``range(n)`` (deterministic)."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(np.int64))


def identity(collection: str, kind: str, config_hash: str, blocks: Sequence[Block]) -> Calibration:
    """The default calibration: scale 1 on every block (version 0, never stored)."""
    scales = tuple(BlockScale(b.name, b.start, b.stop, 1.0, 0.0, 0.0) for b in blocks)
    return Calibration(collection, kind, config_hash, 0, 0, False, METHOD, scales)


def measure(
    collection: str,
    kind: str,
    config_hash: str,
    blocks: Sequence[Block],
    vectors: np.ndarray,
    version: int,
    *,
    frozen: bool | None = None,
) -> Calibration:
    """The calibration of ``kind`` measured on a collection's raw stored ``vectors`` (n, dim).

    Kinds outside :data:`CALIBRATED_KINDS`, and collections of fewer than MIN_MESHES meshes, get
    the identity (with this ``version``). ``frozen`` defaults to ``n >= FREEZE_MESHES``.
    """
    x = np.asarray(vectors, dtype=np.float64)
    n = len(x)
    if x.ndim != 2 or (n and x.shape[1] != blocks[-1].stop):
        raise ValueError(
            f"vectors of shape {x.shape} do not match the blocks of {kind!r} "
            f"(length {blocks[-1].stop})"
        )
    frozen = n >= FREEZE_MESHES if frozen is None else frozen
    if kind not in CALIBRATED_KINDS or n < MIN_MESHES:
        base = identity(collection, kind, config_hash, blocks)
        return Calibration(collection, kind, config_hash, version, n, frozen, METHOD, base.blocks)
    x = x[even_sample(n)]
    out = []
    for b in blocks:
        mpd = mean_pairwise_distance(x[:, b.start : b.stop])
        floor = float(BLOCK_FLOORS.get(b.name, 0.0))
        unit = max(mpd, floor)
        scale = 1.0 / unit if unit > 0 and np.isfinite(unit) else 1.0
        out.append(BlockScale(b.name, b.start, b.stop, scale, mpd, floor))
    return Calibration(collection, kind, config_hash, version, n, frozen, METHOD, tuple(out))
