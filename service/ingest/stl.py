"""Stereolithography: binary (size must be 84 + 50 x the facet count) or ASCII (every facet
with three ``vertex`` lines, ending in ``endsolid``), read by trimesh's reader. Every facet
stores its own corners; merging them into a connected surface is the loader's next step."""

from __future__ import annotations

import io
import re
import struct
import warnings

import numpy as np

from service.ingest.errors import MeshLoadError, check_caps, invalid
from service.ingest.raw import RawMesh
from service.ingest.sniff import is_binary_stl

__all__ = ["parse_stl"]


def parse_stl(data: bytes, max_vertices: int | None, max_faces: int | None) -> RawMesh:
    """Facet corners (three per facet, not yet merged) of a binary or ASCII STL file."""
    from trimesh.exchange.stl import load_stl

    if is_binary_stl(data):
        (n_facets,) = struct.unpack_from("<I", data, 80)
    else:
        lower = data.lower()
        n_facets = lower.count(b"endfacet")
        if b"endsolid" not in lower:
            raise invalid("the ASCII STL file ends without 'endsolid': the file is truncated")
        n_corners = len(re.findall(rb"(?m)^\s*vertex\s", lower))
        if n_corners != 3 * n_facets:
            raise invalid(
                f"the ASCII STL file has {n_facets} facets but {n_corners} 'vertex' lines; every "
                "facet needs exactly 3 vertices"
            )
    check_caps(0, n_facets, None, max_faces, "the STL file")
    if n_facets == 0:
        raise MeshLoadError("empty_mesh", "the STL file has no facets")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            kwargs = load_stl(io.BytesIO(data))
    except Exception as exc:
        raise invalid(
            f"the STL file could not be read ({exc}); it is truncated or malformed"
        ) from None
    parts = list(kwargs["geometry"].values()) if "geometry" in kwargs else [kwargs]
    parts = [p for p in parts if "vertices" in p and len(p["vertices"])]
    if not parts:
        raise MeshLoadError("empty_mesh", "the STL file has no facets")
    v = np.concatenate([np.asarray(p["vertices"], dtype=np.float64) for p in parts])
    if v.shape[0] != 3 * n_facets:
        raise invalid(
            f"the STL file declares {n_facets} facets but {v.shape[0]} triangle corners were "
            "read; every facet needs exactly 3 vertices (truncated or malformed facet)"
        )
    faces = np.arange(v.shape[0], dtype=np.int64).reshape(-1, 3)
    return RawMesh(v, faces, v.shape[0], n_facets)
