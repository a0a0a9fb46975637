"""Topology summary of a mesh as stored with each mesh record and returned by the API.

Kept free of heavy imports so the API layer and storage can both use it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TOPOLOGY_KEYS", "topology_dict"]

TOPOLOGY_KEYS = (
    "n_vertices",
    "n_faces",
    "genus",
    "n_boundaries",
    "n_components",
    "euler_characteristic",
    "area",
)


def topology_dict(obj: Any) -> dict[str, Any]:
    """The :data:`TOPOLOGY_KEYS` attributes of ``obj`` (a ``SurfaceMesh`` or a mesh row) as a
    dict in that order: ints, and ``area`` a float (squared length unit of the mesh)."""
    out: dict[str, Any] = {k: int(getattr(obj, k)) for k in TOPOLOGY_KEYS if k != "area"}
    out["area"] = float(obj.area)
    return out
