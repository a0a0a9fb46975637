"""The descriptor of one mesh as stored: its vectors and the grid spectra they came from, their
JSON and compressed archive forms, and the retrieval distance of two descriptors."""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from ..blocks import Block, all_blocks
from ..phase_grid import Family
from .config import DescriptorConfig


@dataclass(frozen=True, eq=False)
class Descriptor:
    """Descriptor vectors of one mesh, with the grid spectra they came from.

    Attributes
    ----------
    config : DescriptorConfig
    vectors : dict kind -> (length,) float32
    topology : dict (n_vertices, n_faces, genus, n_boundaries, n_components,
        euler_characteristic, area)
    phases : (S, n_cuts) grid phases in radians (n_cuts = generators actually used)
    eigenvalues : (S, k_raw) raw eigenvalues (1 / length^2, zeros included)
    error_bounds : (S, k_raw) certified relative error bounds
    families : list of dicts {"generator", "rows", "betas"}
    cut_lengths : lengths of the generators used
    solve_paths : per grid point, how it was solved (:attr:`solver.PhaseGrid.solve_paths`)
    """

    config: DescriptorConfig
    vectors: dict[str, np.ndarray]
    topology: dict[str, Any]
    phases: np.ndarray
    eigenvalues: np.ndarray
    error_bounds: np.ndarray
    families: list[dict[str, Any]] = field(default_factory=list)
    cut_lengths: list[float] = field(default_factory=list)
    solve_paths: list[str] = field(default_factory=list)

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(self.vectors)

    @property
    def blocks(self) -> dict[str, tuple[Block, ...]]:
        """Named blocks (slice and meaning) of every kind (:func:`solver.blocks.kind_blocks`)."""
        return {k: v for k, v in all_blocks(self.config).items() if k in self.vectors}

    def vector(self, kind: str) -> np.ndarray:
        """The float32 vector of ``kind``; KeyError names the available kinds."""
        try:
            return self.vectors[kind]
        except KeyError:
            raise KeyError(
                f"unknown descriptor kind {kind!r}; available: {', '.join(self.kinds)}"
            ) from None

    def spectrum_json(self) -> dict[str, Any]:
        return {
            "phases": self.phases.tolist(),
            "eigenvalues": self.eigenvalues.tolist(),
            "error_bounds": self.error_bounds.tolist(),
            "families": self.families,
            "cut_lengths": self.cut_lengths,
            "topology": self.topology,
            "solve_paths": self.solve_paths,
            "max_error_bound": float(self.error_bounds.max(initial=0.0)),
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "config": json.loads(self.config.to_json()),
            "config_hash": self.config.config_hash,
            "vectors": {k: v.tolist() for k, v in self.vectors.items()},
            "blocks": {k: [b.to_json() for b in bs] for k, bs in self.blocks.items()},
            **self.spectrum_json(),
        }

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        meta = {
            "config": self.config.to_json(),
            "topology": self.topology,
            "families": self.families,
            "cut_lengths": self.cut_lengths,
            "kinds": list(self.kinds),
            "solve_paths": self.solve_paths,
        }
        arrays = {f"v_{k}": v for k, v in self.vectors.items()}
        np.savez_compressed(
            buf,
            meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            phases=self.phases,
            eigenvalues=self.eigenvalues,
            error_bounds=self.error_bounds,
            **cast("dict[str, Any]", arrays),
        )
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Descriptor:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(z["meta"].tobytes().decode())
            return cls(
                config=DescriptorConfig.from_json(meta["config"]),
                vectors={k: z[f"v_{k}"].astype(np.float32) for k in meta["kinds"]},
                topology=meta["topology"],
                phases=z["phases"],
                eigenvalues=z["eigenvalues"],
                error_bounds=z["error_bounds"],
                families=meta["families"],
                cut_lengths=meta["cut_lengths"],
                solve_paths=list(meta.get("solve_paths", [])),
            )


def descriptor_distance(a: Any, b: Any, kind: str | None = None) -> float:
    """Retrieval distance of two descriptors (or two vectors) of one kind: Euclidean.

    ``a`` and ``b`` are :class:`Descriptor` (then ``kind`` is required) or 1-D arrays.
    """
    if isinstance(a, Descriptor) or isinstance(b, Descriptor):
        if kind is None:
            raise ValueError("pass kind= when comparing Descriptor objects")
        a = a.vector(kind) if isinstance(a, Descriptor) else a
        b = b.vector(kind) if isinstance(b, Descriptor) else b
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(
            f"descriptor vectors have different lengths {x.shape} and {y.shape}; "
            "they come from different configs or kinds"
        )
    return float(np.linalg.norm(x - y))


def packed_descriptor(
    cfg: DescriptorConfig,
    vectors: dict[str, np.ndarray],
    topology: dict[str, Any],
    phases: np.ndarray,
    eigenvalues: np.ndarray,
    error_bounds: np.ndarray,
    families: Sequence[Family],
    cut_lengths: Sequence[float],
    solve_paths: Sequence[str],
) -> Descriptor:
    """The :class:`Descriptor` of computed kind vectors (stored contiguous float32) and the grid
    they came from (``families`` as JSON-ready dicts)."""
    return Descriptor(
        config=cfg,
        vectors={k: np.ascontiguousarray(v, dtype=np.float32) for k, v in vectors.items()},
        topology=topology,
        phases=phases,
        eigenvalues=eigenvalues,
        error_bounds=error_bounds,
        families=[
            {"generator": f.generator, "rows": list(f.rows), "betas": list(f.betas)}
            for f in families
        ],
        cut_lengths=list(cut_lengths),
        solve_paths=list(solve_paths),
    )
