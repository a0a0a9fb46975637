"""Hostile-input tests for the mesh loader: every bad upload gets a clean, named error.

Meshes are built in code; nothing is read from disk except by the optional real-data test.
"""

from __future__ import annotations

import builtins
import bz2
import csv
import gzip
import io
import lzma
import os
import struct
import tarfile
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from service.batch.decimate import decimate
from service.ingest.loader import (
    DEFAULT_MERGE_TOL,
    ERROR_STATUS,
    MeshLoadError,
    mesh_to_bytes,
    parse_mesh,
    sniff_format,
)
from solver.mesh import SurfaceMesh

# ------------------------------------------------------------------------------------ meshes


def torus_grid(n: int = 16, m: int = 8, big: float = 1.0, small: float = 0.3):
    """Closed torus: n x m vertex grid, 2nm consistently oriented triangles."""
    u, v = np.meshgrid(2 * np.pi * np.arange(n) / n, 2 * np.pi * np.arange(m) / m, indexing="ij")
    ring = big + small * np.cos(v)
    verts = np.column_stack(
        [(ring * np.cos(u)).ravel(), (ring * np.sin(u)).ravel(), (small * np.sin(v)).ravel()]
    )
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    a = (i * m + j).ravel()
    b = (((i + 1) % n) * m + j).ravel()
    c = (((i + 1) % n) * m + (j + 1) % m).ravel()
    d = (i * m + (j + 1) % m).ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return verts, faces


def grid_quads(n: int = 3, m: int = 2):
    """Planar (n x m)-cell grid as quads: vertices ((n+1)(m+1), 3), quads (nm, 4), CCW."""
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(m + 1.0), indexing="ij")
    verts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    k = (i * (m + 1) + j).ravel()
    quads = np.column_stack([k, k + m + 1, k + m + 2, k + 1])
    return verts, quads


def cube():
    verts = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    quads = np.array(
        [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    )
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return verts, tris


def cylinder(n: int = 24, rows: int = 6, radius: float = 1.0, height: float = 2.0):
    """Open tube with two boundary circles at z = 0 and z = height."""
    t, z = np.meshgrid(
        2 * np.pi * np.arange(n) / n, np.linspace(0, height, rows + 1), indexing="ij"
    )
    verts = np.column_stack([radius * np.cos(t).ravel(), radius * np.sin(t).ravel(), z.ravel()])
    i, j = np.meshgrid(np.arange(n), np.arange(rows), indexing="ij")
    a = (i * (rows + 1) + j).ravel()
    b = (((i + 1) % n) * (rows + 1) + j).ravel()
    faces = np.concatenate([np.column_stack([a, b, b + 1]), np.column_stack([a, b + 1, a + 1])])
    return verts, faces


TRI_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


def expect_error(data: bytes, code: str, *words: str, **kwargs) -> MeshLoadError:
    """parse_mesh must raise MeshLoadError(code) whose message contains all ``words``."""
    with pytest.raises(MeshLoadError) as info:
        parse_mesh(data, **kwargs)
    err = info.value
    assert err.code == code, err.message
    assert err.status == ERROR_STATUS[code]
    for w in words:
        assert w.lower() in err.message.lower(), (w, err.message)
    return err


# ---------------------------------------------------------------------- refused uploads


def test_empty_upload():
    expect_error(b"", "empty_mesh", "empty")
    expect_error(b"  \n\t\n", "empty_mesh", "empty")


def test_status_codes_are_http_statuses():
    assert ERROR_STATUS["unsupported_format"] == 415
    assert ERROR_STATUS["too_large"] == 413
    for code in ("empty_mesh", "invalid_mesh", "non_manifold", "degenerate_faces"):
        assert ERROR_STATUS[code] == 422


def test_random_bytes_are_unsupported():
    data = np.random.default_rng(7).bytes(4000)
    assert sniff_format(data) is None
    expect_error(data, "unsupported_format", "OBJ, PLY, STL or OFF")


def test_plain_text_is_unsupported():
    expect_error(b"hello, this is not a mesh\n", "unsupported_format", "hello")


def _zip(payload: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("mesh.obj", payload)
    return buf.getvalue()


def _tar(payload: bytes) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as t:
        info = tarfile.TarInfo("mesh.obj")
        info.size = len(payload)
        t.addfile(info, io.BytesIO(payload))
    return buf.getvalue()


@pytest.mark.parametrize(
    ("pack", "word"),
    [
        (_zip, "zip archive"),
        (gzip.compress, "gzip"),
        (bz2.compress, "bzip2"),
        (lzma.compress, "xz"),
        (_tar, "tar archive"),
    ],
)
def test_archives_are_refused_even_when_named_obj(pack, word):
    data = pack(TRI_OBJ)
    assert sniff_format(data) is None
    err = expect_error(data, "unsupported_format", word, "archives", filename="model.obj")
    assert "'model.obj'" in err.message


def test_sniffing_ignores_the_filename():
    v, f = torus_grid()
    ply = mesh_to_bytes(v, f, "ply", binary=True)
    assert parse_mesh(ply, "mesh.obj").format == "ply"
    assert parse_mesh(TRI_OBJ, "mesh.stl").format == "obj"
    off = mesh_to_bytes(v, f, "off")
    assert parse_mesh(off, "x.ply").format == "off"
    # a binary STL whose 80-byte header happens to start with "solid" is still binary
    stl = bytearray(mesh_to_bytes(v, f, "stl", binary=True))
    stl[:80] = b"solid but actually binary".ljust(80)
    assert sniff_format(bytes(stl)) == "stl"
    assert parse_mesh(bytes(stl), "a.obj").mesh.genus == 1


def test_binary_off_is_refused_with_a_hint():
    expect_error(b"OFF BINARY\n" + b"\x00" * 40, "unsupported_format", "binary OFF")


# -------------------------------------------------------------------------- truncation


def test_truncated_binary_ply():
    v, f = torus_grid()
    data = mesh_to_bytes(v, f, "ply", binary=True)
    for cut in (len(data) - 1, len(data) - 20, len(data) // 2):
        expect_error(data[:cut], "invalid_mesh", "truncated")
    # extra bytes are as suspicious as missing ones
    expect_error(data + b"\x00\x00", "invalid_mesh", "truncated")


def test_truncated_ascii_ply():
    v, f = torus_grid()
    data = mesh_to_bytes(v, f, "ply")
    last_line = data[:-1].rfind(b"\n") + 1
    cuts = {
        "mid face line": len(data) - 4,
        "last line dropped": last_line,
        "vertex section": data.find(b"end_header") + 300,
    }
    for name, cut in cuts.items():
        err = expect_error(data[:cut], "invalid_mesh")
        assert "truncated" in err.message, (name, err.message)


def test_ply_header_without_end_header():
    expect_error(b"ply\nformat ascii 1.0\nelement vertex 3\n", "invalid_mesh", "end_header")


def test_ply_huge_claimed_counts_do_not_allocate():
    header = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\n"
        b"property float x\nproperty float y\nproperty float z\nelement face 2000000000000\n"
        b"property list uchar int vertex_indices\nend_header\n"
    )
    for data in (
        header + bytes(200),
        header.replace(b"binary_little_endian", b"ascii") + b"0 " * 50,
    ):
        tracemalloc.start()
        try:
            err = expect_error(data, "invalid_mesh", "1000000000000 vertex", "truncated")
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 20 * 2**20, f"peak {peak} bytes for a {len(data)}-byte upload"
        assert "header" in err.message
    # with caps the claim is refused as too large before anything is parsed
    expect_error(header, "too_large", "1000000000000 vertices", max_vertices=10**6)


def test_truncated_stl():
    v, f = cube()
    binary = mesh_to_bytes(v, f, "stl", binary=True)
    expect_error(binary[:-10], "invalid_mesh", "binary STL", "truncated")
    ascii_ = mesh_to_bytes(v, f, "stl")
    expect_error(ascii_[: len(ascii_) // 2], "invalid_mesh", "endsolid", "truncated")
    # a complete file with one facet missing its third vertex
    broken = ascii_.replace(b"vertex", b"vertx", 1)
    expect_error(broken, "invalid_mesh", "3 vertices")


def test_truncated_off():
    v, f = torus_grid()
    data = mesh_to_bytes(v, f, "off")
    last_line = data[:-1].rfind(b"\n") + 1
    expect_error(data[:last_line], "invalid_mesh", "truncated")
    expect_error(data[: last_line + 4], "invalid_mesh", "truncated line")
    expect_error(data[: len(data) // 2], "invalid_mesh", "truncated")
    # (a cut inside the very last number leaves a valid, shorter number: no text format can
    # tell that apart from an intact file)


def test_off_header_must_have_counts():
    expect_error(b"OFF\nthree one zero\n", "invalid_mesh", "two integers")


# ----------------------------------------------------------------------- bad contents


def test_obj_nan_coordinate():
    data = b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"
    expect_error(data, "invalid_mesh", "vertex 1", "non-finite", "nan")
    expect_error(data.replace(b"nan", b"inf"), "invalid_mesh", "non-finite")


def test_obj_non_number():
    expect_error(
        b"v 0 0 0\nv 1 0 zero\nv 0 1 0\nf 1 2 3\n", "invalid_mesh", "line 2", "'zero'", "number"
    )
    expect_error(TRI_OBJ.replace(b"f 1 2 3", b"f 1 2 3.5"), "invalid_mesh", "line 4", "integer")


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", ("references vertex 4", "3 vertices")),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", ("references vertex 3", "0..2")),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n", ("references vertex -1",)),
        (
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
            ("references vertex 7",),
        ),
    ],
)
def test_out_of_range_indices(data, words):
    expect_error(data, "invalid_mesh", *words)


def test_obj_negative_indices_are_relative():
    # each face refers back from the vertices defined so far (OBJ spec), interleaved
    rel = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3 -1 -2\n"
    absolute = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 1 1 0\nf 2 4 3\n"
    a, b = parse_mesh(rel).mesh, parse_mesh(absolute).mesh
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.faces, [[0, 1, 2], [1, 3, 2]])
    assert a.n_boundaries == 1 and a.area == pytest.approx(1.0)


def test_obj_relative_index_before_any_vertex_and_index_zero():
    expect_error(
        b"v 0 0 0\nv 1 0 0\nf -3 -2 -1\nv 0 1 0\n", "invalid_mesh", "relative index -3", "only 2"
    )
    expect_error(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "invalid_mesh", "index 0", "start at 1")


def test_face_with_too_few_vertices():
    expect_error(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "invalid_mesh", "2 vertices", "at least 3")
    expect_error(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", "invalid_mesh", "at least 3")


def test_non_manifold_edge():
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n"
    expect_error(data, "non_manifold", "edge (0, 1)", "3 faces")


def test_bow_tie():
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv -1 0 0\nv 0 -1 0\nf 1 2 3\nf 1 4 5\n"
    expect_error(data, "non_manifold", "vertex 0", "bow-tie", repair="strict")
    loaded = parse_mesh(data)  # repaired: the vertex is split, one copy per fan
    assert loaded.repairs == {"split_vertices": 1}
    assert (loaded.mesh.n_vertices, loaded.mesh.n_components) == (6, 2)


def test_degenerate_faces():
    # a collinear (zero-area) face closing two good triangles
    collinear = b"v 0 0 0\nv 1 0 0\nv 2 0 0\nv 1 1 0\nf 1 2 4\nf 2 3 4\nf 2 1 3\n"
    expect_error(collinear, "degenerate_faces", "zero area", repair="strict")
    loaded = parse_mesh(collinear)  # on the boundary: dropped, the surface is unchanged
    assert loaded.repairs == {"zero_area_faces": 1} and loaded.mesh.area == pytest.approx(1.0)
    # nothing left after the repair: refused as the file has it
    expect_error(TRI_OBJ.replace(b"f 1 2 3", b"f 1 2 2"), "degenerate_faces", "same vertex twice")


def test_point_cloud_has_no_faces():
    expect_error(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "empty_mesh", "no faces")
    v, _ = torus_grid()
    ply = mesh_to_bytes(v, np.zeros((0, 3), int), "ply")
    expect_error(ply, "empty_mesh", "no faces")


def test_caps_are_too_large():
    v, f = torus_grid()
    for fmt, binary in [
        ("obj", False),
        ("off", False),
        ("ply", False),
        ("ply", True),
        ("stl", True),
    ]:
        data = mesh_to_bytes(v, f, fmt, binary=binary)
        expect_error(data, "too_large", "faces", "limit of 100", max_faces=100)
        expect_error(data, "too_large", "vertices", "limit of 50", max_vertices=50)
        assert parse_mesh(data, max_faces=len(f), max_vertices=len(v)).mesh.n_faces == len(f)


def test_quads_count_against_the_face_cap_as_triangles():
    v, q = grid_quads(4, 4)  # 16 quads = 32 triangles
    data = mesh_to_bytes(v, q, "obj")
    expect_error(data, "too_large", "32 faces", max_faces=20)
    assert parse_mesh(data, max_faces=32).mesh.n_faces == 32


# ----------------------------------------------------------------------------- accepted


def test_quads_are_triangulated_in_every_polygon_format():
    v, q = grid_quads(3, 2)
    for fmt, binary in [("obj", False), ("off", False), ("ply", False), ("ply", True)]:
        loaded = parse_mesh(mesh_to_bytes(v, q, fmt, binary=binary))
        m = loaded.mesh
        assert loaded.counts.n_input_faces == 6
        assert m.n_faces == 12 and m.n_vertices == 12
        assert (m.genus, m.n_boundaries, m.n_components) == (0, 1, 1)
        assert m.area == pytest.approx(6.0)
        assert m.euler_characteristic == 1


def test_obj_with_texture_and_normal_corners_mixed_polygons():
    data = (
        b"# comment\r\nv 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\nv 2 0.5 0 # tip\r\n"
        b"vt 0 0\r\nvn 0 0 1\r\ns off\r\n"
        b"f 1/1/1 2/1/1 3/1/1 4/1/1\r\nf\t2//1  5//1 3//1\r\n"
    )
    m = parse_mesh(data).mesh
    assert m.n_faces == 3 and m.n_vertices == 5
    assert m.area == pytest.approx(1.5)


def test_mixed_polygons_in_ascii_ply_and_off():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0.5, 0]], float)
    rows = [[4, 0, 1, 2, 3], [3, 1, 4, 2]]
    off = "OFF\n5 2 0\n" + "\n".join(" ".join(map(str, r)) for r in [*v.tolist(), *rows]) + "\n"
    ply = (
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
        "property uchar red\nend_header\n"
        + "\n".join(" ".join(map(str, r)) for r in v.tolist())
        + "\n"
        + "\n".join(" ".join(map(str, [*r, 255])) for r in rows)
        + "\n"
    )
    for data in (off.encode(), ply.encode()):
        m = parse_mesh(data).mesh
        assert m.n_faces == 3 and m.area == pytest.approx(1.5)


@pytest.mark.parametrize("binary", [False, True])
def test_stl_cube_merges_into_a_closed_sphere(binary):
    v, f = cube()
    loaded = parse_mesh(mesh_to_bytes(v, f, "stl", binary=binary))
    m = loaded.mesh
    assert loaded.format == "stl"
    assert loaded.counts.n_input_vertices == 36 and loaded.counts.n_input_faces == 12
    assert loaded.counts.n_merged_vertices == 28
    assert (m.n_vertices, m.n_faces, m.n_boundaries, m.genus, m.euler_characteristic) == (
        8,
        12,
        0,
        0,
        2,
    )
    assert m.area == pytest.approx(6.0)


@pytest.mark.parametrize(
    ("fmt", "binary"),
    [("obj", False), ("off", False), ("ply", False), ("ply", True), ("stl", False), ("stl", True)],
)
def test_torus_round_trip_keeps_topology_and_geometry(fmt, binary):
    v, f = torus_grid(20, 10)
    loaded = parse_mesh(mesh_to_bytes(v, f, fmt, binary=binary))
    m = loaded.mesh
    assert loaded.format == fmt
    assert (m.genus, m.n_boundaries, m.n_components, m.n_faces, m.n_vertices) == (1, 0, 1, 400, 200)
    ref = SurfaceMesh(v, f)
    exact = not (fmt == "stl" and binary)  # binary STL stores float32
    if fmt != "stl":
        np.testing.assert_array_equal(m.faces, f)
        np.testing.assert_array_equal(m.vertices, v)
    else:
        # STL has no shared vertices: compare geometry up to the vertex order
        got = m.vertices[m.faces]
        want = v[f]
        np.testing.assert_allclose(got, want, rtol=0, atol=0 if exact else 1e-7)
    assert m.area == pytest.approx(ref.area, rel=0 if exact else 1e-6)


def test_vertex_merge_tolerance():
    v, f = cube()
    corners = v[f].reshape(-1, 3).copy()
    corners[5] += 1e-13  # one facet corner off by 1e-13 of a unit cube
    soup = np.arange(len(corners)).reshape(-1, 3)
    data = mesh_to_bytes(corners, soup, "ply")
    assert DEFAULT_MERGE_TOL * np.sqrt(3) > 1e-13
    merged = parse_mesh(data).mesh
    assert (merged.n_vertices, merged.n_boundaries) == (8, 0)
    # exact merging only: the displaced corner stays separate and opens two boundary edges
    exact = parse_mesh(data, merge_tol=0).mesh
    assert exact.n_vertices == 9 and exact.n_boundaries == 1


def test_merging_that_would_break_the_mesh_keeps_the_file_connectivity():
    # two triangles touching at one point, stored with separate vertices: valid as stored,
    # a bow-tie if the coincident vertices were merged
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 0\nv -1 0 0\nv 0 -1 0\nf 1 2 3\nf 4 5 6\n"
    loaded = parse_mesh(data)
    assert loaded.counts.n_merged_vertices == 0
    assert loaded.mesh.n_vertices == 6 and loaded.mesh.n_components == 2
    # STL has no connectivity of its own, so there the merge is final
    stl = mesh_to_bytes(loaded.mesh.vertices, loaded.mesh.faces, "stl")
    expect_error(stl, "non_manifold", "bow-tie", repair="strict")
    assert parse_mesh(stl).repairs == {"split_vertices": 1}  # repaired: split again


def test_utf8_byte_order_mark_is_skipped():
    bom = b"\xef\xbb\xbf"
    m = parse_mesh(bom + TRI_OBJ).mesh
    assert m.n_vertices == 3  # the first vertex line is not lost behind the mark
    off = bom + b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    assert parse_mesh(off).format == "off"


def test_big_endian_binary_ply():
    v, f = torus_grid()
    header = (
        "ply\nformat binary_big_endian 1.0\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", ">i4", (3,))])
    rec["n"], rec["i"] = 3, f
    data = header + v.astype(">f4").tobytes() + rec.tobytes()
    m = parse_mesh(data).mesh
    np.testing.assert_array_equal(m.faces, f)
    np.testing.assert_allclose(m.vertices, v.astype(np.float32))


def test_unreferenced_vertices_are_dropped():
    data = b"v 9 9 9\n" + TRI_OBJ.replace(b"f 1 2 3", b"f 2 3 4") + b"v 5 5 5\n"
    loaded = parse_mesh(data)
    assert loaded.counts.n_removed_unreferenced == 2 and loaded.counts.n_input_vertices == 5
    np.testing.assert_array_equal(loaded.mesh.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_inconsistent_orientation_is_repaired_or_reported():
    v, f = torus_grid()
    f = f.copy()
    f[[3, 40]] = f[[3, 40]][:, ::-1]
    data = mesh_to_bytes(v, f, "obj")
    loaded = parse_mesh(data)
    assert loaded.counts.n_flipped_faces == 2
    np.testing.assert_array_equal(loaded.mesh.faces, torus_grid()[1])
    expect_error(data, "invalid_mesh", "consistently oriented", orient=False)


def test_references_to_other_files_are_never_opened(monkeypatch):
    opened = []

    def no_open(*args, **kwargs):
        opened.append(args[0] if args else kwargs)
        raise AssertionError(f"the loader tried to open {args[0] if args else kwargs}")

    v, f = torus_grid()
    obj = b"mtllib /etc/passwd\nmtllib http://example.com/x.mtl\nusemtl root\n" + mesh_to_bytes(
        v, f, "obj"
    )
    ply_a = mesh_to_bytes(v, f, "ply").replace(
        b"comment phasedna mesh", b"comment TextureFile /etc/passwd"
    )
    ply_b = mesh_to_bytes(v, f, "ply", binary=True).replace(
        b"comment phasedna mesh", b"comment TextureFile /etc/passwd"
    )
    monkeypatch.setattr(builtins, "open", no_open)
    monkeypatch.setattr(io, "open", no_open)
    monkeypatch.setattr(os, "open", no_open)
    for data in (obj, ply_a, ply_b):
        assert parse_mesh(data).mesh.genus == 1
    assert opened == []


def test_parse_mesh_wants_bytes():
    with pytest.raises(TypeError, match="bytes"):
        parse_mesh("v 0 0 0")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="merge_tol"):
        parse_mesh(TRI_OBJ, merge_tol=-1.0)


def test_mesh_to_bytes_refuses_what_the_format_cannot_hold():
    v, q = grid_quads()
    with pytest.raises(ValueError, match="triangles only"):
        mesh_to_bytes(v, q, "stl")
    with pytest.raises(ValueError, match="unknown format"):
        mesh_to_bytes(v, q, "gltf")
    with pytest.raises(ValueError, match="binary"):
        mesh_to_bytes(v, q, "obj", binary=True)


def test_binary_stl_header_count_matches_size():
    v, f = cube()
    data = mesh_to_bytes(v, f, "stl", binary=True)
    assert len(data) == 84 + 50 * 12
    assert struct.unpack_from("<I", data, 80)[0] == 12


# --------------------------------------------------------------------------- decimation


def _torus_distance(p: np.ndarray, big: float, small: float) -> np.ndarray:
    rho = np.hypot(p[:, 0], p[:, 1])
    return np.abs(np.hypot(rho - big, p[:, 2]) - small)


def test_decimate_torus_keeps_topology_and_shape():
    v, f = torus_grid(60, 30, 1.0, 0.4)
    mesh = SurfaceMesh(v, f)
    out = decimate(mesh, 1200)
    assert out.n_faces <= 1200 and out.n_faces >= 1100
    assert (out.genus, out.n_boundaries, out.n_components) == (1, 0, 1)
    # vertices stay near the torus: midpoint collapses average surface points, so a vertex is
    # off the surface by at most the sagitta h^2 / (8 r) of a chord of the longest edge h on the
    # smallest principal radius of curvature r = 0.4 (the tube radius)
    h = out.edge_lengths.max()
    assert _torus_distance(out.vertices, 1.0, 0.4).max() < h**2 / (8 * 0.4)
    assert out.area == pytest.approx(mesh.area, rel=0.05)


def test_decimate_keeps_boundaries_on_the_boundary():
    v, f = cylinder(48, 12, radius=1.0, height=2.0)
    mesh = SurfaceMesh(v, f)
    out = decimate(mesh, 300)
    assert out.n_faces <= 300
    assert (out.genus, out.n_boundaries, out.n_components) == (0, 2, 1)
    loops = out.boundary_loops
    heights = sorted(float(np.ptp(out.vertices[lp, 2])) for lp in loops)
    assert heights == [0.0, 0.0]  # each boundary loop stays in its plane z = 0 or z = 2
    levels = sorted(float(out.vertices[lp[0], 2]) for lp in loops)
    assert levels == [0.0, 2.0]


def test_decimate_keeps_components():
    v1, f1 = torus_grid(30, 12)
    v2, f2 = cube()
    v = np.concatenate([v1, v2 + 5.0])
    f = np.concatenate([f1, f2 + len(v1)])
    out = decimate(SurfaceMesh(v, f), 300)
    assert out.n_faces <= 300
    assert (out.genus, out.n_boundaries, out.n_components) == (1, 0, 2)


def test_decimate_refuses_to_change_topology():
    mesh = SurfaceMesh(*torus_grid(20, 10))
    with pytest.raises(MeshLoadError) as info:
        decimate(mesh, 10)  # a triangulated torus needs at least 14 faces
    assert info.value.code == "decimation_changes_topology"
    assert info.value.status == 422
    assert "genus 1" in info.value.message and "10 faces" in info.value.message


def test_decimate_is_a_no_op_below_the_target_and_deterministic():
    mesh = SurfaceMesh(*torus_grid(30, 12))
    assert decimate(mesh, mesh.n_faces) is mesh
    a, b = decimate(mesh, 300), decimate(mesh, 300)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    with pytest.raises(ValueError, match="max_faces"):
        decimate(mesh, 0)


# ------------------------------------------------------------------------ real meshes

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"


@pytest.mark.data
@pytest.mark.skipif(not (DATA / "CATALOG.tsv").exists(), reason="shared data folder absent")
def test_real_meshes_match_the_catalog_topology():
    rows = list(csv.DictReader(open(DATA / "CATALOG.tsv"), delimiter="\t"))
    rows = [r for r in rows if int(r["vertices"]) <= 10000][:30]  # keep the test quick
    checked = 0
    for row in rows:
        try:
            m = parse_mesh((DATA / row["path"]).read_bytes(), row["path"]).mesh
        except MeshLoadError as err:
            # defective inputs in the catalog must be refused for a reason
            assert err.code in ("non_manifold", "invalid_mesh", "degenerate_faces"), err
            assert row["notes"], (row["path"], err.message)
            continue
        if "+" in row["genus_estimate"] or not row["genus_estimate"].isdigit():
            continue
        got = (m.genus, m.n_boundaries, m.n_components)
        want = (int(row["genus_estimate"]), int(row["boundary_loops"]), int(row["components"]))
        assert got == want, row["path"]
        checked += 1
    assert checked >= 15


@pytest.mark.data
@pytest.mark.parametrize(
    "path", ["libigl-tutorial-data/fertility.off", "odedstein-meshes/plane_holes.obj"]
)
def test_decimate_real_meshes_keeps_topology(path):
    if not (DATA / path).exists():
        pytest.skip("shared data folder absent")
    mesh = parse_mesh((DATA / path).read_bytes()).mesh
    out = decimate(mesh, 1000)
    assert out.n_faces <= 1000
    assert (out.genus, out.n_boundaries, out.n_components) == (
        mesh.genus,
        mesh.n_boundaries,
        mesh.n_components,
    )


@pytest.mark.parametrize("scale", [1e160, 1e300])
def test_an_extent_beyond_double_precision_is_invalid_not_a_crash(scale):
    text = f"v 0 0 0\nv {scale} 0 0\nv 0 {scale} 0\nv 0 0 {scale}\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n"
    with pytest.raises(MeshLoadError) as err:
        parse_mesh(text.encode())
    assert err.value.code == "invalid_mesh" and "rescale" in err.value.message


def test_one_parsed_mesh_from_the_reader_to_the_computation():
    """parse_mesh, parse_upload and prepare hand on the same ParsedMesh; compute takes it as it
    is and stores the topology with the loader's repairs."""
    from service.ingest import ParsedMesh, check_computable, parse_upload, upload_topology
    from service.jobs.compute import Computed, compute, prepare
    from service.settings import load_config
    from solver import shapes

    data = mesh_to_bytes(*shapes.torus(R=1.0, r=0.4, nu=16, nv=8), "obj")
    parsed = parse_upload(data, "torus.obj")
    assert isinstance(parsed, ParsedMesh) and (parsed.kind, parsed.format) == ("surface", "obj")
    assert parsed.repairs == {} and parsed.counts is not None
    assert parsed.counts.n_input_faces == parsed.mesh.n_faces == 256
    check_computable(parsed.mesh, load_config(None))  # a fine torus: no refusal
    decimated = prepare(data, "torus.obj", decimate_to=200)
    assert isinstance(decimated, ParsedMesh) and decimated.decimated_from == 256
    assert decimated.data is not None and decimated.mesh.n_faces <= 200
    result = compute(parsed, load_config(None))
    assert isinstance(result, Computed) and result.format == "obj"
    assert result.topology == upload_topology(parsed) and result.topology["repairs"] == {}
    bare = compute(parsed.mesh, load_config(None))  # a mesh built elsewhere: no repairs known
    assert isinstance(bare, Computed) and "repairs" not in bare.topology and bare.format is None
