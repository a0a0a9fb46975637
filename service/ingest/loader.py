"""Mesh uploads: bytes in, a validated :class:`~solver.mesh.SurfaceMesh` out.

Uploads are bytes, never paths. The format is sniffed from the content (the file name is only used
in messages): OBJ, PLY (ASCII and binary), STL (ASCII and binary) and OFF. Archives and compressed
files, and every other format, are refused with :class:`MeshLoadError` code ``unsupported_format``
(HTTP 415). Nothing is ever opened besides the given bytes: OBJ ``mtllib``/``usemtl`` and PLY
``TextureFile`` references are ignored, so a file that names ``/etc/passwd`` or a URL cannot make
the loader read it.

Parsers
-------
* Binary PLY and STL (ASCII and binary) are read with trimesh's loaders
  (``trimesh.exchange.ply.load_ply`` / ``trimesh.exchange.stl.load_stl`` on an ``io.BytesIO``,
  materials skipped, no resolver), after checking the header against the byte size.
* OBJ, OFF and ASCII PLY are read by the strict, vectorised tokenizer below. trimesh's text loaders
  are lenient where an upload service must not be: truncated ASCII PLY and OFF files load silently
  with fewer faces, OBJ relative (negative) indices are resolved against the end of the file rather
  than the current vertex, and OBJ index 0 is accepted.

After parsing, every format goes through the same steps: non-finite coordinates and out-of-range
indices are rejected, polygons are fan-triangulated, duplicate vertices are merged (see
:data:`DEFAULT_MERGE_TOL`; an OBJ/PLY/OFF file keeps its own connectivity when merging would make
it invalid), unreferenced vertices are dropped, an inconsistent orientation is repaired by
reversing faces (optional) and the mesh is validated by :class:`~solver.mesh.SurfaceMesh`, whose
:class:`~solver.mesh.MeshError` code is passed on. Degenerate faces are refused, never patched.

Error codes and HTTP statuses
-----------------------------
``unsupported_format`` 415 · ``too_large`` 413 · ``empty_mesh``, ``invalid_mesh``,
``non_manifold``, ``degenerate_faces``, ``decimation_changes_topology``, ``bad_line_structure``
422.

Bounded work on hostile text
----------------------------
Before a text file is split into lines, :func:`check_line_structure` refuses one that is mostly
blank or comment lines, or has a line longer than :data:`MAX_LINE_BYTES`, in two byte-level passes:
the tokenizer's memory grows with the number of lines and tokens, so padding must never reach it.
"""

from __future__ import annotations

import codecs
import io
import re
import struct
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from service.error_codes import ERRORS, MESH_CODES
from solver.mesh import MeshError, SurfaceMesh

__all__ = [
    "DEFAULT_MERGE_TOL",
    "ERROR_STATUS",
    "FORMATS",
    "FREE_PADDING_LINES",
    "MAX_LINE_BYTES",
    "PADDING_CHECK_BYTES",
    "LoadedMesh",
    "MeshLoadError",
    "check_line_structure",
    "decimate",
    "mesh_to_bytes",
    "parse_mesh",
    "sniff_format",
]

#: Formats :func:`parse_mesh` reads and :func:`mesh_to_bytes` writes.
FORMATS = ("obj", "ply", "stl", "off")

#: Default vertex merge tolerance, relative to the bounding-box diagonal. Vertices closer than
#: ``merge_tol * diagonal`` are merged (transitively). STL stores every triangle corner separately,
#: so merging is what turns an STL triangle soup into a connected surface; bit-identical duplicates
#: always merge. 1e-9 is far below any meaningful feature size yet above float64 round-off of
#: coordinates written with 10+ significant digits.
DEFAULT_MERGE_TOL = 1e-9

#: HTTP status of each error code the loader raises (from :mod:`service.error_codes`).
ERROR_STATUS = {code: ERRORS[code].status for code in sorted(MESH_CODES)}

_STR = np.dtypes.StringDType()
_PLY_HEADER_LIMIT = 1 << 16  # bytes searched for ``end_header``

#: Longest line of a text mesh, bytes (comments and blank lines aside). A polygon of a few
#: thousand corners fits; a line of millions of tokens, which the tokenizer would hold at once,
#: does not.
MAX_LINE_BYTES = 1 << 16

#: Blank and comment-only lines a text mesh may carry beyond as many as it has content lines.
#: Every line costs the tokenizer memory, so a file that is mostly empty lines is refused before
#: it is split into lines.
FREE_PADDING_LINES = 100_000

#: Text files above this size are refused when less than half of their bytes are content.
PADDING_CHECK_BYTES = 1 << 20


class MeshLoadError(ValueError):
    """An upload that cannot become a :class:`~solver.mesh.SurfaceMesh`.

    Parameters
    ----------
    code : str
        Stable machine-readable code, a key of :data:`ERROR_STATUS`.
    message : str
        What is wrong, with the offending value, and how to fix it.
    status : int, optional
        HTTP status; defaults to ``ERROR_STATUS[code]``.
    """

    def __init__(self, code: str, message: str, status: int | None = None) -> None:
        if code not in ERROR_STATUS:
            raise ValueError(
                f"unknown MeshLoadError code {code!r}; expected one of {list(ERROR_STATUS)}"
            )
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = ERROR_STATUS[code] if status is None else int(status)

    def __repr__(self) -> str:
        return f"MeshLoadError({self.code!r}, {self.message!r}, {self.status})"


@dataclass(frozen=True)
class LoadedMesh:
    """Result of :func:`parse_mesh`.

    Attributes
    ----------
    mesh : SurfaceMesh
        The validated triangle mesh.
    format : str
        Detected format, one of :data:`FORMATS`.
    n_input_vertices, n_input_faces : int
        Vertex and face (polygon / facet) records in the file.
    n_merged_vertices : int
        Vertices removed by merging duplicates (0 when the file's own connectivity was kept
        because merging would have made the mesh invalid).
    n_removed_unreferenced : int
        Vertices removed because no face used them.
    n_flipped_faces : int
        Faces reversed to make the orientation consistent (0 unless ``orient`` found a problem).
    """

    mesh: SurfaceMesh
    format: str
    n_input_vertices: int
    n_input_faces: int
    n_merged_vertices: int
    n_removed_unreferenced: int
    n_flipped_faces: int = 0


@dataclass(frozen=True)
class _Raw:
    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (m, 3) int64, triangulated, indices not yet range-checked
    n_input_vertices: int
    n_input_faces: int


def _invalid(message: str) -> MeshLoadError:
    return MeshLoadError("invalid_mesh", message)


# ---------------------------------------------------------------------------------------- sniffing
_ARCHIVES = (
    (b"PK\x03\x04", "a zip archive"),
    (b"PK\x05\x06", "an (empty) zip archive"),
    (b"PK\x07\x08", "a zip archive"),
    (b"\x1f\x8b", "a gzip-compressed file"),
    (b"BZh", "a bzip2-compressed file"),
    (b"\xfd7zXZ\x00", "an xz-compressed file"),
    (b"7z\xbc\xaf\x27\x1c", "a 7-Zip archive"),
    (b"Rar!\x1a\x07", "a RAR archive"),
    (b"\x28\xb5\x2f\xfd", "a zstd-compressed file"),
)
_OTHER_FORMATS = (
    (b"glTF", "a binary glTF (GLB) file"),
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"%PDF", "a PDF document"),
)
_OFF_KEYWORDS = ("OFF", "COFF", "NOFF", "CNOFF")
_OFF_KEYWORDS_B = tuple(k.encode() for k in _OFF_KEYWORDS)


def _archive_kind(data: bytes) -> str | None:
    for magic, what in _ARCHIVES:
        if data.startswith(magic):
            return what
    if len(data) >= 262 and data[257:262] == b"ustar":
        return "a tar archive"
    return None


def _is_binary_stl(data: bytes) -> bool:
    if len(data) < 84:
        return False
    (n,) = struct.unpack_from("<I", data, 80)
    return len(data) == 84 + 50 * n


def _damaged_binary_stl(data: bytes) -> str | None:
    """A message if ``data`` is a binary STL whose length does not match its facet count."""
    if len(data) < 134 or _is_binary_stl(data) or _archive_kind(data) is not None:
        return None
    (n,) = struct.unpack_from("<I", data, 80)
    first = np.frombuffer(data, dtype="<f4", count=12, offset=84).astype(np.float64)
    if n == 0 or not (np.isfinite(first).all() and np.abs(first).max() < 1e12):
        return None
    # plausible first facet: unit (or zero) normal and a triangle of non-zero area
    normal = np.linalg.norm(first[:3])
    p = first[3:].reshape(3, 3)
    area = np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
    if not ((normal == 0 or abs(normal - 1) < 1e-3) and area > 0):
        return None
    return (
        f"the file looks like a binary STL whose header declares {n} facets "
        f"({84 + 50 * n} bytes), but it has {len(data)} bytes: it is truncated or has extra bytes"
    )


def _first_text_token(data: bytes) -> bytes:
    """First whitespace-separated token outside '#' comment lines (first 4 KiB only)."""
    for line in data[:4096].splitlines():
        s = line.strip()
        if s and not s.startswith(b"#"):
            return s.split()[0]
    return b""


def sniff_format(data: bytes) -> str | None:
    """Detect the mesh format from the content alone.

    Parameters
    ----------
    data : bytes
        The upload.

    Returns
    -------
    str or None
        ``"ply"`` (starts with ``ply``), ``"stl"`` (binary: size is 84 + 50 x the facet count in
        the header; ASCII: starts with ``solid`` and contains ``facet``), ``"off"`` (first token
        OFF/COFF/NOFF/CNOFF), ``"obj"`` (text with ``v`` lines), or None for anything else,
        including archives.

    Examples
    --------
    >>> sniff_format(b"v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")
    'obj'
    >>> sniff_format(b"PK\\x03\\x04 zipped") is None
    True
    """
    if not data or _archive_kind(data) is not None:
        return None
    if data.startswith((b"ply\n", b"ply\r\n", b"ply\r")):
        return "ply"
    if _is_binary_stl(data):
        return "stl"
    if _first_text_token(data).upper() in _OFF_KEYWORDS_B:
        return "off"  # including "OFF BINARY", which the OFF reader refuses by name
    head = data[:4096]
    if b"\x00" in head:
        return None
    stripped = head.lstrip()
    if stripped[:5].lower() == b"solid" and b"facet" in data[: 1 << 20].lower():
        return "stl"
    if _has_vertex_line(data):
        return "obj"
    return None


def _unsupported(data: bytes, filename: str | None) -> MeshLoadError:
    who = f"'{filename}'" if filename else "the upload"
    supported = "a single OBJ, PLY, STL or OFF mesh file"
    kind = _archive_kind(data)
    if kind is not None:
        return MeshLoadError(
            "unsupported_format",
            f"{who} is {kind}; archives and compressed files are not accepted: upload {supported} "
            "itself, uncompressed",
        )
    for magic, what in _OTHER_FORMATS:
        if data.startswith(magic):
            return MeshLoadError(
                "unsupported_format", f"{who} is {what}, not a mesh; upload {supported}"
            )
    token = _first_text_token(data)
    if token.upper().endswith(b"OFF") and b"\x00" not in data[:4096]:
        return MeshLoadError(
            "unsupported_format",
            f"{who} is an OFF variant ({token.decode(errors='replace')!r}) that is not supported; "
            "only OFF, COFF, NOFF and CNOFF with 3-D vertices are read",
        )
    head = data[:16]
    return MeshLoadError(
        "unsupported_format",
        f"{who} is not a mesh format this service reads (it starts with {head!r}); upload "
        f"{supported} (the format is recognised from the content, not the file name)",
    )


# ----------------------------------------------------------------------------- line structure
_LINE_BLOCK = 1 << 20  # bytes scanned per step of check_line_structure
_NEWLINE, _HASH, _SPACE = 10, ord("#"), 32
_CONTENT_BYTE = re.compile(rb"[^\x00-\x20]")


def _is_text(data: bytes, fmt: str) -> bool:
    if fmt in ("obj", "off"):
        return True
    if fmt == "stl":
        return not _is_binary_stl(data)
    return re.search(rb"(?m)^format[ \t]+ascii", data[:_PLY_HEADER_LIMIT]) is not None


@dataclass
class _LineTally:
    """Running totals of :func:`check_line_structure` over blocks of whole lines."""

    lines: int = 0
    content_lines: int = 0
    content_bytes: int = 0
    longest: int = 0

    def add(self, block: np.ndarray) -> None:
        """Count the lines of ``block`` (uint8, whole lines: ends with a newline or the file)."""
        newline = block == _NEWLINE
        line_of = np.cumsum(newline, dtype=np.int32)  # newlines before each byte (and at it)
        n_newlines = int(line_of[-1])
        self.lines += n_newlines + (0 if newline[-1] else 1)
        # a byte above the space is content; a line's first one decides comment or content
        marks = np.flatnonzero(block > _SPACE)
        if marks.size == 0:
            return
        lines = line_of[marks]
        first = np.ones(marks.size, dtype=bool)
        first[1:] = lines[1:] != lines[:-1]
        keep = block[marks[first]] != _HASH
        lines = lines[first][keep]
        if lines.size == 0:
            return
        bounds = np.concatenate(([-1], np.flatnonzero(newline), [block.size]))
        lengths = bounds[lines + 1] - bounds[lines] - 1
        self.content_lines += int(lines.size)
        self.content_bytes += int(lengths.sum())
        self.longest = max(self.longest, int(lengths.max()))

    def add_long_line(self, data: bytes, start: int, stop: int) -> None:
        """Count the single line ``data[start:stop]``, longer than a block, without copying it."""
        self.lines += 1
        first = _CONTENT_BYTE.search(data, start, stop)
        if first is not None and data[first.start()] != _HASH:
            length = stop - start - (1 if data[stop - 1] == _NEWLINE else 0)
            self.content_lines += 1
            self.content_bytes += length
            self.longest = max(self.longest, length)


def check_line_structure(data: bytes, fmt: str) -> None:
    """Refuse a text mesh whose lines cannot be a mesh, before it is split into lines.

    Reads the bytes in blocks of whole lines with a few vectorised passes each: time linear in
    ``len(data)`` and memory bounded by the block size, never one object per line. A line whose
    first non-blank byte is ``#`` is a comment line. Binary PLY and STL pass unchecked.

    Raises
    ------
    MeshLoadError
        ``bad_line_structure`` (422) when the file has more blank or comment-only lines than
        content lines plus :data:`FREE_PADDING_LINES`, when a file above
        :data:`PADDING_CHECK_BYTES` is less than half content, or when a content line is longer
        than :data:`MAX_LINE_BYTES`.

    Examples
    --------
    >>> check_line_structure(b"v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n", "obj")
    >>> check_line_structure(b"v 0 0 0 " * 10_000, "obj")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    service.ingest.loader.MeshLoadError: the OBJ file has a line of 80000 bytes, ...
    """
    if not _is_text(data, fmt):
        return
    if b"\n" not in data:
        data = data.replace(b"\r", b"\n")  # classic Mac line ends, as the tokenizer reads them
    tally = _LineTally()
    start, size = 0, len(data)
    while start < size:
        stop = min(start + _LINE_BLOCK, size)
        if stop < size:
            cut = data.rfind(b"\n", start, stop)
            if cut < 0:  # one line longer than a block
                stop = _line_end(data, stop)
                tally.add_long_line(data, start, stop)
                start = stop
                continue
            stop = cut + 1
        tally.add(np.frombuffer(data, dtype=np.uint8, count=stop - start, offset=start))
        start = stop
    name = fmt.upper()
    padding = tally.lines - tally.content_lines
    if padding > tally.content_lines + FREE_PADDING_LINES:
        raise MeshLoadError(
            "bad_line_structure",
            f"the {name} file has {padding} blank or comment-only lines for "
            f"{tally.content_lines} content lines (at most {FREE_PADDING_LINES} more than the "
            "content lines are accepted); remove the padding",
        )
    if size > PADDING_CHECK_BYTES and 2 * tally.content_bytes < size:
        raise MeshLoadError(
            "bad_line_structure",
            f"only {tally.content_bytes} of the {size} bytes of the {name} file are mesh "
            "content, the rest blank lines or comments; remove the padding",
        )
    if tally.longest > MAX_LINE_BYTES:
        raise MeshLoadError(
            "bad_line_structure",
            f"the {name} file has a line of {tally.longest} bytes, more than the "
            f"{MAX_LINE_BYTES}-byte limit of one line; a vertex or face takes one short line",
        )


def _line_end(data: bytes, position: int) -> int:
    """Offset just past the line that contains ``position`` (a line longer than a block)."""
    end = data.find(b"\n", position)
    return len(data) if end < 0 else end + 1


def _has_vertex_line(data: bytes) -> bool:
    """True when a line starts (after blanks) with ``v`` and a blank: an OBJ vertex line.

    Linear time whatever the file: each candidate ``v`` is checked against the newline before it,
    looked up only back to the previous candidate (a regex anchored at every line start takes
    seconds on millions of empty lines).
    """
    previous = 0
    for position in sorted(_candidates(data)):
        line_start = max(
            data.rfind(b"\n", previous, position), data.rfind(b"\r", previous, position)
        )
        if line_start >= 0 or previous == 0:
            lead = data[line_start + 1 : position]
            if not lead.strip(b" \t"):
                return True
        previous = position + 1
    return False


def _candidates(data: bytes, limit: int = 1 << 16) -> list[int]:
    """Offsets of the first ``limit`` occurrences of ``v `` and ``v<TAB>``."""
    found: list[int] = []
    for needle in (b"v ", b"v\t"):
        i = data.find(needle)
        while i >= 0 and len(found) < 2 * limit:
            found.append(i)
            i = data.find(needle, i + 1)
    return found


# --------------------------------------------------------------------------------- text tokenizer
_SPACES = re.compile(r" {2,}")
_WS_TABLE = str.maketrans({"\t": " ", "\f": " ", "\v": " ", "\x00": " "})


def _text_lines(text: str, *, comments: bool) -> np.ndarray:
    """Lines of ``text`` with whitespace normalised to single spaces, stripped (StringDType)."""
    text = text.replace("\r\n", "\n").replace("\r", "\n").translate(_WS_TABLE)
    if comments:
        text = re.sub(r"#[^\n]*", "", text)
    text = _SPACES.sub(" ", text)
    return np.strings.strip(np.array(text.split("\n"), dtype=_STR))


def _tokens(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat tokens of normalised lines, tokens per line and the first token of each line.

    Returns ``(tokens (T,) StringDType, counts (L,) int64, starts (L,) int64)``.
    """
    counts = np.where(np.strings.str_len(lines) > 0, np.strings.count(lines, " ") + 1, 0)
    counts = counts.astype(np.int64)
    joined = " ".join(lines[counts > 0].tolist())
    tokens = np.array(joined.split(" ") if joined else [], dtype=_STR)
    starts = np.cumsum(counts) - counts
    return tokens, counts, starts


def _to_numbers(
    tokens: np.ndarray, dtype: Any, what: str, line_of: np.ndarray | None = None
) -> np.ndarray:
    """Convert StringDType tokens to numbers; ``line_of`` (same size, flat) locates errors."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return tokens.astype(dtype)
    except (ValueError, OverflowError, RuntimeWarning) as exc:
        kind = "an integer" if np.dtype(dtype).kind == "i" else "a number"
        flat = tokens.ravel()
        quoted = re.search(r"'(.*)'", str(exc))
        if quoted:
            hits = np.flatnonzero(flat == quoted.group(1))
        else:  # overflow: the longest token is the culprit
            hits = np.flatnonzero(np.strings.str_len(flat) > 18)
        where = ""
        if line_of is not None and hits.size:
            where = f" on line {int(np.ravel(line_of)[hits[0]])}"
        shown = f" {str(flat[hits[0]])!r}" if hits.size else ""
        raise _invalid(f"{what}{where} contains{shown}, which is not {kind}") from None


def _gather_ragged(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Flat indices ``starts[i] + 0 .. starts[i] + lengths[i] - 1`` for all i, concatenated."""
    total = int(lengths.sum())
    first = np.cumsum(lengths) - lengths
    within = np.arange(total, dtype=np.int64) - np.repeat(first, lengths)
    return np.repeat(starts, lengths) + within


def _fan_triangulate(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Triangles (T, 3) of polygons given as flat vertex lists with ``counts`` (all >= 3).

    Polygon ``(v0, v1, ..., vk-1)`` becomes the fan ``(v0, vj, vj+1)``, j = 1..k-2, which keeps the
    polygon's orientation.
    """
    starts = np.cumsum(counts) - counts
    ntri = counts - 2
    poly = np.repeat(np.arange(counts.size), ntri)
    first_tri = np.cumsum(ntri) - ntri
    j = np.arange(int(ntri.sum()), dtype=np.int64) - first_tri[poly] + 1
    s = starts[poly]
    return np.column_stack([flat[s], flat[s + j], flat[s + j + 1]]).astype(np.int64)


def _xyz(lines: np.ndarray, line_numbers: np.ndarray, fmt: str, skip: int = 0) -> np.ndarray:
    """First three numbers of each line after ``skip`` tokens -> (L, 3) float64."""
    tokens, counts, starts = _tokens(lines)
    short = counts < skip + 3
    if short.any():
        i = int(np.flatnonzero(short)[0])
        raise _invalid(
            f"{fmt} vertex on line {int(line_numbers[i])} has {int(counts[i]) - skip} "
            f"coordinates; expected 3 (x y z)"
        )
    idx = (starts + skip)[:, None] + np.arange(3)
    rows = np.broadcast_to(line_numbers[:, None], idx.shape)
    return _to_numbers(tokens[idx], np.float64, f"{fmt} vertex data", rows)


def _check_caps(
    n_vertices: int, n_faces: int, max_vertices: int | None, max_faces: int | None, what: str
) -> None:
    if max_vertices is not None and n_vertices > max_vertices:
        raise MeshLoadError(
            "too_large",
            f"{what} has {n_vertices} vertices, more than the limit of {max_vertices}; "
            "simplify the mesh before uploading",
        )
    if max_faces is not None and n_faces > max_faces:
        raise MeshLoadError(
            "too_large",
            f"{what} has {n_faces} faces, more than the limit of {max_faces}; "
            "simplify the mesh before uploading",
        )


# ------------------------------------------------------------------------------------------- OBJ
def _parse_obj(data: bytes, max_vertices: int | None, max_faces: int | None) -> _Raw:
    # cheap lower bounds first, so that a file of a million tiny face lines is refused early
    _check_caps(data.count(b"\nv "), data.count(b"\nf "), max_vertices, max_faces, "the OBJ file")
    text = data.decode("utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    lines = _text_lines(text, comments=True)
    is_v = np.strings.startswith(lines, "v ")
    is_f = np.strings.startswith(lines, "f ")
    n_v, n_f = int(is_v.sum()), int(is_f.sum())
    _check_caps(n_v, n_f, max_vertices, max_faces, "the OBJ file")
    v_lines = np.flatnonzero(is_v)
    f_lines = np.flatnonzero(is_f)
    vertices = _xyz(np.strings.slice(lines[is_v], 2, None), v_lines + 1, "OBJ")
    if n_f == 0:
        return _Raw(vertices, np.zeros((0, 3), np.int64), n_v, 0)

    face_text = np.strings.slice(lines[is_f], 2, None)
    # keep only the vertex index of "v/vt/vn" corners
    face_text = np.array(
        re.sub(r"/[^ \n]*", "", "\n".join(face_text.tolist())).split("\n"), dtype=_STR
    )
    tokens, counts, _ = _tokens(face_text)
    short = counts < 3
    if short.any():
        i = int(np.flatnonzero(short)[0])
        raise _invalid(
            f"OBJ face on line {int(f_lines[i]) + 1} has {int(counts[i])} vertices; "
            "a face needs at least 3"
        )
    _check_caps(n_v, int((counts - 2).sum()), None, max_faces, "the OBJ file (triangulated)")
    token_line = np.repeat(f_lines, counts)
    idx = _to_numbers(tokens, np.int64, "OBJ face data", token_line + 1)
    # vertices defined before each face line: relative (negative) indices count back from there
    defined_before = np.cumsum(is_v)[token_line]
    resolved = np.where(idx > 0, idx - 1, defined_before + idx)
    zero = idx == 0
    if zero.any():
        k = int(np.flatnonzero(zero)[0])
        raise _invalid(
            f"OBJ face on line {int(token_line[k]) + 1} uses vertex index 0; OBJ indices start "
            "at 1 (negative indices count back from the latest vertex)"
        )
    below = resolved < 0
    if below.any():
        k = int(np.flatnonzero(below)[0])
        raise _invalid(
            f"OBJ face on line {int(token_line[k]) + 1} uses relative index {int(idx[k])}, but only "
            f"{int(defined_before[k])} vertices are defined before it"
        )
    above = resolved >= n_v
    if above.any():
        k = int(np.flatnonzero(above)[0])
        raise _invalid(
            f"OBJ face on line {int(token_line[k]) + 1} references vertex {int(idx[k])}, but the "
            f"file defines {n_v} vertices (valid indices 1..{n_v})"
        )
    return _Raw(vertices, _fan_triangulate(resolved, counts), n_v, n_f)


# ------------------------------------------------------------------------------------------- OFF
def _parse_off(data: bytes, max_vertices: int | None, max_faces: int | None) -> _Raw:
    lines = _text_lines(data.decode("utf-8", errors="replace"), comments=True)
    nonempty = np.strings.str_len(lines) > 0
    lines, lineno = lines[nonempty], np.flatnonzero(nonempty) + 1
    if lines.size == 0:
        raise MeshLoadError("empty_mesh", "the OFF file is empty")
    head = str(lines[0]).split(" ")
    keyword = head[0].upper()
    if keyword not in _OFF_KEYWORDS:
        raise _invalid(f"the OFF file starts with {head[0]!r}; expected OFF")
    if len(head) > 1 and head[1].upper() == "BINARY":
        raise MeshLoadError(
            "unsupported_format", "binary OFF is not supported; save the mesh as ASCII OFF"
        )
    if len(head) > 1:  # "OFF n_vertices n_faces n_edges" on one line
        counts_tokens, body = head[1:], 1
    else:
        counts_tokens, body = (str(lines[1]).split(" ") if lines.size > 1 else []), 2
    if len(counts_tokens) < 2:
        raise _invalid(
            "the OFF header must give the vertex and face counts ('n_vertices n_faces "
            f"n_edges'), got {' '.join(counts_tokens)!r}"
        )
    try:
        nv, nf = int(counts_tokens[0]), int(counts_tokens[1])
    except ValueError:
        raise _invalid(
            f"the OFF counts line {' '.join(counts_tokens)!r} does not start with two integers"
        ) from None
    if nv < 0 or nf < 0:
        raise _invalid(f"the OFF header declares negative counts ({nv} vertices, {nf} faces)")
    _check_caps(nv, nf, max_vertices, max_faces, "the OFF file")
    available = lines.size - body
    if available < nv + nf:
        raise _invalid(
            f"the OFF header declares {nv} vertices and {nf} faces, but the file has only "
            f"{available} data lines: the file is truncated"
        )
    v_rows = lines[body : body + nv]
    vertices = _xyz(v_rows, lineno[body : body + nv], "OFF")
    if nf == 0:
        return _Raw(vertices, np.zeros((0, 3), np.int64), nv, 0)
    f_rows = lines[body + nv : body + nv + nf]
    f_lineno = lineno[body + nv : body + nv + nf]
    tokens, counts, starts = _tokens(f_rows)
    k = _to_numbers(tokens[starts], np.int64, "OFF face vertex count", f_lineno)
    bad = (k < 3) | (counts < k + 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        why = (
            f"declares {int(k[i])} vertices; a face needs at least 3"
            if k[i] < 3
            else f"declares {int(k[i])} vertices but lists {int(counts[i]) - 1} (truncated line?)"
        )
        raise _invalid(f"OFF face {i} (line {int(f_lineno[i])}) {why}")
    _check_caps(nv, int((k - 2).sum()), None, max_faces, "the OFF file (triangulated)")
    idx = _to_numbers(
        tokens[_gather_ragged(starts + 1, k)], np.int64, "OFF face data", np.repeat(f_lineno, k)
    )
    return _Raw(vertices, _fan_triangulate(idx, k), nv, nf)


# ------------------------------------------------------------------------------------------- PLY
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "int64": "i8", "uint64": "u8",
    "float": "f4", "float32": "f4", "float16": "f2", "double": "f8", "float64": "f8",
}  # fmt: skip
_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass(frozen=True)
class _PlyProperty:
    name: str
    dtype: str  # value type
    count_dtype: str | None  # list length type, None for a scalar


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[_PlyProperty, ...]

    def min_record_bytes(self, ascii_: bool) -> int:
        """Lower bound of the bytes one record needs (face lists assumed to be triangles)."""
        total = 0
        for p in self.properties:
            items = 3 if (p.count_dtype and p.name in _FACE_LISTS) else 0
            if ascii_:
                total += 2 * (1 + items if p.count_dtype else 1)
            elif p.count_dtype:
                total += np.dtype(p.count_dtype).itemsize + items * np.dtype(p.dtype).itemsize
            else:
                total += np.dtype(p.dtype).itemsize
        return total


def _parse_ply_header(data: bytes) -> tuple[str, list[_PlyElement], int]:
    """(encoding, elements, offset of the data section)."""
    end = re.search(rb"(?m)^end_header[ \t]*\r?\n?", data[:_PLY_HEADER_LIMIT])
    if end is None:
        raise _invalid(
            f"the PLY header has no 'end_header' line within the first {_PLY_HEADER_LIMIT} bytes "
            "(truncated or not a PLY file)"
        )
    try:
        header = data[: end.start()].decode("ascii")
    except UnicodeDecodeError:
        raise _invalid("the PLY header contains non-ASCII bytes") from None
    encoding = None
    elements: list[_PlyElement] = []
    current: tuple[str, int, list[_PlyProperty]] | None = None
    for raw in header.splitlines()[1:]:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) < 2 or words[1] not in (
                "ascii", "binary_little_endian", "binary_big_endian"
            ):  # fmt: skip
                raise _invalid(f"unknown PLY format line {raw.strip()!r}")
            encoding = words[1]
        elif words[0] == "element":
            if current is not None:
                elements.append(_PlyElement(current[0], current[1], tuple(current[2])))
            if len(words) != 3 or not re.fullmatch(r"\d{1,18}", words[2]):
                raise _invalid(f"malformed PLY element line {raw.strip()!r}")
            current = (words[1], int(words[2]), [])
        elif words[0] == "property":
            if current is None:
                raise _invalid(f"PLY property {raw.strip()!r} comes before any element")
            if len(words) == 3 and words[1] in _PLY_TYPES:
                current[2].append(_PlyProperty(words[2], _PLY_TYPES[words[1]], None))
            elif (
                len(words) == 5
                and words[1] == "list"
                and words[2] in _PLY_TYPES
                and words[3] in _PLY_TYPES
                and _PLY_TYPES[words[2]][0] in "iu"
            ):
                current[2].append(
                    _PlyProperty(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]])
                )
            else:
                raise _invalid(f"malformed PLY property line {raw.strip()!r}")
        else:
            raise _invalid(f"unexpected PLY header line {raw.strip()!r}")
    if current is not None:
        elements.append(_PlyElement(current[0], current[1], tuple(current[2])))
    if encoding is None:
        raise _invalid("the PLY header has no 'format' line")
    return encoding, elements, end.end()


def _ply_ascii_element(
    lines: np.ndarray, element: _PlyElement, first_line: int, want: tuple[str, ...]
) -> dict[str, Any]:
    """Values of the wanted properties of one ASCII PLY element (one record per line).

    Scalars come back as (count,) StringDType token arrays, lists as (flat tokens, lengths).
    """
    tokens, counts, starts = _tokens(lines)
    ends = starts + counts
    off = starts.copy()
    out: dict[str, Any] = {}
    data_line = first_line + 1 + np.arange(lines.size)

    def fail(bad: np.ndarray) -> MeshLoadError:
        i = int(np.flatnonzero(bad)[0])
        return _invalid(
            f"PLY {element.name} record {i} (data line {first_line + i + 1}) has "
            f"{int(counts[i])} values, which does not match the properties declared in the "
            "header (truncated or malformed line)"
        )

    for p in element.properties:
        if (off >= ends).any():
            raise fail(off >= ends)
        if p.count_dtype is None:
            if p.name in want:
                out[p.name] = (tokens[off], data_line)
            off = off + 1
            continue
        k = _to_numbers(tokens[off], np.int64, f"PLY {element.name} list lengths", data_line)
        if (k < 0).any() or (off + 1 + k > ends).any():
            raise fail((k < 0) | (off + 1 + k > ends))
        if p.name in want:
            out[p.name] = (tokens[_gather_ragged(off + 1, k)], k, np.repeat(data_line, k))
        off = off + 1 + k
    if (off != ends).any():
        raise fail(off != ends)
    return out


def _ply_faces(flat: np.ndarray, k: np.ndarray) -> np.ndarray:
    bad = k < 3
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _invalid(f"PLY face {i} has {int(k[i])} vertices; a face needs at least 3")
    return _fan_triangulate(flat, k)


def _parse_ply(data: bytes, max_vertices: int | None, max_faces: int | None) -> _Raw:
    encoding, elements, offset = _parse_ply_header(data)
    by_name = {e.name: e for e in elements}
    vertex, face = by_name.get("vertex"), by_name.get("face")
    if vertex is None or vertex.count == 0:
        raise MeshLoadError("empty_mesh", "the PLY file has no vertices")
    names = [p.name for p in vertex.properties]
    if not all(c in names for c in "xyz"):
        raise _invalid(f"the PLY vertex element must have x, y and z properties, it has {names}")
    if face is None or face.count == 0:
        raise MeshLoadError("empty_mesh", "the PLY file has no faces (a point cloud is not a mesh)")
    face_list = next((p for p in face.properties if p.count_dtype and p.name in _FACE_LISTS), None)
    if face_list is None:
        raise _invalid(
            "the PLY face element has no 'vertex_indices' list property, got "
            f"{[p.name for p in face.properties]}"
        )
    _check_caps(vertex.count, face.count, max_vertices, max_faces, "the PLY file")
    is_ascii = encoding == "ascii"
    body = len(data) - offset
    need = sum(e.count * e.min_record_bytes(is_ascii) for e in elements)
    if need > body:
        counts = ", ".join(f"{e.count} {e.name}" for e in elements)
        raise _invalid(
            f"the PLY header declares {counts} records, which need at least {need} bytes, but "
            f"the data section has only {body} bytes: the file is truncated or its header is wrong"
        )
    if is_ascii:
        return _parse_ply_ascii(data[offset:], elements, vertex, face, face_list, max_faces)
    return _parse_ply_binary(data, vertex, face, max_faces)


def _parse_ply_ascii(
    body: bytes,
    elements: list[_PlyElement],
    vertex: _PlyElement,
    face: _PlyElement,
    face_list: _PlyProperty,
    max_faces: int | None,
) -> _Raw:
    lines = _text_lines(body.decode("utf-8", errors="replace"), comments=False)
    lines = lines[np.strings.str_len(lines) > 0]
    total = sum(e.count for e in elements)
    if lines.size < total:
        raise _invalid(
            "the ASCII PLY header declares "
            + ", ".join(f"{e.count} {e.name}" for e in elements)
            + f" records ({total} lines), but the data has only {lines.size} lines: the file is "
            "truncated"
        )
    vertices = faces = None
    row = 0
    for e in elements:
        rows = lines[row : row + e.count]
        if e is vertex:
            got = _ply_ascii_element(rows, e, row, ("x", "y", "z"))
            xyz = np.stack([got[c][0] for c in "xyz"], axis=1)
            line_of = np.repeat(got["x"][1], 3)
            vertices = _to_numbers(xyz, np.float64, "PLY vertex data (data section)", line_of)
        elif e is face:
            got = _ply_ascii_element(rows, e, row, (face_list.name,))
            flat, k, line_of = got[face_list.name]
            _check_caps(0, int(np.maximum(k - 2, 0).sum()), None, max_faces, "the PLY file")
            idx = _to_numbers(flat, np.int64, "PLY face data (data section)", line_of)
            faces = _ply_faces(idx, k)
        row += e.count
    assert vertices is not None and faces is not None
    return _Raw(vertices, faces, vertex.count, face.count)


def _parse_ply_binary(
    data: bytes, vertex: _PlyElement, face: _PlyElement, max_faces: int | None
) -> _Raw:
    from trimesh.exchange.ply import load_ply

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            kwargs = load_ply(
                io.BytesIO(data), resolver=None, skip_materials=True, fix_texture=False
            )
    except Exception as exc:
        if "unexpected length" in str(exc):
            raise _invalid(
                "the binary PLY data does not match the layout its header declares: the file is "
                "truncated or has extra bytes, or its faces mix polygon sizes (faces of a binary "
                "PLY must all have the same number of vertices here; triangulate it or use ASCII)"
            ) from None
        raise _invalid(f"the binary PLY file could not be read: {exc}") from None
    v = np.asarray(kwargs.get("vertices", np.zeros((0, 3))), dtype=np.float64)
    f = kwargs.get("faces")
    if f is None:
        raise _invalid("the binary PLY face records could not be read")
    f = np.asarray(f)
    if f.ndim == 2 and f.shape[0] == face.count and f.shape[1] > 3:  # quads or larger polygons
        f = _fan_triangulate(f.ravel(), np.full(f.shape[0], f.shape[1]))
    if v.shape != (vertex.count, 3) or f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < face.count:
        raise _invalid(
            f"the binary PLY data gives {v.shape[0]} vertices and {f.shape[0]} triangles, but "
            f"the header declares {vertex.count} vertices and {face.count} faces"
        )
    _check_caps(0, f.shape[0], None, max_faces, "the PLY file (triangulated)")
    return _Raw(v, f.astype(np.int64), vertex.count, face.count)


# ------------------------------------------------------------------------------------------- STL
def _parse_stl(data: bytes, max_vertices: int | None, max_faces: int | None) -> _Raw:
    from trimesh.exchange.stl import load_stl

    if _is_binary_stl(data):
        (n_facets,) = struct.unpack_from("<I", data, 80)
    else:
        lower = data.lower()
        n_facets = lower.count(b"endfacet")
        if b"endsolid" not in lower:
            raise _invalid("the ASCII STL file ends without 'endsolid': the file is truncated")
        n_corners = len(re.findall(rb"(?m)^\s*vertex\s", lower))
        if n_corners != 3 * n_facets:
            raise _invalid(
                f"the ASCII STL file has {n_facets} facets but {n_corners} 'vertex' lines; every "
                "facet needs exactly 3 vertices"
            )
    _check_caps(0, n_facets, None, max_faces, "the STL file")
    if n_facets == 0:
        raise MeshLoadError("empty_mesh", "the STL file has no facets")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            kwargs = load_stl(io.BytesIO(data))
    except Exception as exc:
        raise _invalid(
            f"the STL file could not be read ({exc}); it is truncated or malformed"
        ) from None
    parts = list(kwargs["geometry"].values()) if "geometry" in kwargs else [kwargs]
    parts = [p for p in parts if "vertices" in p and len(p["vertices"])]
    if not parts:
        raise MeshLoadError("empty_mesh", "the STL file has no facets")
    v = np.concatenate([np.asarray(p["vertices"], dtype=np.float64) for p in parts])
    if v.shape[0] != 3 * n_facets:
        raise _invalid(
            f"the STL file declares {n_facets} facets but {v.shape[0]} triangle corners were "
            "read; every facet needs exactly 3 vertices (truncated or malformed facet)"
        )
    faces = np.arange(v.shape[0], dtype=np.int64).reshape(-1, 3)
    return _Raw(v, faces, v.shape[0], n_facets)


_PARSERS = {"obj": _parse_obj, "off": _parse_off, "ply": _parse_ply, "stl": _parse_stl}


# ----------------------------------------------------------------------------------- clean-up
def _merge_vertices(v: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (transitively); keeps first-appearance order.

    Returns ``(merged (k, 3), inverse (n,))`` with ``merged[inverse] ~= v``.
    """
    _, first, inv = np.unique(v + 0.0, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    inv, reps = rank[inv], first[order]
    if tol > 0 and reps.size > 1:
        pairs = cKDTree(v[reps]).query_pairs(tol, output_type="ndarray")
        if pairs.size:
            k = reps.size
            g = sp.coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), (k, k))
            n_comp, lab = connected_components(g, directed=False)
            lead = np.full(n_comp, k, dtype=np.int64)
            np.minimum.at(lead, lab, np.arange(k))
            order2 = np.argsort(lead)
            rank2 = np.empty_like(order2)
            rank2[order2] = np.arange(n_comp)
            inv, reps = rank2[lab][inv], reps[lead[order2]]
    return v[reps], inv


def _orient_consistently(f: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip faces so that every interior edge is traversed once in each direction.

    Per connected component the orientation of the majority of faces is kept. Meshes with
    non-manifold edges or non-orientable components are returned unchanged (validation reports
    them). Returns ``(faces, n_flipped)``.
    """
    m = f.shape[0]
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    n = int(f.max()) + 1
    _, inv, cnt = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    if (cnt > 2).any():
        return f, 0
    order = np.argsort(inv, kind="stable")
    paired = cnt[inv[order]] == 2
    h = order[paired].reshape(-1, 2)  # the two half-edges of each interior edge
    h0, h1 = h[:, 0], h[:, 1]
    same = tail[h0] == tail[h1]
    if not same.any():
        return f, 0
    f0, f1 = h0 // 3, h1 // 3
    # doubled face graph: node i is face i as given, node i + m is face i flipped
    a = np.concatenate([f0[~same], f0[~same] + m, f0[same], f0[same] + m])
    b = np.concatenate([f1[~same], f1[~same] + m, f1[same] + m, f1[same]])
    g = sp.coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(2 * m, 2 * m))
    _, lab = connected_components(g, directed=False)
    if (lab[:m] == lab[m:]).any():
        return f, 0
    key = np.minimum(lab[:m], lab[m:])
    side = lab[:m] != key
    n_side = np.bincount(key, weights=side, minlength=2 * m)
    n_all = np.bincount(key, minlength=2 * m)
    flip = np.where(n_side[key] <= n_all[key] - n_side[key], side, ~side)
    out = f.copy()
    out[flip] = out[flip][:, ::-1]
    return out, int(flip.sum())


def _build(
    v: np.ndarray, f: np.ndarray, file_faces: np.ndarray, orient: bool
) -> tuple[SurfaceMesh, int, int]:
    """Drop unreferenced vertices, orient, validate -> (mesh, n_unreferenced, n_flipped)."""
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.ravel()] = True
    n_unref = int((~used).sum())
    if n_unref:
        v, f = v[used], (np.cumsum(used) - 1)[f]
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    if rep.any():
        i = int(np.flatnonzero(rep)[0])
        raise MeshLoadError(
            "degenerate_faces",
            f"{int(rep.sum())} faces use the same vertex twice (first: triangle {i}, vertices "
            f"{file_faces[i].tolist()} in the file); remove degenerate faces",
        )
    n_flipped = 0
    if orient:
        f, n_flipped = _orient_consistently(f)
    try:
        return SurfaceMesh(v, f), n_unref, n_flipped
    except MeshError as exc:
        raise MeshLoadError(getattr(exc, "code", "invalid_mesh"), str(exc)) from None


def _finish(
    raw: _Raw,
    fmt: str,
    max_vertices: int | None,
    max_faces: int | None,
    merge_tol: float,
    orient: bool,
) -> LoadedMesh:
    v, f = raw.vertices, raw.faces
    if v.shape[0] == 0:
        raise MeshLoadError("empty_mesh", f"the {fmt.upper()} file has no vertices")
    if f.shape[0] == 0:
        raise MeshLoadError(
            "empty_mesh", f"the {fmt.upper()} file has {v.shape[0]} vertices but no faces"
        )
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise _invalid(
            f"vertex {i} has a non-finite coordinate ({', '.join(repr(float(x)) for x in v[i])}); "
            f"{int((~finite).sum())} vertices have NaN or infinite coordinates: fix or remove them"
        )
    out = (f < 0) | (f >= v.shape[0])
    if out.any():
        i, j = (int(x) for x in np.argwhere(out)[0])
        raise _invalid(
            f"face {i} references vertex {int(f[i, j])}, but the file has {v.shape[0]} vertices "
            f"(valid indices 0..{v.shape[0] - 1})"
        )
    _check_caps(0, f.shape[0], None, max_faces, f"the {fmt.upper()} file")
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    merged, inv = _merge_vertices(v, merge_tol * diag)
    n_merged = v.shape[0] - merged.shape[0]
    what = "the STL file (after merging corners)" if fmt == "stl" else f"the {fmt.upper()} file"
    _check_caps(int(np.unique(inv[f]).size), 0, max_vertices, None, what)
    try:
        mesh, n_unref, n_flipped = _build(merged, inv[f], f, orient)
    except MeshLoadError as merged_error:
        # An indexed file states its own connectivity. When merging coincident vertices breaks a
        # mesh that is valid as stored (e.g. two sheets touching at a point), keep the file's.
        if n_merged == 0 or fmt == "stl" or merged_error.code == "too_large":
            raise
        try:
            mesh, n_unref, n_flipped = _build(v, f, f, orient)
        except MeshLoadError:
            raise merged_error from None
        n_merged = 0
    return LoadedMesh(
        mesh, fmt, raw.n_input_vertices, raw.n_input_faces, n_merged, n_unref, n_flipped
    )


def parse_mesh(
    data: bytes,
    filename: str | None = None,
    *,
    max_vertices: int | None = None,
    max_faces: int | None = None,
    merge_tol: float | None = None,
    orient: bool = True,
) -> LoadedMesh:
    """Parse an uploaded mesh into a validated :class:`~solver.mesh.SurfaceMesh`.

    Parameters
    ----------
    data : bytes
        The upload. The format is sniffed from the content (:func:`sniff_format`).
    filename : str, optional
        Only used in error messages; never opened and never used to pick the format.
    max_vertices, max_faces : int, optional
        Caps; exceeding one raises code ``too_large`` (413). Header counts are checked before
        parsing. Vertices are counted as stored in the file (for STL: distinct corners after
        merging); faces are counted as triangles after fan triangulation.
    merge_tol : float, optional
        Vertex merge tolerance relative to the bounding-box diagonal (default
        :data:`DEFAULT_MERGE_TOL`; 0 merges bit-identical vertices only). If merging makes an
        OBJ/PLY/OFF mesh invalid but the file's own connectivity is valid, the latter is kept.
    orient : bool
        Reverse faces where needed so that the orientation is consistent (per component, the
        majority orientation is kept). With False, inconsistent orientation is an error.

    Returns
    -------
    LoadedMesh

    Raises
    ------
    MeshLoadError
        With ``code`` one of :data:`ERROR_STATUS` and ``status`` the HTTP status.

    Examples
    --------
    >>> quad = b"v 0 0 0\\nv 1 0 0\\nv 1 1 0\\nv 0 1 0\\nf 1 2 3 4\\n"
    >>> loaded = parse_mesh(quad)
    >>> loaded.format, loaded.mesh.n_faces, loaded.mesh.n_boundaries
    ('obj', 2, 1)
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"parse_mesh takes the upload as bytes, got {type(data).__name__}")
    data = bytes(data)
    if data.startswith(codecs.BOM_UTF8) and not _is_binary_stl(data):
        data = data[len(codecs.BOM_UTF8) :]  # text saved "with BOM" by some editors
    tol = DEFAULT_MERGE_TOL if merge_tol is None else float(merge_tol)
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"merge_tol must be a finite number >= 0, got {merge_tol!r}")
    if not data.strip():
        who = f"'{filename}'" if filename else "the upload"
        raise MeshLoadError("empty_mesh", f"{who} is empty ({len(data)} bytes); upload a mesh file")
    fmt = sniff_format(data)
    if fmt is None:
        damaged = _damaged_binary_stl(data)
        if damaged is not None:
            raise _invalid(damaged)
        raise _unsupported(data, filename)
    check_line_structure(data, fmt)
    try:
        raw = _PARSERS[fmt](data, max_vertices, max_faces)
    except MeshLoadError:
        raise
    except (MemoryError, RecursionError):
        raise MeshLoadError(
            "too_large", f"the {fmt.upper()} file is too large or too deeply nested to parse"
        ) from None
    except Exception as exc:  # parsers must never leak an exception type to the caller
        raise _invalid(
            f"the {fmt.upper()} file could not be parsed ({type(exc).__name__}: {exc})"
        ) from None
    return _finish(raw, fmt, max_vertices, max_faces, tol, orient)


# ----------------------------------------------------------------------------------- writing
def _rows(a: np.ndarray, prefix: str = "") -> list[str]:
    """Rows of a 2-D numeric array as space-separated text (round-trip float repr)."""
    s = a.astype(_STR)
    row = s[:, 0]
    for j in range(1, a.shape[1]):
        row = np.strings.add(np.strings.add(row, " "), s[:, j])
    if prefix:
        row = np.strings.add(prefix, row)
    return row.tolist()


def _as_3d(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"vertices must have shape (n, 2) or (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] < 3:
        raise ValueError(f"faces must have shape (m, k) with k >= 3, got {f.shape}")
    if v.shape[1] == 2:
        v = np.column_stack([v, np.zeros(v.shape[0])])
    return v, f


def mesh_to_bytes(vertices: Any, faces: Any, fmt: str, *, binary: bool = False) -> bytes:
    """Serialise a polygon mesh (for tests and exports).

    Parameters
    ----------
    vertices : array_like, shape (n, 3) or (n, 2)
        Coordinates (2-D input gets z = 0).
    faces : array_like, shape (m, k), k >= 3
        0-based vertex indices (triangles, or quads etc. for OBJ/PLY/OFF; STL needs k = 3).
    fmt : {"obj", "ply", "stl", "off"}
    binary : bool
        Binary PLY (little-endian) or binary STL instead of ASCII.

    Returns
    -------
    bytes
        ASCII output uses shortest round-trip float representations, so it re-loads exactly;
        binary PLY stores doubles, binary STL float32.

    Examples
    --------
    >>> mesh_to_bytes([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], "off").decode().split()[:3]
    ['OFF', '3', '1']
    """
    v, f = _as_3d(vertices, faces)
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {FORMATS}")
    if binary and fmt not in ("ply", "stl"):
        raise ValueError(f"binary output is available for ply and stl, not {fmt!r}")
    k = f.shape[1]
    if fmt == "obj":
        text = "\n".join(["# phasedna mesh", *_rows(v, "v "), *_rows(f + 1, "f ")])
        return (text + "\n").encode()
    if fmt == "off":
        counted = np.column_stack([np.full(f.shape[0], k), f])
        text = "\n".join(["OFF", f"{v.shape[0]} {f.shape[0]} 0", *_rows(v), *_rows(counted)])
        return (text + "\n").encode()
    if fmt == "ply":
        header = (
            "ply\nformat {} 1.0\ncomment phasedna mesh\n"
            "element vertex {}\nproperty double x\nproperty double y\nproperty double z\n"
            "element face {}\nproperty list uchar int vertex_indices\nend_header\n"
        ).format("binary_little_endian" if binary else "ascii", v.shape[0], f.shape[0])
        if not binary:
            counted = np.column_stack([np.full(f.shape[0], k), f])
            return (header + "\n".join([*_rows(v), *_rows(counted)]) + "\n").encode()
        frec = np.zeros(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (k,))])
        frec["n"], frec["i"] = k, f
        return header.encode() + v.astype("<f8").tobytes() + frec.tobytes()
    # stl
    if k != 3:
        raise ValueError(f"STL stores triangles only; faces have {k} vertices")
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    if binary:
        rec = np.zeros(f.shape[0], dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        rec["n"], rec["v"] = normal, tri
        head = b"phasedna binary STL".ljust(80, b" ")
        return head + struct.pack("<I", f.shape[0]) + rec.tobytes()
    n_rows = _rows(normal, "facet normal ")
    c_rows = [_rows(tri[:, c], "vertex ") for c in range(3)]
    blocks = np.strings.add(np.array(n_rows, dtype=_STR), "\nouter loop\n")
    for c in range(3):
        blocks = np.strings.add(np.strings.add(blocks, np.array(c_rows[c], dtype=_STR)), "\n")
    blocks = np.strings.add(blocks, "endloop\nendfacet")
    return ("solid phasedna\n" + "\n".join(blocks.tolist()) + "\nendsolid phasedna\n").encode()


# -------------------------------------------------------------------------------- decimation
def _edge_structure(f: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """Edges, their face counts, opposite vertices and vertex data of a triangle list."""
    tail = f.ravel()
    head = f[:, [1, 2, 0]].ravel()
    opp = f[:, [2, 0, 1]].ravel()
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    keys, inv, cnt = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    edges = np.column_stack([keys // n, keys % n])
    boundary_edge = cnt == 1
    boundary_vertex = np.zeros(n, dtype=bool)
    boundary_vertex[edges[boundary_edge].ravel()] = True
    degree = np.bincount(edges.ravel(), minlength=n)
    return {
        "edges": edges,
        "he_edge": inv,
        "opp": opp,
        "boundary_edge": boundary_edge,
        "boundary_vertex": boundary_vertex,
        "degree": degree,
    }


def _collapse_round(
    v: np.ndarray, f: np.ndarray, n_remove: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One parallel round of topology-preserving shortest-edge collapses.

    Candidate edges satisfy the link condition (their endpoints share exactly the 2 opposite
    vertices, 1 for a boundary edge), do not join two boundary vertices through the interior and
    leave every opposite vertex with a valid degree. Selected edges are local minima of the edge
    length among all candidates within graph distance 1 of their endpoints, so their stars are
    disjoint and collapsing them together is the same as collapsing them one by one.
    """
    n = v.shape[0]
    s = _edge_structure(f, n)
    e, be, bv, deg = s["edges"], s["boundary_edge"], s["boundary_vertex"], s["degree"]
    a, b = e[:, 0], e[:, 1]
    adj = sp.coo_matrix((np.ones(2 * len(e), np.int32), (e.ravel(), e[:, ::-1].ravel())), (n, n))
    adj = adj.tocsr()
    common = np.asarray(adj[a].multiply(adj[b]).sum(axis=1)).ravel()
    ok = np.where(be, common == 1, common == 2) & ~(~be & bv[a] & bv[b])
    # opposite vertices keep enough neighbours: >= 3 inside, >= 2 on the boundary
    min_deg = np.where(bv, 3, 4)
    opp_ok = np.ones(len(e), dtype=bool)
    np.logical_and.at(opp_ok, s["he_edge"], deg[s["opp"]] >= min_deg[s["opp"]])
    ok &= opp_ok
    # shortest first; a seeded jitter breaks the ties of regular meshes, where equal-length
    # chains would otherwise have a single local minimum
    length = np.linalg.norm(v[a] - v[b], axis=1) * (1.0 + 0.25 * rng.random(len(e)))
    big = np.iinfo(np.int64).max
    # a few passes: collapses refused for folding are excluded and the selection is redone, so
    # that one bad local minimum does not block its whole neighbourhood
    for _ in range(8):
        prio = np.full(len(e), big, dtype=np.int64)
        cand = np.flatnonzero(ok)
        if cand.size == 0:
            return v, f
        prio[cand[np.argsort(length[cand], kind="stable")]] = np.arange(cand.size)
        m1 = np.full(n, big, dtype=np.int64)
        np.minimum.at(m1, a, prio)
        np.minimum.at(m1, b, prio)
        m2 = m1.copy()
        np.minimum.at(m2, a, m1[b])
        np.minimum.at(m2, b, m1[a])
        sel = np.flatnonzero(ok & (prio == np.minimum(m2[a], m2[b])))
        # opposite vertices of two selected edges lose two neighbours
        loss = np.zeros(n, dtype=np.int64)
        np.add.at(loss, s["opp"][np.isin(s["he_edge"], sel)], 1)
        keep = np.ones(len(e), dtype=bool)
        np.logical_and.at(
            keep, s["he_edge"], deg[s["opp"]] - loss[s["opp"]] >= min_deg[s["opp"]] - 1
        )
        ok[sel[~keep[sel]]] = False
        sel = sel[keep[sel]]
        if sel.size == 0:
            continue
        # new position: midpoint, or the boundary end of an interior edge touching the boundary
        sa, sb = a[sel], b[sel]
        pos = 0.5 * (v[sa] + v[sb])
        only_a = ~be[sel] & bv[sa]
        only_b = ~be[sel] & bv[sb]
        pos[only_a] = v[sa[only_a]]
        pos[only_b] = v[sb[only_b]]
        # refuse collapses that fold a surviving face (its normal turning by more than 60 deg)
        target = np.arange(n)
        target[sb] = sa
        new_v = v.copy()
        new_v[sa] = pos
        new_v[sb] = pos
        nf = target[f]
        alive = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 2] != nf[:, 0])
        touched = np.zeros(n, dtype=bool)
        touched[sa] = touched[sb] = True
        fm = np.flatnonzero(alive & touched[f].any(axis=1))
        bad_faces = fm[~_same_orientation(v, f[fm], new_v, f[fm])]
        drop = np.zeros(sel.size, dtype=bool)
        if bad_faces.size:
            edge_of_vertex = np.full(n, -1, dtype=np.int64)
            edge_of_vertex[sa] = edge_of_vertex[sb] = np.arange(sel.size)
            owners = edge_of_vertex[f[bad_faces]]
            drop[owners[owners >= 0]] = True
            ok[sel[drop]] = False
        if not drop.all():
            sel, pos = sel[~drop], pos[~drop]
            sa, sb = a[sel], b[sel]
            break
    else:
        return v, f
    # keep the shortest collapses that are needed (2 faces per interior edge, 1 per boundary edge)
    order = np.argsort(prio[sel])
    removed = np.cumsum(np.where(be[sel[order]], 1, 2))
    take = order[: int(np.searchsorted(removed, n_remove)) + 1]
    sa, sb, pos = sa[take], sb[take], pos[take]
    target = np.arange(n)
    target[sb] = sa
    v = v.copy()
    v[sa] = pos
    f = target[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    return v[used], (np.cumsum(used) - 1)[f]


def _same_orientation(v0: np.ndarray, f0: np.ndarray, v1: np.ndarray, f1: np.ndarray) -> np.ndarray:
    """True where triangle ``f1`` of ``v1`` keeps the orientation of ``f0`` of ``v0`` (cos > 0.5)."""

    def normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
        p = v[f]
        d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        if v.shape[1] == 3:
            return np.cross(d1, d2)
        # outside R^3: compare areas via the Gram determinant instead of normals
        g = (
            np.einsum("ij,ij->i", d1, d1) * np.einsum("ij,ij->i", d2, d2)
            - np.einsum("ij,ij->i", d1, d2) ** 2
        )
        return np.sqrt(np.maximum(g, 0.0))[:, None]

    n0, n1 = normals(v0, f0), normals(v1, f1)
    dot = np.einsum("ij,ij->i", n0, n1)
    return dot > 0.5 * np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1)


def decimate(mesh: SurfaceMesh, max_faces: int) -> SurfaceMesh:
    """Reduce a mesh to at most ``max_faces`` triangles without changing its topology.

    Parallel rounds of shortest-edge collapses (midpoint placement; boundary vertices stay on the
    boundary) that respect the link condition, so genus, boundary loops and components are
    preserved; collapses that would fold a face over are skipped. The result is checked again.

    Parameters
    ----------
    mesh : SurfaceMesh
        Input mesh (returned unchanged if it already has at most ``max_faces`` faces).
    max_faces : int
        Target face count, >= 1.

    Returns
    -------
    SurfaceMesh
        With ``n_faces <= max_faces`` and the same genus, n_boundaries and n_components.

    Raises
    ------
    MeshLoadError
        Code ``decimation_changes_topology`` when the target cannot be reached without changing
        the topology (or folding faces), e.g. a torus asked for fewer faces than it can have.
    """
    if int(max_faces) < 1:
        raise ValueError(f"max_faces must be >= 1, got {max_faces}")
    if mesh.n_faces <= max_faces:
        return mesh
    v, f = np.array(mesh.vertices, dtype=np.float64), np.array(mesh.faces, dtype=np.int64)
    rng = np.random.default_rng(0)  # deterministic: the same mesh always decimates the same way
    for _ in range(500):
        if f.shape[0] <= max_faces:
            break
        nv, nf = v.shape[0], f.shape[0]
        v, f = _collapse_round(v, f, nf - max_faces, rng)
        if f.shape[0] == nf and v.shape[0] == nv:
            break
    topo = (mesh.genus, mesh.n_boundaries, mesh.n_components)
    what = f"genus {topo[0]}, {topo[1]} boundary loops, {topo[2]} components"
    if f.shape[0] > max_faces:
        raise MeshLoadError(
            "decimation_changes_topology",
            f"the mesh ({mesh.n_faces} faces; {what}) cannot be reduced to {max_faces} faces "
            f"without changing its topology or folding faces; the smallest reached is "
            f"{f.shape[0]} faces: raise max_faces",
        )
    try:
        out = SurfaceMesh(v, f)
    except MeshError as exc:
        raise MeshLoadError(
            "decimation_changes_topology", f"decimation produced an invalid mesh ({exc})"
        ) from None
    if (out.genus, out.n_boundaries, out.n_components) != topo:
        raise MeshLoadError(
            "decimation_changes_topology",
            f"decimating to {max_faces} faces would change the topology from {what} to genus "
            f"{out.genus}, {out.n_boundaries} boundary loops, {out.n_components} components",
        )
    return out
