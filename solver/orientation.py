"""Consistent orientation of triangle lists: which faces to flip so that neighbours agree."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def orientation_flips(faces: np.ndarray) -> np.ndarray | None:
    """Faces to flip so that every edge shared by two faces is traversed once in each direction.

    Faces are connected through edges that exactly two of them share (edges of one face or of
    three and more join nothing). Within each connected part the orientation of the majority is
    kept (on a tie, the faces as given).

    Parameters
    ----------
    faces : (m, 3) int
        Vertex indices >= 0.

    Returns
    -------
    (m,) bool or None
        True for the faces to reverse; None when a part is not orientable (a Moebius band).

    >>> f = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 4]])
    >>> orientation_flips(f).tolist()
    [False, True, False]
    """
    f = np.asarray(faces, dtype=np.int64)
    m = f.shape[0]
    if m == 0:
        return np.zeros(0, dtype=bool)
    n = int(f.max()) + 1
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    key = np.minimum(tail, head) * n + np.maximum(tail, head)
    order = np.argsort(key, kind="stable")
    k = key[order]
    # runs of exactly two equal keys: the two half-edges of an edge shared by two faces
    pair = np.flatnonzero(
        (k[1:] == k[:-1]) & np.r_[True, k[1:-1] != k[:-2]] & np.r_[k[2:] != k[1:-1], True]
    )
    h0, h1 = order[pair], order[pair + 1]
    same = tail[h0] == tail[h1]  # both faces run the edge the same way: one must flip
    f0, f1 = h0 // 3, h1 // 3
    # doubled face graph: node i is face i as given, node i + m is face i reversed
    src = np.concatenate([f0[~same], f0[~same] + m, f0[same], f0[same] + m])
    dst = np.concatenate([f1[~same], f1[~same] + m, f1[same] + m, f1[same]])
    g = sp.coo_matrix((np.ones(src.size, dtype=np.int8), (src, dst)), shape=(2 * m, 2 * m))
    _, lab = connected_components(g, directed=False)
    if np.any(lab[:m] == lab[m:]):
        return None
    part = np.minimum(lab[:m], lab[m:])
    flip = lab[:m] != part
    n_flip = np.bincount(part, weights=flip, minlength=2 * m)
    n_all = np.bincount(part, minlength=2 * m)
    return np.where(n_flip[part] * 2 > n_all[part], ~flip, flip)
