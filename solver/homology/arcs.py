"""Arcs of a homology basis: shortest paths between boundary loops."""

from __future__ import annotations

import numpy as np

from ..cuts import Cut
from ..mesh import SurfaceMesh
from .forests import Forest, edge_length_graph, shortest_forest


def _arc_from_forest(pred: np.ndarray, end: int) -> Cut:
    """Arc from the source that reached ``end`` to ``end``, following predecessors."""
    f = Forest(pred)
    path = f.ancestor(np.full(int(f.depth[end]) + 1, end), np.arange(int(f.depth[end]) + 1))
    return Cut(tuple(path[::-1].tolist()), closed=False)


def _loops_by_component(mesh: SurfaceMesh) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for i, c in enumerate(mesh.boundary_loop_component.tolist()):
        out.setdefault(int(c), []).append(i)
    return out


def shortest_arcs(mesh: SurfaceMesh) -> list[Cut]:
    """Per component, b - 1 arcs forming a minimum spanning tree of its boundary loops."""
    by_comp = {c: lp for c, lp in _loops_by_component(mesh).items() if len(lp) >= 2}
    if not by_comp:
        return []
    loops = mesh.boundary_loops
    label = mesh.boundary_loop_of_vertex
    bverts = np.concatenate(loops)
    blabel = label[bverts]
    arcs: list[Cut] = []
    for mask in (mesh.edge_faces[:, 1] >= 0, np.ones(mesh.n_edges, dtype=bool)):
        graph = edge_length_graph(mesh, mask)
        pairs: dict[int, list[tuple[float, int, int, int, int]]] = {c: [] for c in by_comp}
        preds: list[np.ndarray] = []
        for r in range(max(len(lp) for lp in by_comp.values())):
            src_loops = [lp[r] for lp in by_comp.values() if len(lp) > r]
            sources = np.concatenate([loops[i] for i in src_loops])
            dist, pred, _ = shortest_forest(graph, sources)
            preds.append(pred)
            d = dist[bverts]
            order = np.lexsort((bverts, d, blabel))
            ul, first = np.unique(blabel[order], return_index=True)
            best = order[first]
            for c, lp in by_comp.items():
                if len(lp) <= r:
                    continue
                for j in lp[r + 1 :]:
                    k = int(best[np.searchsorted(ul, j)])
                    if np.isfinite(d[k]):
                        pairs[c].append((float(d[k]), lp[r], j, int(bverts[k]), r))
        arcs = []
        complete = True
        for c, lp in by_comp.items():
            parent = {i: i for i in lp}

            def find(i: int, parent: dict[int, int] = parent) -> int:
                while parent[i] != i:
                    parent[i] = parent[parent[i]]
                    i = parent[i]
                return i

            n_arcs = 0
            for _, i, j, end, r in sorted(pairs[c]):
                ri, rj = find(i), find(j)
                if ri == rj:
                    continue
                parent[rj] = ri
                arcs.append(_arc_from_forest(preds[r], end))
                n_arcs += 1
            complete &= n_arcs == len(lp) - 1
        if complete:
            return arcs
    raise RuntimeError("internal error: boundary loops of a component are not connected")


def star_arcs(mesh: SurfaceMesh) -> list[Cut]:
    """Per component, arcs from boundary loop 0 to each other loop, avoiding the others."""
    by_comp = {c: lp for c, lp in _loops_by_component(mesh).items() if len(lp) >= 2}
    if not by_comp:
        return []
    loops = mesh.boundary_loops
    label = mesh.boundary_loop_of_vertex
    local = np.full(mesh.n_boundaries, -1, dtype=np.int64)
    for lp in by_comp.values():
        local[lp] = np.arange(len(lp))
    interior = mesh.edge_faces[:, 1] >= 0
    edges = mesh.edges
    arcs: list[Cut] = []
    for r in range(1, max(len(lp) for lp in by_comp.values())):
        todo = [(lp[0], lp[r]) for lp in by_comp.values() if len(lp) > r]
        # vertices of loops other than 0 and r are blocked
        vloc = np.where(label >= 0, local[np.maximum(label, 0)], -1)
        blocked = (vloc > 0) & (vloc != r)
        ok = ~blocked[edges[:, 0]] & ~blocked[edges[:, 1]]
        for mask in (interior & ok, interior, np.ones(mesh.n_edges, dtype=bool)):
            graph = edge_length_graph(mesh, mask)
            sources = np.concatenate([loops[s] for s, _ in todo])
            dist, pred, _ = shortest_forest(graph, sources)
            missing = []
            for s, t in todo:
                tv = loops[t]
                k = int(np.lexsort((tv, dist[tv]))[0])
                if np.isfinite(dist[tv[k]]):
                    arcs.append(_arc_from_forest(pred, int(tv[k])))
                else:
                    missing.append((s, t))
            todo = missing
            if not todo:
                break
        if todo:  # pragma: no cover - a component is connected
            raise RuntimeError("internal error: boundary loops of a component are not connected")
    return arcs
