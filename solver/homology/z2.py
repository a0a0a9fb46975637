"""Z_2 linear algebra on bit-packed rows: ranks of homology classes."""

from __future__ import annotations

import numpy as np


def n_words(n_bits: int) -> int:
    """uint64 words that hold ``n_bits`` bits (at least one)."""
    return max(1, (n_bits + 63) // 64)


def unpack_bits(words: np.ndarray, n_bits: int) -> np.ndarray:
    """(k, W) uint64 -> (k, n_bits) uint8 of 0/1, bit j of word w is column 64 w + j."""
    w = np.ascontiguousarray(words, dtype="<u8")
    bits = np.unpackbits(w.view(np.uint8).reshape(w.shape[0], -1), axis=1, bitorder="little")
    return bits[:, :n_bits].astype(np.uint8)


def words_to_int(row: np.ndarray) -> int:
    """A row of uint64 words as one Python integer (word w holds bits 64 w .. 64 w + 63)."""
    return sum(int(x) << (64 * i) for i, x in enumerate(row))


def z2_rank(classes: np.ndarray) -> int:
    """Rank over Z_2 of a 0/1 matrix.

    Parameters
    ----------
    classes : ndarray, shape (k, r)
        Rows are Z_2 vectors (any integer dtype; only the parity of each entry is used).

    Returns
    -------
    int
        Dimension of the span of the rows.
    """
    a = np.asarray(classes, dtype=np.int64) & 1
    if a.ndim != 2:
        raise ValueError(f"classes must be a 2-D (k, r) array, got shape {a.shape}")
    basis: dict[int, int] = {}
    for row in np.packbits(a.astype(np.uint8), axis=1, bitorder="little"):
        x = int.from_bytes(row.tobytes(), "little")
        while x:
            h = x.bit_length() - 1
            if h not in basis:
                basis[h] = x
                break
            x ^= basis[h]
    return len(basis)
