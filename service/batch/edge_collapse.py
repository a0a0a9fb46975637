"""Topology-preserving shortest-edge collapse: the decimation that needs no library and never
changes genus, boundary loops or components (the fallback of :mod:`service.batch.decimate`)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["collapse_edges"]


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


def collapse_edges(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int, rounds: int = 500
) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges until at most ``max_faces`` triangles are left or no collapse is allowed.

    Parallel rounds of shortest-edge collapses (midpoint placement; boundary vertices stay on the
    boundary) that respect the link condition, so genus, boundary loops and components are
    preserved; collapses that would fold a face over are skipped. Deterministic: the tie-breaking
    jitter is seeded.

    Parameters
    ----------
    vertices : (n, d) float64
    faces : (m, 3) int64
    max_faces : int
        Target face count.
    rounds : int
        Most collapse rounds.

    Returns
    -------
    (vertices (n', d), faces (m', 3))
        ``m' > max_faces`` when the target cannot be reached without changing the topology.
    """
    v, f = np.array(vertices, dtype=np.float64), np.array(faces, dtype=np.int64)
    rng = np.random.default_rng(0)  # deterministic: the same mesh always decimates the same way
    for _ in range(rounds):
        if f.shape[0] <= max_faces:
            break
        nv, nf = v.shape[0], f.shape[0]
        v, f = _collapse_round(v, f, nf - max_faces, rng)
        if f.shape[0] == nf and v.shape[0] == nv:
            break
    return v, f
