"""Repairs of a triangle list that have one sound answer, each counted in a record.

On vertex coordinates ``v (n, 3)`` and faces ``f (m, 3)`` (indices already range-checked),
:func:`repair_faces` runs the first four in this order, then
:func:`service.ingest.repair.repaired_mesh` orients and calls :func:`flip_zero_area`:

``repeated_vertex_faces``
    faces that use one vertex twice (the poles of a UV sphere, corners merged into one) are
    dropped: they have no area and their edges are covered by their neighbours.
``duplicate_faces``
    extra copies of a face with the same orientation are dropped (one is kept).
``opposite_face_pairs``
    a face listed once in each orientation closes a zero-volume pocket (two solids glued on a
    face): both copies are dropped, the pocket opens into one surface. (A mesh whose every face
    comes in both orientations is a double-sided sheet: one side is kept, as duplicates.)
``split_vertices``
    a vertex whose faces form several fans joined only at the vertex (a bow-tie) or through an
    edge of three or more faces (sheets meeting at an edge) gets one copy per fan; an edge still
    shared by more than two faces afterwards is ambiguous and refused, naming it.
``flipped_faces``
    faces reversed so that every interior edge is run once each way (majority kept per part).
``zero_area_faces``
    a face with three collinear vertices is removed by flipping its longest edge: the middle
    vertex then splits the neighbour across that edge, so the surface stays closed and its
    geometry is unchanged (on a boundary edge the face is simply dropped).

Everything is vectorised over the faces; the flips run in rounds of independent flips, as many
rounds as there are degenerate faces in a row at most.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from service.ingest.errors import MeshLoadError
from solver.checks import degenerate_faces

__all__ = ["REPAIR_NAMES", "describe_repairs", "flip_zero_area", "repair_faces", "zero_area"]

#: What :func:`repair_faces` may record, in pipeline order, with the words the page shows.
REPAIR_NAMES = {
    "merged_vertices": "duplicate vertices merged",
    "unreferenced_vertices": "unused vertices dropped",
    "repeated_vertex_faces": "faces using one vertex twice dropped",
    "duplicate_faces": "duplicate faces dropped",
    "opposite_face_pairs": "face pairs of opposite orientation dropped",
    "split_vertices": "non-manifold vertices split",
    "flipped_faces": "faces re-oriented",
    "zero_area_faces": "zero-area faces removed",
    "small_components": "stray components dropped",
}


def describe_repairs(record: dict[str, int]) -> str:
    """The record in words: ``"12 duplicate faces dropped, 1 non-manifold vertices split"``."""
    return ", ".join(f"{n} {REPAIR_NAMES.get(k, k)}" for k, n in record.items())


#: Rounds of edge flips before the remaining zero-area faces are refused.
MAX_FLIP_ROUNDS = 64


def _edge_keys(f: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half-edges of ``f``: (tail, head, undirected key), face ``i`` owns rows 3i..3i+2."""
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    key = np.minimum(tail, head) * np.int64(n) + np.maximum(tail, head)
    return tail, head, key


def zero_area(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(m,) bool: faces that :class:`~solver.mesh.SurfaceMesh` refuses as of zero area
    (:func:`solver.checks.degenerate_faces`)."""
    return degenerate_faces(v, f)


def _drop_repeated(f: np.ndarray) -> tuple[np.ndarray, int]:
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    return f[~rep], int(rep.sum())


def _drop_duplicates(f: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(faces, same-orientation copies dropped, opposite pairs dropped)."""
    if f.shape[0] == 0:
        return f, 0, 0
    s = np.sort(f, axis=1)
    # orientation parity: a face is an even permutation of its sorted vertices or an odd one
    parity = (
        np.all(f == s, axis=1)
        | np.all(f == np.roll(s, -1, axis=1), axis=1)
        | np.all(f == np.roll(s, 1, axis=1), axis=1)
    )
    n = int(s.max()) + 1
    if n < 2_000_000:  # one int64 key per face: n**3 < 2**63
        key = (s[:, 0] * n + s[:, 1]) * n + s[:, 2]
        _, group, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:
        _, group, counts = np.unique(s, axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    if counts.max(initial=1) == 1:
        return f, 0, 0
    n_even = np.bincount(group, weights=parity, minlength=counts.size).astype(np.int64)
    n_odd = counts - n_even
    pairs = np.minimum(n_even, n_odd)
    surplus = np.abs(n_even - n_odd)
    keep_parity = n_even > n_odd  # the orientation that is left after cancelling pairs
    # keep the first face of each group with the surviving orientation, when one survives
    candidate = (parity == keep_parity[group]) & (surplus[group] > 0)
    order = np.flatnonzero(candidate)
    _, first = np.unique(group[order], return_index=True)
    keep = np.zeros(f.shape[0], dtype=bool)
    keep[order[first]] = True
    n_pairs = int(pairs.sum())
    n_dupes = int(np.maximum(surplus - 1, 0).sum())
    if not keep.any():  # a double-sided sheet, every face in both orientations: keep one side
        _, first = np.unique(group, return_index=True)
        keep[first] = True
        return f[keep], f.shape[0] - first.size, 0
    return f[keep], n_dupes, n_pairs


def _split_fans(f: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Give every fan of faces around a vertex its own copy of the vertex.

    Corners at one vertex are joined when their faces share an edge of exactly two faces at that
    vertex. Returns ``(faces, source vertex of each new vertex, number of added copies)``.
    """
    m = f.shape[0]
    corner_vertex = f.ravel()  # corner 3i + j is vertex f[i, j]
    tail, head, key = _edge_keys(f, n)
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    manifold = counts[inv.ravel()] == 2
    # half-edge h (tail -> head) of face i touches the corners at tail (3i + j) and at head
    h = np.arange(3 * m)
    face = h // 3
    c_tail = h
    c_head = 3 * face + (h % 3 + 1) % 3
    # the two half-edges of one manifold edge: link the corners at equal vertices
    sel = np.flatnonzero(manifold)
    order = sel[np.argsort(key[sel], kind="stable")]
    a, b = order[0::2], order[1::2]
    # a and b run the same edge; match corners by vertex
    same_dir = tail[a] == tail[b]
    a_at_tail, a_at_head = c_tail[a], c_head[a]
    b_at_tail = np.where(same_dir, c_tail[b], c_head[b])
    b_at_head = np.where(same_dir, c_head[b], c_tail[b])
    src = np.concatenate([a_at_tail, a_at_head])
    dst = np.concatenate([b_at_tail, b_at_head])
    g = sp.coo_matrix((np.ones(src.size, np.int8), (src, dst)), shape=(3 * m, 3 * m))
    n_lab, lab = connected_components(g, directed=False)
    # one new vertex per (vertex, fan); the first fan of each vertex keeps the vertex's index
    fan_vertex = np.zeros(n_lab, dtype=np.int64)
    fan_vertex[lab] = corner_vertex
    order = np.lexsort((np.arange(n_lab), fan_vertex))
    sorted_v = fan_vertex[order]
    first_of_vertex = np.r_[True, sorted_v[1:] != sorted_v[:-1]]
    extra = np.flatnonzero(~first_of_vertex)
    new_index = np.empty(n_lab, dtype=np.int64)
    new_index[order[first_of_vertex]] = sorted_v[first_of_vertex]
    new_index[order[extra]] = n + np.arange(extra.size)
    return new_index[lab].reshape(m, 3), sorted_v[extra], int(extra.size)


def _refuse_ambiguous_edges(before: np.ndarray, after: np.ndarray, n: int, n_new: int) -> None:
    """Refuse when the fans split at an edge of three or more faces do not pair its faces into
    closed sheets: every copy of such an edge must have exactly two faces afterwards (a copy
    with one face, or still more than two, would be a guess of which faces belong together)."""
    _, _, key0 = _edge_keys(before, n)
    uniq0, inv0, count0 = np.unique(key0, return_inverse=True, return_counts=True)
    crowded = count0[inv0.ravel()] > 2
    if not crowded.any():
        return
    _, _, key1 = _edge_keys(after, n + n_new)
    _, inv1, count1 = np.unique(key1, return_inverse=True, return_counts=True)
    wrong = crowded & (count1[inv1.ravel()] != 2)  # half-edges line up: faces keep their rows
    if not wrong.any():
        return
    h = int(np.flatnonzero(wrong)[0])
    e = int(inv0.ravel()[h])
    faces = np.flatnonzero(inv0.ravel() == e) // 3
    u, w = int(uniq0[e] // n), int(uniq0[e] % n)
    n_bad = int(np.unique(inv0.ravel()[wrong]).size)
    raise MeshLoadError(
        "non_manifold",
        f"edge ({u}, {w}) is shared by {int(count0[e])} faces "
        f"({', '.join(str(int(x)) for x in faces[:6])}); a manifold edge has at most 2 faces, and "
        f"which of them belong to one sheet is ambiguous ({n_bad} such edges): remove the extra "
        "faces or split the mesh into its parts",
    )


def flip_zero_area(
    v: np.ndarray, f: np.ndarray, mark: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove zero-area faces by flipping their longest edge (or dropping them on a boundary).

    ``mark`` is a per-face flag carried along (the two faces of a flip inherit the flag of the
    neighbour they split). Returns ``(faces, mark, number of zero-area faces removed)``; faces
    that cannot be removed this way are left for validation to refuse.
    """
    removed = 0
    for _ in range(MAX_FLIP_ROUNDS):  # rounds of independent flips
        bad = np.flatnonzero(zero_area(v, f))
        if bad.size == 0:
            break
        n = v.shape[0]
        tail, head, key = _edge_keys(f, n)
        p = v[f[bad]]
        length = np.sum((p[:, [1, 2, 0]] - p) ** 2, axis=2)
        j = np.argmax(length, axis=1)  # longest edge: half-edge 3 * bad + j, a -> b
        he = 3 * bad + j
        a, b = tail[he], head[he]
        c = f[bad, (j + 2) % 3]
        # the neighbour across a -> b runs b -> a
        order = np.argsort(key, kind="stable")
        sk = key[order]
        lo = np.searchsorted(sk, key[he], side="left")
        hi = np.searchsorted(sk, key[he], side="right")
        two = (hi - lo) == 2
        one = (hi - lo) == 1
        other = np.where(order[lo] == he, order[np.minimum(lo + 1, sk.size - 1)], order[lo])
        nb = other // 3
        d = f[nb, (other % 3 + 2) % 3]
        cd = np.minimum(c, d) * np.int64(n) + np.maximum(c, d)
        flip = (
            two
            & (tail[other] == b)
            & (head[other] == a)
            & (d != c)
            & ~np.isin(nb, bad)
            & ~np.isin(cd, key)
        )
        boundary = one
        # independent changes only: each face in at most one of them this round
        used = np.concatenate([bad[flip | boundary], nb[flip]])
        count = np.bincount(used, minlength=f.shape[0])
        free = (count[bad] == 1) & (~flip | (count[nb] == 1))
        chosen = (flip | boundary) & free
        if not chosen.any():
            first = np.flatnonzero(flip | boundary)
            if first.size == 0:
                break
            chosen[first[0]] = True
        flip &= chosen
        boundary &= chosen
        drop = np.zeros(f.shape[0], dtype=bool)
        drop[bad[flip | boundary]] = True
        drop[nb[flip]] = True
        new = np.concatenate(
            [
                np.stack([a[flip], d[flip], c[flip]], axis=1),
                np.stack([d[flip], b[flip], c[flip]], axis=1),
            ]
        )
        f = np.vstack([f[~drop], new])
        mark = np.concatenate([mark[~drop], mark[nb[flip]], mark[nb[flip]]])
        removed += int(flip.sum() + boundary.sum())
    return f, mark, removed


def repair_faces(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """The topological repairs of the module docstring, up to the vertex splits (orientation and
    the zero-area flips follow in :func:`service.ingest.repair.repaired_mesh`, through
    :func:`flip_zero_area`).

    Returns ``(vertices, faces, record)``: vertices gain the copies of split vertices (unused
    vertices are left for the caller to drop); ``record`` maps the names of
    :data:`REPAIR_NAMES` to how many were repaired (only those that happened).

    Raises
    ------
    MeshLoadError
        ``non_manifold`` for an edge of three or more faces that no split separates.
    """
    record: dict[str, int] = {}
    f = np.asarray(f, dtype=np.int64)
    f, n = _drop_repeated(f)
    record["repeated_vertex_faces"] = n
    f, n_dupes, n_pairs = _drop_duplicates(f)
    record["duplicate_faces"] = n_dupes
    record["opposite_face_pairs"] = n_pairs
    if f.shape[0]:
        split, source, n_split = _split_fans(f, v.shape[0])
        _refuse_ambiguous_edges(f, split, v.shape[0], source.size)
        f, v = split, np.vstack([v, v[source]])
        record["split_vertices"] = n_split
    return v, f, {k: int(x) for k, x in record.items() if x}
