"""Z_2 homology coordinates of edge chains in H_1(M, dM): ranks and classes of cuts."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

from ..cuts import Cut
from ..mesh import SurfaceMesh
from .forests import Forest
from .z2 import n_words, unpack_bits

_U1 = np.uint64(1)


class HomologyCoordinates:
    """Z_2 homology coordinates of edge chains in H_1(M, dM) (see the module docstring).

    Attributes: ``n_loop_bits`` (= 2g), ``n_bits`` (= rank), ``edge_words`` (E, W) uint64 with the
    dual-cycle bits of every edge, ``loop_bit_component`` (2g,), ``eps_bit`` (n_boundaries,) bit
    index of each boundary loop or -1 for the first loop of a component.
    """

    def __init__(self, mesh: SurfaceMesh) -> None:
        n, nf, ne = mesh.n_vertices, mesh.n_faces, mesh.n_edges
        edges, ef = mesh.edges, mesh.edge_faces
        interior = ef[:, 1] >= 0
        # vertex tree containing every boundary loop except its closing edge
        weight = np.full(ne, 2.0)
        loops = mesh.boundary_loops
        if loops:
            a = np.concatenate([lp[:-1] for lp in loops])
            b = np.concatenate([lp[1:] for lp in loops])
            weight[mesh.edge_index(np.column_stack([a, b]))] = 1.0
        mst = minimum_spanning_tree(
            sp.csr_matrix((weight, (edges[:, 0], edges[:, 1])), shape=(n, n))
        ).tocoo()
        in_tree = np.zeros(ne, dtype=bool)
        in_tree[mesh.edge_index(np.column_stack([mst.row, mst.col]))] = True
        # face tree (faces only) on interior edges not in the vertex tree, rooted at a super node
        dual = np.flatnonzero(interior & ~in_tree)
        fa, fb = ef[dual, 0], ef[dual, 1]
        _, first_face = np.unique(mesh.face_component, return_index=True)
        rows = np.concatenate([fa, fb, np.full(first_face.size, nf), first_face])
        cols = np.concatenate([fb, fa, first_face, np.full(first_face.size, nf)])
        g = sp.csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(nf + 1, nf + 1))
        _, fpred = breadth_first_order(g, nf, directed=True, return_predecessors=True)
        fpred = fpred.astype(np.int64)
        fpred[nf] = -1
        if np.any(fpred[:nf] < 0):  # pragma: no cover - guaranteed by the topology
            raise RuntimeError("internal error: the face tree does not reach every face")
        child = np.flatnonzero((fpred >= 0) & (fpred < nf))
        # edge of each face-tree link: look the face pair up among the dual edges
        dual_key = np.minimum(fa, fb) * nf + np.maximum(fa, fb)
        order = np.argsort(dual_key)
        key = np.minimum(child, fpred[child]) * nf + np.maximum(child, fpred[child])
        link_edge = dual[order[np.searchsorted(dual_key[order], key)]]
        in_cotree = np.zeros(ne, dtype=bool)
        in_cotree[link_edge] = True
        leftover = np.flatnonzero(interior & ~in_tree & ~in_cotree)
        leftover = leftover[np.lexsort((leftover, mesh.face_component[ef[leftover, 0]]))]
        g2 = int(2 * mesh.genus)
        if leftover.size != g2:  # pragma: no cover - guaranteed by the topology
            raise RuntimeError(
                f"internal error: {leftover.size} leftover edges for total genus {mesh.genus}"
            )
        # boundary loops after the first of each component carry one bit each
        loop_comp = mesh.boundary_loop_component
        first_loop = np.zeros(loop_comp.size, dtype=bool)
        first_loop[np.unique(loop_comp, return_index=True)[1]] = True
        eps_bit = np.full(loop_comp.size, -1, dtype=np.int64)
        extra = np.flatnonzero(~first_loop)
        eps_bit[extra] = g2 + np.arange(extra.size)
        self.n_loop_bits = g2
        self.n_bits = g2 + int(extra.size)
        self.n_words = n_words(self.n_bits)
        self.eps_bit = eps_bit
        self.loop_bit_component = mesh.face_component[ef[leftover, 0]]
        self.loop_comp = loop_comp
        # dual cycle k: leftover edge k plus the face-tree path between its two faces; mark the
        # face-tree links on that path by XOR-ing both root paths (common parts cancel)
        words = np.zeros((ne, self.n_words), dtype=np.uint64)
        if g2:
            forest = Forest(fpred)
            marks = np.zeros((nf + 1, self.n_words), dtype=np.uint64)
            nodes, bits = [], []
            for k, lft in enumerate(leftover):
                for face in ef[lft]:
                    p = forest.path_up(int(face), nf)
                    nodes.append(p)
                    bits.append(np.full(p.size, k, dtype=np.int64))
            nd, bt = np.concatenate(nodes), np.concatenate(bits)
            for w in range(self.n_words):
                sel = (bt // 64) == w
                np.bitwise_xor.at(marks[:, w], nd[sel], _U1 << (bt[sel] % 64).astype(np.uint64))
            words[link_edge] = marks[child]
            kk = np.arange(g2)
            words[leftover, kk // 64] ^= _U1 << (kk % 64).astype(np.uint64)
        self.edge_words = words
        self.leftover = leftover
        self._edge_faces = ef
        self._face_tree = (fpred, child, link_edge)
        self._signed: np.ndarray | None = None

    def signed_edges(self) -> np.ndarray:
        """(E, 2g) int64: signed crossings of each edge, directed i -> j (i < j), with each dual
        cycle; +1 when the dual cycle crosses from the left face of i -> j to the right face."""
        if self._signed is None:
            ef, (fpred, child, link_edge) = self._edge_faces, self._face_tree
            nf = fpred.size - 1
            g2 = self.n_loop_bits
            out = np.zeros((ef.shape[0], g2), dtype=np.int64)
            if g2:
                # dual cycle k crosses leftover edge k from its left face f1 to its right face f2,
                # then returns through the face tree: up from f2, down to f1
                forest = Forest(fpred)
                marks = np.zeros((nf + 1, g2), dtype=np.int64)
                for k, lft in enumerate(self.leftover):
                    np.add.at(marks[:, k], forest.path_up(int(ef[lft, 1]), nf), 1)
                    np.add.at(marks[:, k], forest.path_up(int(ef[lft, 0]), nf), -1)
                # a link traversed child -> parent crosses its edge left-to-right iff the child
                # is the edge's left face
                side = np.where(ef[link_edge, 0] == child, 1, -1)
                out[link_edge] = marks[child] * side[:, None]
                out[self.leftover, np.arange(g2)] += 1
            self._signed = out
        return self._signed

    def cut_integers(self, mesh: SurfaceMesh, cut: Cut) -> np.ndarray:
        """(rank,) int64 signed intersection numbers of a cut (see :func:`homology_classes`)."""
        ea = cut.edge_array
        e = mesh.edge_index(ea)
        if np.any(e < 0):
            cut.validate(mesh)
        direction = np.where(ea[:, 0] < ea[:, 1], 1, -1)
        out = np.zeros(self.n_bits, dtype=np.int64)
        out[: self.n_loop_bits] = direction @ self.signed_edges()[e]
        if not cut.closed:
            label = mesh.boundary_loop_of_vertex
            for end, sign in ((cut.vertices[0], -1), (cut.vertices[-1], 1)):
                lp = int(label[end])
                if lp >= 0 and self.eps_bit[lp] >= 0:
                    out[self.eps_bit[lp]] += sign
        return out

    def chain_words(self, edge_ids: np.ndarray) -> np.ndarray:
        """Class words (W,) of the Z_2 chain with the given edges (an edge twice cancels)."""
        return np.bitwise_xor.reduce(self.edge_words[edge_ids], axis=0)

    def cut_words(self, mesh: SurfaceMesh, cut: Cut) -> np.ndarray:
        e = mesh.edge_index(cut.edge_array)
        if np.any(e < 0):
            cut.validate(mesh)  # raises with a precise message
        words = self.chain_words(e).copy()
        if not cut.closed:
            label = mesh.boundary_loop_of_vertex
            for end in (cut.vertices[0], cut.vertices[-1]):
                lp = int(label[end])
                if lp >= 0 and self.eps_bit[lp] >= 0:
                    k = int(self.eps_bit[lp])
                    words[k // 64] ^= _U1 << np.uint64(k % 64)
        return words


def homology_rank(mesh: SurfaceMesh) -> int:
    """Rank of H_1(M, dM): sum over components of ``2 g + max(b - 1, 0)``.

    >>> from solver.mesh import SurfaceMesh
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    >>> homology_rank(SurfaceMesh(v, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    0
    """
    g = mesh.component_genus
    b = mesh.component_n_boundaries
    return int((2 * g + np.maximum(b - 1, 0)).sum())


def homology_classes(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> np.ndarray:
    """Integer homology classes of oriented cuts in H_1(M, dM; Z).

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
        Closed loops or arcs with both ends on the boundary, oriented by their vertex order.

    Returns
    -------
    ndarray, shape (len(cuts), homology_rank(mesh)), int64
        Row i holds the signed intersection numbers of cut i with the same basis of H_1(M; Z) as
        :func:`z2_homology_classes` (which is this matrix mod 2): first the 2g dual cycles, then
        the boundary loops after the first of each component (+1 for an arc ending on the loop,
        -1 for one starting there). Reversing a cut negates its row; homologous cuts have equal
        rows; ``rank`` cuts form a basis over the integers iff the determinant is +-1.
    """
    coords = HomologyCoordinates(mesh)
    if len(cuts) == 0:
        return np.zeros((0, coords.n_bits), dtype=np.int64)
    return np.stack([coords.cut_integers(mesh, c) for c in cuts])


def z2_homology_classes(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> np.ndarray:
    """Z_2 homology classes of cuts in H_1(M, dM).

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
        Closed loops (absolute cycles) or arcs with both ends on the boundary.

    Returns
    -------
    ndarray, shape (len(cuts), homology_rank(mesh)), uint8
        Row i holds the Z_2 intersection numbers of cut i with a fixed basis of H_1(M; Z_2):
        first 2g dual cycles, then one boundary loop per component except its first loop. Two
        cuts are homologous (mod 2, relative to the boundary) iff their rows are equal, and a set
        of cuts is a basis of H_1(M, dM; Z_2) iff the matrix is square with full Z_2 rank.
    """
    coords = HomologyCoordinates(mesh)
    if len(cuts) == 0:
        return np.zeros((0, coords.n_bits), dtype=np.uint8)
    words = np.stack([coords.cut_words(mesh, c) for c in cuts])
    return unpack_bits(words, coords.n_bits)
