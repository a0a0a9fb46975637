"""The marching-tetrahedra table of solver.level_sets, shared by the grid extractor and the zero
surfaces of solids."""

from __future__ import annotations

import numpy as np

from solver import level_sets
from solver.level_sets import CYCLE_SIZES, CYCLES, LOCAL_EDGES, cycle_triangles, marching_cycles
from solver.solid import zero_sets

REF = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)


def test_every_sign_pattern_crosses_exactly_the_edges_with_a_sign_change() -> None:
    for code in range(16):
        neg = np.array([(code >> k) & 1 for k in range(4)], dtype=bool)
        crossed = {e for e in range(6) if neg[LOCAL_EDGES[e, 0]] != neg[LOCAL_EDGES[e, 1]]}
        size = int(CYCLE_SIZES[code])
        assert set(CYCLES[code, :size].tolist()) == crossed
        assert np.all(CYCLES[code, size:] == -1)
        assert size == {0: 0, 1: 3, 2: 4, 3: 3, 4: 0}[int(neg.sum())]


def test_cycles_are_polygons_whose_normal_points_to_the_positive_side() -> None:
    for code in range(1, 15):
        neg = np.array([(code >> k) & 1 for k in range(4)], dtype=bool)
        cyc = CYCLES[code, : CYCLE_SIZES[code]]
        # consecutive crossed edges share a vertex: they bound one face of the tetrahedron
        for a, b in zip(cyc, np.roll(cyc, -1), strict=True):
            assert len(set(LOCAL_EDGES[a]) & set(LOCAL_EDGES[b])) == 1
        mid = REF[LOCAL_EDGES[cyc]].mean(axis=1)
        normal = np.cross(mid - mid[0], np.roll(mid, -1, axis=0) - mid[0]).sum(axis=0)
        assert normal @ (REF[~neg].mean(axis=0) - REF[neg].mean(axis=0)) > 0


def test_one_table_serves_the_grid_extractor_and_the_solid_zero_surfaces() -> None:
    again = marching_cycles()
    np.testing.assert_array_equal(again[0], CYCLES)
    np.testing.assert_array_equal(again[1], CYCLE_SIZES)
    assert zero_sets.CYCLES is level_sets.CYCLES
    assert zero_sets.cycle_triangles is level_sets.cycle_triangles


def test_quads_split_along_the_shorter_diagonal() -> None:
    # a unit square with vertex 2 pulled out: diagonal 1-3 is shorter than 0-2
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 2.0], [0.0, 1.0]])
    corner = np.array([[0, 1, 2, 3], [0, 2, 3, -1]])
    tri = cycle_triangles(corner, np.array([4, 3]), pts)
    assert tri.tolist() == [[0, 2, 3], [0, 1, 3], [1, 2, 3]]
    square = pts.copy()
    square[2] = [1.0, 1.0]
    tri = cycle_triangles(corner[:1], np.array([4]), square)
    assert tri.tolist() == [[0, 1, 2], [0, 2, 3]]
