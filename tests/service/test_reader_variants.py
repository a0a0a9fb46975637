"""Reader conformance: every valid OBJ, OFF, PLY and STL variant of the corpus
(:mod:`tests.service.reader_variants`) gives the surface it was written from, and the same
triangles as trimesh's reading wherever trimesh reads it."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import trimesh

from service.ingest.loader import MeshLoadError, parse_mesh
from tests.service.reader_variants import (
    CUBE_QUADS,
    CUBE_V,
    SPHERE_F,
    SPHERE_V,
    fan,
    triangles,
    variants,
)

VARIANTS = variants()
CUBE = triangles(CUBE_V, fan(CUBE_QUADS))
SPHERE = triangles(SPHERE_V, SPHERE_F)


def _trimesh(data: bytes, file_type: str) -> np.ndarray | None:
    """trimesh's triangles of the file, or None when trimesh does not read it as a mesh."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mesh = trimesh.load(io.BytesIO(data), file_type=file_type, process=False, force="mesh")
    except Exception:
        return None
    if len(mesh.faces) == 0:
        return None
    return triangles(mesh.vertices, mesh.faces)


@pytest.mark.parametrize(("name", "file_type", "data"), VARIANTS, ids=[v[0] for v in VARIANTS])
def test_every_variant_reads_as_the_surface_it_was_written_from(name, file_type, data):
    loaded = parse_mesh(data, f"mesh.{file_type}")
    assert loaded.format == file_type
    assert loaded.repairs == {}  # valid files are used as stored
    ours = triangles(loaded.mesh.vertices, loaded.mesh.faces)
    expected = SPHERE if ours.shape[0] == SPHERE.shape[0] else CUBE
    np.testing.assert_allclose(ours, expected, atol=1e-6)
    theirs = _trimesh(data, file_type)
    if theirs is not None:
        np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_trimesh_reads_most_of_the_corpus():
    """The comparison above is with trimesh wherever it can be: it must be most of the corpus
    (trimesh misreads OBJ with tab separators and refuses mixed polygon sizes in binary PLY)."""
    read = [name for name, ft, data in VARIANTS if _trimesh(data, ft) is not None]
    assert len(read) >= len(VARIANTS) - 5, sorted(set(v[0] for v in VARIANTS) - set(read))


def test_an_obj_with_only_comments_is_an_empty_mesh():
    for data in (b"# exported\n# nothing here\n", b"#\n\n   \n# x\r\n"):
        with pytest.raises(MeshLoadError) as info:
            parse_mesh(data, "empty.obj")
        assert info.value.code == "empty_mesh" and "only comments" in info.value.message


def test_binary_ply_mixed_polygons_are_read_per_run_of_one_size():
    from tests.service.reader_variants import _ply

    xyz = [("x", "float"), ("y", "float"), ("z", "float")]
    # alternating sizes: a new layout at every record
    polys = [q if i % 2 else q[:3] for i, q in enumerate(CUBE_QUADS.tolist())]
    polys += [[q[0], q[2], q[3]] for i, q in enumerate(CUBE_QUADS.tolist()) if i % 2 == 0]
    for enc in ("binary_little_endian", "binary_big_endian"):
        data = _ply(enc, xyz, [("uchar", "int", "vertex_indices")], CUBE_V, polys)
        np.testing.assert_allclose(triangles(*_vf(parse_mesh(data))), CUBE, atol=1e-6)
        for cut in (len(data) - 3, len(data) - 20):
            with pytest.raises(MeshLoadError) as info:
                parse_mesh(data[:cut])
            assert info.value.code == "invalid_mesh" and "truncated" in info.value.message
        with pytest.raises(MeshLoadError) as info:
            parse_mesh(data + b"\x00" * 7)
        assert info.value.code == "invalid_mesh" and "extra bytes" in info.value.message


def _vf(loaded):
    return loaded.mesh.vertices, loaded.mesh.faces


def test_binary_ply_list_lengths_beyond_the_data_are_refused_at_once():
    import struct
    import time

    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 2\n"
        b"property list uint int vertex_indices\nend_header\n"
    )
    body = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    body += struct.pack("<I3i", 3, 0, 1, 2) + struct.pack("<I", 4_000_000_000) + b"\x00" * 16
    start = time.process_time()
    with pytest.raises(MeshLoadError) as info:
        parse_mesh(head + body)
    assert info.value.code == "invalid_mesh" and "truncated" in info.value.message
    assert time.process_time() - start < 1.0


def test_binary_ply_vertices_with_a_list_property_of_varying_length():
    import struct

    head = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\n"
        b"property list uchar int tags\nproperty float y\nproperty float z\n"
        b"element face 4\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = b"".join(
        struct.pack(">f", x)
        + struct.pack(">B", i % 2)
        + struct.pack(">" + "i" * (i % 2), *([7] * (i % 2)))
        + struct.pack(">2f", y, z)
        for i, (x, y, z) in enumerate(TET.tolist())
    )
    for f in TET_FACES:
        body += struct.pack(">B3i", 3, *f)
    mesh = parse_mesh(head + body).mesh
    np.testing.assert_array_equal(mesh.vertices, TET)
    assert mesh.n_faces == 4 and mesh.n_boundaries == 0


TET = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TET_FACES = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
