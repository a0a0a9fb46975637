"""Record data shared by the storage-level test files."""

from __future__ import annotations

# topology of a tetrahedron surface, as ``Storage.add_mesh`` takes it (the mesh bytes in these
# tests are placeholders, so only the numbers matter)
TOPO = {
    "n_vertices": 4,
    "n_faces": 4,
    "genus": 0,
    "n_boundaries": 0,
    "n_components": 1,
    "euler_characteristic": 2,
    "area": 1.0,
}
