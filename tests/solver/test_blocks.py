"""Named descriptor blocks (solver.blocks): layout, the handle count, the reference floors."""

from __future__ import annotations

import numpy as np
import pytest

from solver import SurfaceMesh, describe, shapes
from solver.blocks import (
    BLOCK_FLOORS,
    CALIBRATED_KINDS,
    THIN_CONDUCTANCE,
    all_blocks,
    handle_feature,
    kind_blocks,
)
from solver.descriptors import DescriptorConfig

CONFIGS = [
    DescriptorConfig(),
    DescriptorConfig(plan="lattice", roots=2),
    DescriptorConfig(
        k=7,
        steps=4,
        generators=3,
        torus_points=4,
        torus_bands=6,
        si_hks=True,
        canon_twists=1,
        canon_bands=30,
    ),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=["default", "lattice", "other"])
def test_the_blocks_of_every_kind_tile_its_vector(cfg: DescriptorConfig) -> None:
    lengths = cfg.lengths()
    blocks = all_blocks(cfg)
    assert set(blocks) == set(cfg.kinds)
    for kind, bs in blocks.items():
        assert bs[0].start == 0 and bs[-1].stop == lengths[kind], kind
        assert all(a.stop == b.start and a.size > 0 for a, b in zip(bs, bs[1:], strict=False))
        assert len({b.name for b in bs}) == len(bs)
        assert all(b.calibrated == (kind in CALIBRATED_KINDS) for b in bs)
    # one name, one quantity: the plain blocks sit at the head of the kinds built on them
    assert kind_blocks(cfg, "canon_shapedna")[0] == kind_blocks(cfg, "shapedna")[0]
    assert [b.name for b in kind_blocks(cfg, "blocks")] == [
        "spectrum",
        "heat",
        "conductance",
        "twisted_spectra",
        "handles",
    ]
    with pytest.raises(KeyError, match="not produced"):
        kind_blocks(DescriptorConfig(), "torus_shapedna")


def test_the_handle_count_is_continuous_and_counts_thin_handles_little() -> None:
    mt = THIN_CONDUCTANCE
    assert handle_feature(np.zeros(0), 0)[0] == 0.0
    # a handle pinching off (m -> 0) counts nothing, continuously
    assert handle_feature(np.array([1e-6]), 1)[0] == pytest.approx(0.0, abs=1e-9)
    # m = m_t counts one half; two handles of m = 3 m_t count 0.9 each
    assert handle_feature(np.array([mt]), 1)[0] == pytest.approx(np.log(1.5))
    assert handle_feature(np.array([3 * mt, 3 * mt, 99.0]), 2)[0] == pytest.approx(np.log(2.8))
    # only the ``keep`` cheapest directions count (the other of each pair is ~1/m)
    assert handle_feature(np.array([0.3, 1 / 0.3]), 1)[0] == handle_feature(np.array([0.3]), 1)[0]


def test_the_floors_are_the_blocks_of_one_substantial_handle() -> None:
    """BLOCK_FLOORS: the norms of the topology blocks of the reference torus (tube radius 0.3,
    centre radius 1; conductance m = r / sqrt(R^2 - r^2) = 0.314), on two resolutions."""
    m = 0.3 / np.sqrt(1 - 0.3**2)
    for nu, nv in ((60, 20), (90, 30)):
        d = describe(SurfaceMesh(*shapes.torus(R=1.0, r=0.3, nu=nu, nv=nv)))
        x = d.vector("blocks")
        norms = {b.name: float(np.linalg.norm(x[b.slice])) for b in d.blocks["blocks"]}
        assert norms["conductance"] == pytest.approx(m**2, rel=0.01)
        for name, floor in BLOCK_FLOORS.items():
            assert norms[name] == pytest.approx(floor, rel=0.02), name


def test_a_thin_strap_moves_the_topology_blocks_by_a_fraction_of_one_handle() -> None:
    """An ellipsoid with a thin strap (conductance ~0.03) against the same ellipsoid: in the
    floor units (one substantial handle = 1) every topology block moves by less than a third."""
    base = shapes.implicit_surface(
        lambda x, y, z: (x / 1.3) ** 2 + y**2 + (z / 0.8) ** 2 - 1, [[-2, -2, -2], [2, 2, 2]], 28
    )
    strapped = SurfaceMesh(*shapes.add_strap(*base, seed=1))
    assert strapped.genus == 1
    a, s = (describe(mesh) for mesh in (SurfaceMesh(*base), strapped))
    for b in a.blocks["blocks"]:
        if b.name in BLOCK_FLOORS:
            moved = np.linalg.norm(s.vector("blocks")[b.slice] - a.vector("blocks")[b.slice])
            assert 0 < moved < BLOCK_FLOORS[b.name] / 3, b.name
