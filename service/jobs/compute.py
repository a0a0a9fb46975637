"""The one place where the service calls the solver: mesh -> descriptors.

Workers (and the search endpoint) call :func:`describe_mesh`; configuration JSON from the
settings or the database is turned back into a ``DescriptorConfig`` by :func:`load_config`.

>>> cfg = load_config(None)
>>> load_config(cfg.to_json()).config_hash == cfg.config_hash
True
"""

from __future__ import annotations

from typing import Any

from solver import Descriptor, DescriptorConfig, describe

__all__ = ["Descriptor", "DescriptorConfig", "describe_mesh", "load_config"]


def load_config(config_json: str | None = None) -> DescriptorConfig:
    """The descriptor configuration from its JSON, or the documented default when None."""
    if config_json is None:
        return DescriptorConfig()
    return DescriptorConfig.from_json(config_json)


def describe_mesh(mesh: Any, config: DescriptorConfig) -> Descriptor:
    """Compute the descriptor of ``mesh`` under ``config``.

    Parameters
    ----------
    mesh : solver.mesh.SurfaceMesh or solver.solid.TetMesh
        A validated surface, or a tetrahedral solid (phases across the generators of
        H_2(M, dM), :func:`solver.solid_descriptors.describe_solid`).
    config : DescriptorConfig

    Returns
    -------
    Descriptor
        ``.kinds``, ``.vector(kind)`` (float32, fixed length per config and kind),
        ``.spectrum_json()``, ``.to_bytes()``.
    """
    from solver.solid import TetMesh

    if isinstance(mesh, TetMesh):
        from solver.solid_descriptors import describe_solid

        return describe_solid(mesh, config)
    return describe(mesh, config)
