"""A corpus of valid OBJ, OFF, PLY and STL variants, written in code from one small mesh.

Each variant is ``(name, file type, bytes)``; :func:`triangles` turns a reading (ours or
trimesh's) into a canonical array of triangle corner coordinates, so two readers agree when they
give the same surface whatever their vertex numbering, merging or face order.
"""

from __future__ import annotations

import struct

import numpy as np

from solver import shapes

# a cube of six quads (polygons exercise the triangulation) and its triangles
CUBE_V = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
CUBE_QUADS = np.array(
    [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
)
SPHERE_V, SPHERE_F = shapes.sphere(subdivisions=1)


def fan(quads: np.ndarray) -> np.ndarray:
    """Fan triangulation of polygons (rows)."""
    k = quads.shape[1]
    return np.concatenate([quads[:, [0, i, i + 1]] for i in range(1, k - 1)])


def triangles(vertices: np.ndarray, faces: np.ndarray, decimals: int = 5) -> np.ndarray:
    """(m, 9) canonical rows: each triangle's corner coordinates, rotated so that the
    lexicographically smallest corner comes first (orientation kept), rows sorted."""
    p = np.round(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)], decimals)  # (m, 3, 3)
    keys = p[:, :, 0] * 1e12 + p[:, :, 1] * 1e6 + p[:, :, 2]
    start = np.argmin(keys, axis=1)
    idx = (start[:, None] + np.arange(3)[None, :]) % 3
    rows = np.take_along_axis(p, idx[:, :, None], axis=1).reshape(-1, 9)
    return rows[np.lexsort(rows.T[::-1])]


def _fmt(x: float) -> str:
    return repr(float(x))


# -- OBJ ------------------------------------------------------------------------------------------
def _obj_variants() -> list[tuple[str, str, bytes]]:
    v, q = CUBE_V, CUBE_QUADS + 1
    vl = [f"v {_fmt(a)} {_fmt(b)} {_fmt(c)}" for a, b, c in v]
    out = []
    plain = "\n".join(vl + [f"f {' '.join(map(str, r))}" for r in q]) + "\n"
    out.append(("obj plain quads", "obj", plain.encode()))
    out.append(
        ("obj CRLF and tabs", "obj", plain.replace(" ", "\t").replace("\n", "\r\n").encode())
    )
    uv = [f"vt {i / 8} {1 - i / 8}" for i in range(8)]
    vn = ["vn 0 0 1"] * 8
    full = (
        "\n".join(
            ["# exported by a modeller", "mtllib cube.mtl", "o Cube", "g side"]
            + vl
            + uv
            + vn
            + ["usemtl Material", "s off"]
            + [f"f {' '.join(f'{i}/{i}/{i}' for i in r)}" for r in q[:2]]
            + [f"f {' '.join(f'{i}//{i}' for i in r)}" for r in q[2:4]]
            + [f"f {' '.join(f'{i}/{i}' for i in r)}" for r in q[4:]]
        )
        + "\n"
    )
    out.append(("obj v/vt/vn, v//vn, v/vt, groups, materials", "obj", full.encode()))
    neg = "\n".join(vl + [f"f {' '.join(str(i - 9) for i in r)}" for r in q]) + "\n"
    out.append(("obj negative indices", "obj", neg.encode()))
    colours = (
        "\n".join(
            [f"v {_fmt(a)} {_fmt(b)} {_fmt(c)} 0.5 0.25 1.0" for a, b, c in v]
            + [f"f {' '.join(map(str, r))}" for r in q]
        )
        + "\n"
    )
    out.append(("obj vertex colours", "obj", colours.encode()))
    tri = fan(CUBE_QUADS) + 1
    spaced = (
        "\n\n".join(["  " + s for s in vl] + [f"f  {'  '.join(map(str, r))}  " for r in tri]) + "\n"
    )
    out.append(("obj blank lines, indented, extra spaces", "obj", spaced.encode()))
    sci = "\n".join(
        [f"v {a:.6e} {b:.6e} {c:.6e}" for a, b, c in SPHERE_V]
        + [f"f {' '.join(map(str, r + 1))}" for r in SPHERE_F]
    )  # no final newline
    out.append(("obj exponent notation, no final newline", "obj", sci.encode()))
    return out


# -- OFF ------------------------------------------------------------------------------------------
def _off_body(v: np.ndarray, q: np.ndarray, vextra: str = "", fextra: str = "") -> list[str]:
    rows = [f"{_fmt(a)} {_fmt(b)} {_fmt(c)}{vextra}" for a, b, c in v]
    rows += [f"{len(r)} {' '.join(map(str, r))}{fextra}" for r in q]
    return rows


def _off_variants() -> list[tuple[str, str, bytes]]:
    v, q = CUBE_V, CUBE_QUADS
    n = f"{len(v)} {len(q)} 12"
    out = []
    out.append(("off plain", "off", "\n".join(["OFF", n] + _off_body(v, q)).encode() + b"\n"))
    out.append(
        (
            "off header with leading whitespace",
            "off",
            "\n".join(["  OFF", "   " + n] + ["\t" + r for r in _off_body(v, q)]).encode(),
        )
    )
    out.append(
        (
            "off counts on the header line",
            "off",
            "\n".join([f"OFF {n}"] + _off_body(v, q)).encode() + b"\n",
        )
    )
    out.append(
        (
            "off comments and blank lines",
            "off",
            "\n".join(
                ["# a cube", "OFF", "# vertices faces edges", "", n, ""]
                + _off_body(v, q)[:8]
                + ["# faces"]
                + _off_body(v, q)[8:]
            ).encode()
            + b"\n",
        )
    )
    out.append(
        (
            "coff vertex colours",
            "off",
            "\n".join(["COFF", n] + _off_body(v, q, vextra=" 255 0 0 255")).encode(),
        )
    )
    out.append(
        (
            "noff vertex normals",
            "off",
            "\n".join(["NOFF", n] + _off_body(v, q, vextra=" 0 0 1")).encode(),
        )
    )
    out.append(
        (
            "cnoff",
            "off",
            "\n".join(["CNOFF", n] + _off_body(v, q, vextra=" 0 0 1 1 0 0 1")).encode(),
        )
    )
    out.append(
        (
            "off face colours",
            "off",
            "\n".join(["OFF", n] + _off_body(v, q, fextra=" 0.5 0.5 0.5")).encode(),
        )
    )
    out.append(("off CRLF", "off", "\r\n".join(["OFF", n] + _off_body(v, q)).encode() + b"\r\n"))
    return out


# -- PLY ------------------------------------------------------------------------------------------
def _ply(
    encoding: str,
    vertex_props: list[tuple[str, str]],
    face_lists: list[tuple[str, str, str]],
    v_values: np.ndarray,
    faces: list[list[int]],
    extra_elements: str = "",
    face_scalars: list[tuple[str, str]] = (),
    comments: bool = False,
    list_values: dict[str, list[list[float]]] | None = None,
) -> bytes:
    """A PLY file; ``face_lists`` are (count type, value type, name), the vertex index list
    first unless ``list_values`` says otherwise."""
    head = ["ply", f"format {encoding} 1.0"]
    if comments:
        head += ["comment made in code", "obj_info a cube"]
    head += [f"element vertex {len(v_values)}"] + [f"property {t} {n}" for n, t in vertex_props]
    head += [f"element face {len(faces)}"]
    for ct, vt, name in face_lists:
        head.append(f"property list {ct} {vt} {name}")
    head += [f"property {t} {n}" for n, t in face_scalars]
    if extra_elements:
        head += extra_elements.strip("\n").split("\n")
    head.append("end_header")
    list_values = list_values or {}
    if encoding == "ascii":
        rows = [
            " ".join(
                repr(float(x)) if "float" in t or "double" in t else str(int(x))
                for x, (_, t) in zip(row, vertex_props, strict=True)
            )
            for row in v_values
        ]
        for i, f in enumerate(faces):
            parts = []
            for _, _, name in face_lists:
                vals = f if name in ("vertex_indices", "vertex_index") else list_values[name][i]
                parts.append(f"{len(vals)} " + " ".join(str(x) for x in vals))
            parts += ["7"] * len(face_scalars)
            rows.append(" ".join(parts))
        body = ("\n".join(rows) + "\n").encode()
        if "element edge" in extra_elements:
            body += b"0 1\n1 2\n"
        return ("\n".join(head) + "\n").encode() + body
    end = "<" if encoding == "binary_little_endian" else ">"
    codes = {
        "float": "f",
        "double": "d",
        "uchar": "B",
        "int": "i",
        "uint": "I",
        "short": "h",
        "ushort": "H",
        "char": "b",
        "int32": "i",
        "uint8": "B",
        "float32": "f",
    }
    out = bytearray(("\n".join(head) + "\n").encode())
    for row in v_values:
        for x, (_, t) in zip(row, vertex_props, strict=True):
            out += struct.pack(end + codes[t], x if codes[t] in "fd" else int(x))
    for i, f in enumerate(faces):
        for ct, vt, name in face_lists:
            vals = f if name in ("vertex_indices", "vertex_index") else list_values[name][i]
            out += struct.pack(end + codes[ct], len(vals))
            for x in vals:
                out += struct.pack(end + codes[vt], x if codes[vt] in "fd" else int(x))
        for _, t in face_scalars:
            out += struct.pack(end + codes[t], 7)
    if "element edge" in extra_elements:
        out += struct.pack(end + "ii", 0, 1) + struct.pack(end + "ii", 1, 2)
    return bytes(out)


def _ply_variants() -> list[tuple[str, str, bytes]]:
    v = CUBE_V
    xyz = [("x", "float"), ("y", "float"), ("z", "float")]
    quads = CUBE_QUADS.tolist()
    tris = fan(CUBE_QUADS).tolist()
    mixed = fan(CUBE_QUADS[:2]).tolist() + quads[2:]  # two quads split: mixed sizes
    rich = xyz + [
        ("nx", "float"),
        ("ny", "float"),
        ("nz", "float"),
        ("red", "uchar"),
        ("green", "uchar"),
        ("blue", "uchar"),
        ("alpha", "uchar"),
    ]
    rich_v = np.hstack([v, np.tile([0.0, 0.0, 1.0, 200, 100, 50, 255], (8, 1))])
    uv = {"texcoord": [[0.1 * j for j in range(2 * len(f))] for f in quads]}
    out = []
    for enc in ("ascii", "binary_little_endian", "binary_big_endian"):
        short = {
            "ascii": "ascii",
            "binary_little_endian": "binary LE",
            "binary_big_endian": "binary BE",
        }[enc]
        out.append(
            (
                f"ply {short} quads",
                "ply",
                _ply(enc, xyz, [("uchar", "int", "vertex_indices")], v, quads),
            )
        )
        out.append(
            (
                f"ply {short} mixed polygons",
                "ply",
                _ply(enc, xyz, [("uchar", "int", "vertex_indices")], v, mixed),
            )
        )
        out.append(
            (
                f"ply {short} double, normals, colours, comments",
                "ply",
                _ply(
                    enc,
                    [("x", "double"), ("y", "double"), ("z", "double")] + rich[3:],
                    [("uchar", "uint", "vertex_index")],
                    rich_v,
                    tris,
                    comments=True,
                ),
            )
        )
        out.append(
            (
                f"ply {short} per-corner texcoord list after the indices",
                "ply",
                _ply(
                    enc,
                    xyz,
                    [("uchar", "int", "vertex_indices"), ("uchar", "float", "texcoord")],
                    v,
                    quads,
                    list_values=uv,
                ),
            )
        )
        out.append(
            (
                f"ply {short} texcoord list before the indices, face flags",
                "ply",
                _ply(
                    enc,
                    xyz,
                    [("uchar", "float", "texcoord"), ("int", "int", "vertex_indices")],
                    v,
                    quads,
                    face_scalars=[("flags", "int")],
                    list_values=uv,
                ),
            )
        )
        out.append(
            (
                f"ply {short} extra edge element",
                "ply",
                _ply(
                    enc,
                    xyz,
                    [("uchar", "int", "vertex_indices")],
                    v,
                    tris,
                    extra_elements="element edge 2\nproperty int vertex1\nproperty int vertex2\n",
                ),
            )
        )
    plain = _ply("ascii", xyz, [("uchar", "int", "vertex_indices")], v, quads)
    out.append(
        ("ply first line with a trailing blank", "ply", plain.replace(b"ply\n", b"ply \n", 1))
    )
    return out


# -- STL ------------------------------------------------------------------------------------------
def _stl_ascii(
    name: str,
    v: np.ndarray,
    f: np.ndarray,
    upper: bool = False,
    crlf: bool = False,
    end_name: bool = True,
) -> bytes:
    rows = [f"solid {name}".rstrip()]
    for t in f:
        rows += ["  facet normal 0 0 0", "    outer loop"]
        rows += [f"      vertex {a:.9e} {b:.9e} {c:.9e}" for a, b, c in v[t]]
        rows += ["    endloop", "  endfacet"]
    rows.append(f"endsolid {name}".rstrip() if end_name else "endsolid")
    text = ("\r\n" if crlf else "\n").join(rows) + "\n"
    return (text.upper() if upper else text).encode()


def _stl_binary(header: bytes, v: np.ndarray, f: np.ndarray) -> bytes:
    out = bytearray(header.ljust(80, b" ")[:80])
    out += struct.pack("<I", len(f))
    for t in f:
        out += struct.pack("<3f", 0, 0, 0)
        for p in v[t]:
            out += struct.pack("<3f", *p)
        out += b"\x00\x00"
    return bytes(out)


def _stl_variants() -> list[tuple[str, str, bytes]]:
    v, f = SPHERE_V, SPHERE_F
    out = [
        ("stl ascii", "stl", _stl_ascii("sphere", v, f)),
        ("stl ascii name with spaces and symbols", "stl", _stl_ascii("Part 1 (copy) – v2.0", v, f)),
        ("stl ascii empty name", "stl", _stl_ascii("", v, f)),
        ("stl ascii upper case, CRLF", "stl", _stl_ascii("SPHERE", v, f, upper=True, crlf=True)),
        ("stl ascii endsolid without name", "stl", _stl_ascii("sphere", v, f, end_name=False)),
        ("stl binary", "stl", _stl_binary(b"binary sphere", v, f)),
        (
            "stl binary header starting with solid",
            "stl",
            _stl_binary(b"solid sphere exported by CAD facet", v, f),
        ),
        ("stl binary zero header", "stl", _stl_binary(b"\x00" * 80, v, f)),
    ]
    return out


def variants() -> list[tuple[str, str, bytes]]:
    """Every variant of the corpus: (name, file type, bytes)."""
    return _obj_variants() + _off_variants() + _ply_variants() + _stl_variants()
