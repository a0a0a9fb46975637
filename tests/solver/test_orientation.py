"""solver.orientation: the faces to flip for a consistent orientation, per connected part."""

from __future__ import annotations

import numpy as np
import pytest

from solver import shapes
from solver.orientation import orientation_flips


def directed_edges_agree(faces: np.ndarray) -> bool:
    """Every directed edge occurs at most once (neighbours traverse shared edges oppositely)."""
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return len(np.unique(he, axis=0)) == len(he)


def apply(faces: np.ndarray, flip: np.ndarray) -> np.ndarray:
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_scrambled_torus_gets_its_orientation_back(seed: int) -> None:
    _, f = shapes.torus(nu=12, nv=8)
    rng = np.random.default_rng(seed)
    scrambled = rng.random(len(f)) < 0.3  # a minority of faces reversed
    g = apply(f, scrambled)
    assert not directed_edges_agree(g)
    flip = orientation_flips(g)
    assert flip is not None
    np.testing.assert_array_equal(flip, scrambled)  # the majority's orientation is kept
    assert directed_edges_agree(apply(g, flip))


def test_each_component_keeps_its_own_majority() -> None:
    _, f = shapes.two_components(torus_kwargs={"nu": 12, "nv": 8}, sphere_subdivisions=1)
    n_torus = 12 * 8 * 2
    reversed_ = np.zeros(len(f), dtype=bool)
    reversed_[n_torus:] = True  # the whole sphere reversed: still consistent on its own
    reversed_[n_torus] = False  # ... but for one face
    flip = orientation_flips(apply(f, reversed_))
    assert flip is not None
    assert not flip[:n_torus].any()
    assert flip.sum() == 1 and flip[n_torus]


def test_a_moebius_band_is_not_orientable() -> None:
    n = 8  # a strip of n quads whose ends are glued with a half twist
    top, bottom = np.arange(n), np.arange(n, 2 * n)
    faces = []
    for i in range(n):
        a, b = top[i], bottom[i]
        c, d = (top[i + 1], bottom[i + 1]) if i + 1 < n else (bottom[0], top[0])
        faces += [[a, b, c], [b, d, c]]
    assert orientation_flips(np.array(faces)) is None


def test_edges_of_three_faces_join_nothing_and_empty_input_is_fine() -> None:
    fan = np.array([[0, 1, 2], [0, 1, 3], [1, 0, 4]])  # edge 0-1 in three faces
    flip = orientation_flips(fan)
    assert flip is not None and not flip.any()
    assert orientation_flips(np.zeros((0, 3), dtype=np.int64)).shape == (0,)
