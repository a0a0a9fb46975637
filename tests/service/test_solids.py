"""Tetrahedral solids: read from Medit, Gmsh and VTK bytes through meshio, uploaded over HTTP,
described through the same job path (phases across the generators of H_2(M, dM)) and shown."""

from __future__ import annotations

import os
import tempfile

import meshio
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.ingest import parse_upload
from service.ingest.loader import MeshLoadError
from service.ingest.solid import sniff
from service.jobs.worker import run_worker
from solver import DescriptorConfig
from solver.solid import TetMesh, solid_spectrum, solid_torus
from solver.solid_descriptors import describe_solid
from tests.service.api_support import assert_problem, make_settings, upload

WRITERS = {
    "medit": ("medit", ".mesh", {}),
    "gmsh": ("gmsh22", ".msh", {"binary": False}),
    "vtk": ("vtk", ".vtk", {"binary": False}),
}


def solid_bytes(vertices: np.ndarray, tets: np.ndarray, fmt: str) -> bytes:
    """The solid written by meshio in ``fmt`` (an independent writer of the formats)."""
    writer, suffix, options = WRITERS[fmt]
    fd, path = tempfile.mkstemp(suffix=suffix)
    os.close(fd)
    try:
        meshio.write(path, meshio.Mesh(vertices, [("tetra", tets)]), file_format=writer, **options)
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


TORUS = solid_torus(cells=(2, 10, 2))


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_each_format_reads_back_the_same_solid(fmt):
    data = solid_bytes(*TORUS, fmt)
    assert sniff(data) == fmt
    loaded = parse_upload(data, f"t.{fmt}")
    assert (loaded.kind, loaded.format) == ("solid", fmt)
    reference = TetMesh(*TORUS)
    assert loaded.mesh.n_vertices == reference.n_vertices
    assert loaded.mesh.n_tets == reference.n_tets
    assert loaded.mesh.betti_numbers == reference.betti_numbers == (1, 1, 0, 0)
    np.testing.assert_allclose(loaded.mesh.vertices, TORUS[0], atol=1e-9)


def test_bad_solids_have_stable_codes():
    surface_only = solid_bytes(*TORUS, "medit").split(b"Tetrahedra")[0] + b"End\n"
    with pytest.raises(MeshLoadError) as exc:
        parse_upload(surface_only)
    assert exc.value.code == "invalid_mesh" and "no tetrahedra" in exc.value.message
    with pytest.raises(MeshLoadError) as exc:
        parse_upload(b"MeshVersionFormatted 2\nDimension 3\nVertices\n2\n0 0 zero 0\n")
    assert exc.value.code == "invalid_mesh"
    with pytest.raises(MeshLoadError) as exc:
        parse_upload(solid_bytes(*TORUS, "vtk"), max_vertices=10)
    assert exc.value.code == "too_large"
    flat = TORUS[0].copy()
    flat[:, 2] = 0.0  # every tetrahedron flattened to zero volume
    with pytest.raises(MeshLoadError) as exc:
        parse_upload(solid_bytes(flat, TORUS[1], "medit"))
    assert exc.value.code == "invalid_mesh"


def test_solid_descriptor_sweeps_the_cocycle_phase():
    mesh = TetMesh(*TORUS)
    cfg = DescriptorConfig(k=4, steps=3, ext_kinds=True, refine_min_vertices=0, refine_max_edge=0.0)
    d = describe_solid(mesh, cfg)
    assert {k: v.shape for k, v in d.vectors.items()} == {
        k: (n,) for k, n in cfg.lengths().items() if k in d.vectors
    }
    assert [f["betas"] for f in d.families] == [[0.0, np.pi / 2, np.pi]]
    for row, phase in zip((0, 1, 2), (0.0, np.pi / 2, np.pi), strict=True):
        ref = solid_spectrum(mesh, 5, mesh.cocycles, [phase])
        np.testing.assert_allclose(d.eigenvalues[row], ref.eigenvalues, rtol=1e-6, atol=1e-9)
    # the phase lifts the zero mode: the solid torus's loop carries the holonomy
    assert abs(d.eigenvalues[0, 0]) < 1e-8 < d.eigenvalues[2, 0]


def test_solid_upload_is_described_by_the_worker_and_shown(tmp_path):
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings)) as c:
        r = upload(c, solid_bytes(*TORUS, "medit"), "torus.mesh", label="solid")
        assert r.status_code == 202, r.text
        mesh = r.json()["mesh"]
        assert mesh["format"] == "medit"
        assert (mesh["topology"]["genus"], mesh["topology"]["n_components"]) == (1, 1)
        assert run_worker(settings, once=True) == 1
        mesh_id = mesh["id"]
        assert c.get(f"/v1/meshes/{mesh_id}").json()["status"] == "done"
        spectrum = c.get(f"/v1/meshes/{mesh_id}/spectrum").json()
        from solver.solid_descriptors import refine_solid

        cfg = DescriptorConfig()  # the server's: the coarse torus is refined first
        solid = refine_solid(TetMesh(*TORUS), cfg.refine_min_vertices, cfg.refine_max_edge)
        assert solid.n_vertices >= cfg.refine_min_vertices
        # the default config stores the phase-0 spectrum only (no per-generator grid)
        assert spectrum["families"] == [] and len(spectrum["eigenvalues"]) == 1
        ref0 = solid_spectrum(solid, 3, solid.cocycles, [0.0])
        np.testing.assert_allclose(
            spectrum["eigenvalues"][0][:3], ref0.eigenvalues, rtol=1e-6, atol=1e-9
        )
        ref = solid_spectrum(solid, 3, solid.cocycles, [np.pi])  # the pictures take any phase
        assert c.get(f"/v1/meshes/{mesh_id}/spectrum.png").status_code == 200
        sweep = c.get(f"/v1/meshes/{mesh_id}/spectrum.png", params={"steps": 5, "k": 4})
        assert sweep.status_code == 200 and sweep.headers["content-type"] == "image/png"
        geo = c.get(f"/v1/meshes/{mesh_id}/geometry").json()
        assert geo["kind"] == "solid" and geo["n_vertices"] == solid.boundary_surface.n_vertices
        field = c.get(f"/v1/meshes/{mesh_id}/eigenfunctions/0", params={"phases": [np.pi]})
        assert field.status_code == 200, field.text
        assert field.json()["eigenvalue"] == pytest.approx(ref.eigenvalues[0], rel=1e-6)
        assert c.get(f"/v1/meshes/{mesh_id}/thumbnail.png").status_code == 200
        assert c.get(f"/v1/meshes/{mesh_id}/eigenfunctions/0.png").status_code == 200
        assert_problem(c.get(f"/v1/meshes/{mesh_id}/zeros"), 422, "invalid_request")
        assert_problem(
            c.get(f"/v1/meshes/{mesh_id}/eigenfunctions/0", params={"phases": [1, 1]}),
            422,
            "invalid_request",
        )
        bad = upload(c, b"$MeshFormat\n2.2 0 8\n$EndMeshFormat\n", "x.msh")
        assert_problem(bad, 422, "invalid_mesh")


def test_solid_gram_of_a_solid_torus_and_its_canon_kinds():
    """Annulus a <= rho <= b swept over a height h: the harmonic form d theta / 2 pi has energy
    h ln(b / a) / 2 pi; made scale-free, Q = energy / volume^(1/3)."""
    from solver.solid import solid_torus
    from solver.solid_descriptors import solid_gram

    a, b, h = 0.6, 1.4, 0.8
    mesh = TetMesh(*solid_torus(a, b, h, cells=(4, 32, 4)))
    volume = np.pi * (b * b - a * a) * h
    exact = h * np.log(b / a) / (2 * np.pi) / volume ** (1 / 3)
    Q = solid_gram(mesh, volume ** (2 / 3))
    assert Q.shape == (1, 1) and Q[0, 0] == pytest.approx(exact, rel=0.03)
    cfg = DescriptorConfig(k=4, steps=3, canon_bands=4, refine_min_vertices=0, refine_max_edge=0.0)
    d = describe_solid(mesh, cfg)
    for kind in ("canon_shapedna", "canon_hks"):
        assert d.vector(kind).shape == (cfg.lengths()[kind],)
    v = d.vector("canon_shapedna")
    np.testing.assert_array_equal(v[: cfg.k], d.vector("shapedna"))
    slots = v[cfg.k : cfg.k + cfg.canon_slots] / cfg.canon_lattice_weight
    q = solid_gram(mesh, float(mesh.volume) ** (2 / 3))[0, 0]  # the discrete volume, as describe
    np.testing.assert_allclose(slots, [q**2] + [0.0] * (cfg.canon_slots - 1), rtol=1e-5)
    # the twist across the solid torus's loop lifts its zero mode
    assert v[cfg.k + cfg.canon_slots] > 0
