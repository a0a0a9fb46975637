"""Text meshes: bounded checks of the line structure, and the strict, vectorised tokenizer that
the OBJ, OFF and ASCII PLY parsers share.

Before a text file is split into lines, :func:`check_line_structure` refuses one that is mostly
blank or comment lines, or has a line longer than :data:`MAX_LINE_BYTES`, in two byte-level passes:
the tokenizer's memory grows with the number of lines and tokens, so padding must never reach it.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.ingest.errors import MeshLoadError, invalid
from service.ingest.sniff import PLY_HEADER_LIMIT, is_binary_stl

__all__ = [
    "FREE_PADDING_LINES",
    "MAX_LINE_BYTES",
    "PADDING_CHECK_BYTES",
    "STRING_DTYPE",
    "check_line_structure",
    "fan_triangulate",
    "gather_ragged",
    "text_lines",
    "to_numbers",
    "split_tokens",
    "xyz",
]

#: Variable-width strings, the tokenizer's dtype.
STRING_DTYPE = np.dtypes.StringDType()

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


_LINE_BLOCK = 1 << 20  # bytes scanned per step of check_line_structure
_NEWLINE, _HASH, _SPACE = 10, ord("#"), 32
_CONTENT_BYTE = re.compile(rb"[^\x00-\x20]")


#: Text formats whose writers put a whole array on one line (legacy VTK): no line-length limit,
#: their readers take a line's numbers without splitting it into tokens first.
LONG_LINE_FORMATS = frozenset({"vtk"})


def _is_text(data: bytes, fmt: str) -> bool:
    if fmt in ("medit", "gmsh", "vtk"):  # the solid checks call this only for their text files
        return True
    if fmt in ("obj", "off"):
        return True
    if fmt == "stl":
        return not is_binary_stl(data)
    return re.search(rb"(?m)^format[ \t]+ascii", data[:PLY_HEADER_LIMIT]) is not None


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
    first non-blank byte is ``#`` is a comment line. Binary PLY and STL pass unchecked; the text
    solids (``medit``, ``gmsh``, ``vtk``) are checked alike, legacy VTK without the line-length
    limit (:data:`LONG_LINE_FORMATS`).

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
    service.ingest.errors.MeshLoadError: the OBJ file has a line of 80000 bytes, ...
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
    if tally.longest > MAX_LINE_BYTES and fmt not in LONG_LINE_FORMATS:
        raise MeshLoadError(
            "bad_line_structure",
            f"the {name} file has a line of {tally.longest} bytes, more than the "
            f"{MAX_LINE_BYTES}-byte limit of one line; a vertex or face takes one short line",
        )


def _line_end(data: bytes, position: int) -> int:
    """Offset just past the line that contains ``position`` (a line longer than a block)."""
    end = data.find(b"\n", position)
    return len(data) if end < 0 else end + 1


_SPACES = re.compile(r" {2,}")
_WS_TABLE = str.maketrans({"\t": " ", "\f": " ", "\v": " ", "\x00": " "})


def text_lines(text: str, *, comments: bool) -> np.ndarray:
    """Lines of ``text`` with whitespace normalised to single spaces, stripped (StringDType)."""
    text = text.replace("\r\n", "\n").replace("\r", "\n").translate(_WS_TABLE)
    if comments:
        text = re.sub(r"#[^\n]*", "", text)
    text = _SPACES.sub(" ", text)
    return np.strings.strip(np.array(text.split("\n"), dtype=STRING_DTYPE))


def split_tokens(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat tokens of normalised lines, tokens per line and the first token of each line.

    Returns ``(tokens (T,) StringDType, counts (L,) int64, starts (L,) int64)``.
    """
    counts = np.where(np.strings.str_len(lines) > 0, np.strings.count(lines, " ") + 1, 0)
    counts = counts.astype(np.int64)
    joined = " ".join(lines[counts > 0].tolist())
    tokens = np.array(joined.split(" ") if joined else [], dtype=STRING_DTYPE)
    starts = np.cumsum(counts) - counts
    return tokens, counts, starts


def to_numbers(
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
        raise invalid(f"{what}{where} contains{shown}, which is not {kind}") from None


def gather_ragged(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Flat indices ``starts[i] + 0 .. starts[i] + lengths[i] - 1`` for all i, concatenated."""
    total = int(lengths.sum())
    first = np.cumsum(lengths) - lengths
    within = np.arange(total, dtype=np.int64) - np.repeat(first, lengths)
    return np.repeat(starts, lengths) + within


def fan_triangulate(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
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


def xyz(lines: np.ndarray, line_numbers: np.ndarray, fmt: str, skip: int = 0) -> np.ndarray:
    """First three numbers of each line after ``skip`` tokens -> (L, 3) float64."""
    toks, counts, starts = split_tokens(lines)
    short = counts < skip + 3
    if short.any():
        i = int(np.flatnonzero(short)[0])
        raise invalid(
            f"{fmt} vertex on line {int(line_numbers[i])} has {int(counts[i]) - skip} "
            f"coordinates; expected 3 (x y z)"
        )
    idx = (starts + skip)[:, None] + np.arange(3)
    rows = np.broadcast_to(line_numbers[:, None], idx.shape)
    return to_numbers(toks[idx], np.float64, f"{fmt} vertex data", rows)
