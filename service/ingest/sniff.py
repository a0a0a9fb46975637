"""Which format is an upload? Sniffed from the content alone; archives, compressed files and
other formats are named in the refusal."""

from __future__ import annotations

import re
import struct

import numpy as np

from service.ingest.errors import MeshLoadError

__all__ = [
    "FORMATS",
    "OFF_KEYWORDS",
    "PLY_HEADER_LIMIT",
    "archive_kind",
    "damaged_binary_stl",
    "first_text_token",
    "is_binary_stl",
    "sniff_format",
    "unsupported",
]

#: Formats :func:`~service.ingest.loader.parse_mesh` reads and
#: :func:`~service.ingest.write.mesh_to_bytes` writes.
FORMATS = ("obj", "ply", "stl", "off")

#: Bytes of a PLY file searched for ``end_header``.
PLY_HEADER_LIMIT = 1 << 16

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
OFF_KEYWORDS = ("OFF", "COFF", "NOFF", "CNOFF")
_OFF_KEYWORDS_BYTES = tuple(k.encode() for k in OFF_KEYWORDS)


def archive_kind(data: bytes) -> str | None:
    """What archive or compressed file ``data`` is ("a zip archive", ...), or None."""
    for magic, what in _ARCHIVES:
        if data.startswith(magic):
            return what
    if len(data) >= 262 and data[257:262] == b"ustar":
        return "a tar archive"
    return None


def is_binary_stl(data: bytes) -> bool:
    """True when the size is 84 + 50 x the facet count in the header."""
    if len(data) < 84:
        return False
    (n,) = struct.unpack_from("<I", data, 80)
    return len(data) == 84 + 50 * n


def damaged_binary_stl(data: bytes) -> str | None:
    """A message if ``data`` is a binary STL whose length does not match its facet count."""
    from solver.tolerances import STL_UNIT_NORMAL  # here: the CLI's parser imports this module

    if len(data) < 134 or is_binary_stl(data) or archive_kind(data) is not None:
        return None
    (n,) = struct.unpack_from("<I", data, 80)
    first = np.frombuffer(data, dtype="<f4", count=12, offset=84).astype(np.float64)
    if n == 0 or not (np.isfinite(first).all() and np.abs(first).max() < 1e12):
        return None
    # plausible first facet: unit (or zero) normal and a triangle of non-zero area
    normal = np.linalg.norm(first[:3])
    p = first[3:].reshape(3, 3)
    area = np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
    if not ((normal == 0 or abs(normal - 1) < STL_UNIT_NORMAL) and area > 0):
        return None
    return (
        f"the file looks like a binary STL whose header declares {n} facets "
        f"({84 + 50 * n} bytes), but it has {len(data)} bytes: it is truncated or has extra bytes"
    )


def first_text_token(data: bytes) -> bytes:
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
    if not data or archive_kind(data) is not None:
        return None
    if re.match(rb"ply[ \t]*(\r\n|\r|\n)", data[:64]):
        return "ply"
    if is_binary_stl(data):
        return "stl"
    if first_text_token(data).upper() in _OFF_KEYWORDS_BYTES:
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


def unsupported(data: bytes, filename: str | None) -> MeshLoadError:
    """The ``unsupported_format`` error for an upload that is not a mesh this service reads."""
    who = f"'{filename}'" if filename else "the file"
    supported = (
        "a single OBJ, PLY, STL or OFF surface or Medit .mesh, Gmsh .msh or legacy VTK "
        "tetrahedral solid file"
    )
    kind = archive_kind(data)
    if kind is not None:
        return MeshLoadError(
            "unsupported_format",
            f"{who} is {kind}; archives and compressed files are not accepted: use {supported} "
            "itself, uncompressed",
        )
    for magic, what in _OTHER_FORMATS:
        if data.startswith(magic):
            return MeshLoadError(
                "unsupported_format", f"{who} is {what}, not a mesh; use {supported}"
            )
    token = first_text_token(data)
    if token.upper().endswith(b"OFF") and b"\x00" not in data[:4096]:
        return MeshLoadError(
            "unsupported_format",
            f"{who} is an OFF variant ({token.decode(errors='replace')!r}) that is not supported; "
            "only OFF, COFF, NOFF and CNOFF with 3-D vertices are read",
        )
    head = data[:16]
    return MeshLoadError(
        "unsupported_format",
        f"{who} is not a mesh format this service reads (it starts with {head!r}); use "
        f"{supported} (the format is recognised from the content, not the file name)",
    )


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
