"""The one place where the service calls the solver: mesh -> descriptors.

:func:`describe_mesh` turns a validated :class:`solver.mesh.SurfaceMesh` into a ``Descriptor``
for a ``DescriptorConfig``. When the solver exports ``DescriptorConfig``, ``Descriptor`` and
``describe`` (``from solver import ...`` or ``solver.descriptors``) those are used. Otherwise a
provisional phase-0 implementation below stands in with the same interface: the first ``k``
non-zero eigenvalues of the P1 Laplace-Beltrami operator (area-normalised Shape-DNA) and the heat
trace at dimensionless times (a global HKS summary). ``PROVISIONAL`` says which one is active.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

try:  # the solver's implementation, once it exists
    from solver import Descriptor, DescriptorConfig, describe  # type: ignore[attr-defined]

    PROVISIONAL = False
except ImportError:
    try:
        from solver.descriptors import (  # type: ignore[import-not-found,no-redef]
            Descriptor,
            DescriptorConfig,
            describe,
        )

        PROVISIONAL = False
    except ImportError:
        PROVISIONAL = True

__all__ = [
    "PROVISIONAL",
    "Descriptor",
    "DescriptorConfig",
    "describe_mesh",
    "load_config",
]


if PROVISIONAL:
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    _VERSION = "provisional-1"

    @dataclass(frozen=True)
    class DescriptorConfig:  # type: ignore[no-redef]
        """Provisional descriptor configuration (phase 0 only).

        Parameters
        ----------
        k : int
            Number of non-zero eigenvalues in the Shape-DNA vector.
        hks_times : tuple of float
            Dimensionless heat-trace times ``t * area`` (log-spaced by default).
        """

        k: int = 16
        hks_times: tuple[float, ...] = field(
            default_factory=lambda: tuple(float(t) for t in np.geomspace(0.01, 1.0, 8))
        )

        def __post_init__(self) -> None:
            if not 1 <= int(self.k) <= 500:
                raise ValueError(f"k={self.k} is outside 1 .. 500")
            times = tuple(float(t) for t in self.hks_times)
            if not times or min(times) <= 0:
                raise ValueError(f"hks_times={times} must be non-empty and positive")
            object.__setattr__(self, "k", int(self.k))
            object.__setattr__(self, "hks_times", times)

        @property
        def version(self) -> str:
            return _VERSION

        def to_json(self) -> str:
            d = asdict(self)
            d["hks_times"] = list(self.hks_times)
            d["version"] = _VERSION
            return json.dumps(d, sort_keys=True, separators=(",", ":"))

        @classmethod
        def from_json(cls, s: str) -> DescriptorConfig:
            d = json.loads(s)
            d.pop("version", None)
            d["hks_times"] = tuple(d.get("hks_times", ()))
            return cls(**d)

        @property
        def config_hash(self) -> str:
            return hashlib.sha256(self.to_json().encode()).hexdigest()

    class Descriptor:  # type: ignore[no-redef]
        """Provisional descriptor: phase-0 spectrum, Shape-DNA and heat trace."""

        kinds: tuple[str, ...] = ("shapedna", "hks")

        def __init__(
            self,
            config_json: str,
            eigenvalues: np.ndarray,
            vectors: dict[str, np.ndarray],
            topology: dict[str, Any],
        ) -> None:
            self.config_json = config_json
            self.eigenvalues = np.asarray(eigenvalues, dtype=np.float64)
            self._vectors = {k: np.asarray(v, dtype=np.float32) for k, v in vectors.items()}
            self.topology = dict(topology)

        def vector(self, kind: str) -> np.ndarray:
            if kind not in self._vectors:
                raise KeyError(f"unknown descriptor kind {kind!r}; known: {self.kinds}")
            return self._vectors[kind].copy()

        def spectrum_json(self) -> dict[str, Any]:
            return {
                "phases": [[]],
                "eigenvalues": [self.eigenvalues.tolist()],
                "families": [],
            }

        def to_bytes(self) -> bytes:
            buf = io.BytesIO()
            meta = json.dumps({"config": self.config_json, "topology": self.topology})
            np.savez(
                buf,
                meta=np.frombuffer(meta.encode(), dtype=np.uint8),
                eigenvalues=self.eigenvalues,
                **{f"v_{k}": v for k, v in self._vectors.items()},
            )
            return buf.getvalue()

        @classmethod
        def from_bytes(cls, b: bytes) -> Descriptor:
            with np.load(io.BytesIO(b), allow_pickle=False) as z:
                meta = json.loads(z["meta"].tobytes().decode())
                vectors = {k[2:]: z[k] for k in z.files if k.startswith("v_")}
                return cls(meta["config"], z["eigenvalues"], vectors, meta["topology"])

    def _p1_matrices(x: np.ndarray, f: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """Cotangent stiffness and consistent mass, any ambient dimension."""
        n = x.shape[0]
        e0 = x[f[:, 2]] - x[f[:, 1]]  # opposite vertex 0
        e1 = x[f[:, 0]] - x[f[:, 2]]
        e2 = x[f[:, 1]] - x[f[:, 0]]
        l0, l1, l2 = (e0 * e0).sum(1), (e1 * e1).sum(1), (e2 * e2).sum(1)
        d01, d12, d20 = (e0 * e1).sum(1), (e1 * e2).sum(1), (e2 * e0).sum(1)
        area = 0.5 * np.sqrt(np.maximum(l1 * l2 - d12 * d12, 0.0))
        # stiffness K_ab = (e_a . e_b) / (4 area)
        g = np.stack([l0, l1, l2, d01, d12, d20], axis=1) / (4 * area)[:, None]
        rows, cols, kv, mv = [], [], [], []
        pairs = [(0, 0, 0), (1, 1, 1), (2, 2, 2), (0, 1, 3), (1, 2, 4), (2, 0, 5)]
        for a, b, j in pairs:
            for p, q in ((a, b), (b, a)) if a != b else ((a, b),):
                rows.append(f[:, p])
                cols.append(f[:, q])
                kv.append(g[:, j])
                mv.append(area / (6.0 if a == b else 12.0))
        r, c = np.concatenate(rows), np.concatenate(cols)
        K = sp.csr_matrix((np.concatenate(kv), (r, c)), shape=(n, n))
        M = sp.csr_matrix((np.concatenate(mv), (r, c)), shape=(n, n))
        return K, M

    def describe(mesh: Any, config: DescriptorConfig) -> Descriptor:  # type: ignore[no-redef]
        """Provisional phase-0 descriptor of ``mesh`` (see module docstring)."""
        x = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        # one zero eigenvalue (constant mode) per component, closed or Neumann boundary
        n_zero = int(mesh.n_components)
        K, M = _p1_matrices(x, f)
        area = float(mesh.area)
        want = min(config.k + n_zero, x.shape[0] - 1)
        sigma = -1e-3 / area
        v0 = np.ones(x.shape[0])
        lam = eigsh(K, k=want, M=M, sigma=sigma, which="LM", v0=v0, return_eigenvectors=False)
        lam = np.sort(np.maximum(lam, 0.0))
        norm = lam * area
        dna = np.zeros(config.k, dtype=np.float64)
        nz = norm[n_zero:]
        dna[: nz.size] = nz
        t = np.asarray(config.hks_times)
        heat = np.exp(-np.outer(t, nz)).sum(axis=1)
        topology = mesh.topology() if callable(getattr(mesh, "topology", None)) else {}
        return Descriptor(config.to_json(), lam, {"shapedna": dna, "hks": heat}, topology)


def load_config(config_json: str | None = None) -> DescriptorConfig:
    """The descriptor configuration from its JSON, or the documented default when None."""
    if config_json is None:
        return DescriptorConfig()
    return DescriptorConfig.from_json(config_json)


def describe_mesh(mesh: Any, config: DescriptorConfig) -> Descriptor:
    """Compute the descriptor of ``mesh`` under ``config``.

    Parameters
    ----------
    mesh : solver.mesh.SurfaceMesh
        A validated mesh.
    config : DescriptorConfig

    Returns
    -------
    Descriptor
        ``.kinds``, ``.vector(kind)`` (float32, fixed length per config and kind),
        ``.spectrum_json()``, ``.to_bytes()``.
    """
    return describe(mesh, config)
