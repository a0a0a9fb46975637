"""Plots: PNG output of the expected size, and figure contents checked against the inputs."""

from __future__ import annotations

import io

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.collections import PathCollection, PolyCollection

from service.retrieval.plots import (
    eigenfunction_figure,
    eigenfunction_png,
    figure_png,
    iso_segments,
    pr_curve_figure,
    pr_curve_png,
    project,
    spectrum_figure,
    spectrum_png,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def planar_grid(nx: int = 6, ny: int = 4, width: float = 3.0, height: float = 2.0):
    """Triangulated rectangle [0, width] x [0, height], z = 0, CCW faces."""
    x, y = np.meshgrid(np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    a = (i * (ny + 1) + j).ravel()
    b, c, d = a + ny + 1, a + ny + 2, a + 1
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return v, f


def decode(png: bytes) -> np.ndarray:
    assert png.startswith(PNG_MAGIC)
    return mpimg.imread(io.BytesIO(png), format="png")


def torus_spectrum(steps: int = 5, k: int = 6) -> dict:
    """Flat-torus bundle eigenvalues ((m + b/2pi)/r1)^2 + ((n + a/2pi)/r2)^2 on a families grid."""
    betas = np.linspace(0, np.pi, steps)[1:]
    phases = [[0.0, 0.0]] + [[b, 0.0] for b in betas] + [[0.0, b] for b in betas]
    ph = np.array(phases)
    m, n = np.meshgrid(np.arange(-3, 4), np.arange(-3, 4))
    lam = ((m.ravel() + ph[:, 1:2] / (2 * np.pi)) / 1.0) ** 2 + (
        (n.ravel() + ph[:, 0:1] / (2 * np.pi)) / 0.5
    ) ** 2
    eig = np.sort(lam, axis=1)[:, :k]
    fam = lambda j, start: {  # noqa: E731
        "generator": j,
        "rows": [0, *range(start, start + steps - 1)],
        "betas": [0.0, *betas.tolist()],
    }
    return {
        "phases": phases,
        "eigenvalues": eig.tolist(),
        "families": [fam(0, 1), fam(1, steps)],
        "topology": {"genus": 1, "n_boundaries": 0, "n_components": 1, "n_vertices": 100},
    }


# --------------------------------------------------------------------------- iso-lines


@pytest.mark.parametrize("level", [0.37, 1.0, 2.5])  # 1.0 lies exactly on a grid column
def test_iso_segments_of_a_linear_function_lie_on_the_level(level):
    v, f = planar_grid(6, 4, width=3.0, height=2.0)
    segs, face, lev = iso_segments(v, f, v[:, 0], [level])
    assert segs.shape[1:] == (2, 3) and segs.shape[0] == face.size == lev.size > 0
    np.testing.assert_allclose(segs[:, :, 0], level, rtol=0, atol=1e-12)
    # the pieces make up the vertical line x = level once: total length = height
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum()
    assert length == pytest.approx(2.0, rel=1e-12)
    # every piece lies inside its own triangle's x-range
    fx = v[f[face], 0]
    assert np.all(fx.min(axis=1) <= level + 1e-12) and np.all(fx.max(axis=1) >= level - 1e-12)


def test_iso_segments_several_levels_and_none_outside_the_range():
    v, f = planar_grid(5, 5, width=1.0, height=1.0)
    values = 2 * v[:, 0] + v[:, 1]  # linear on the unit square, range [0, 3]
    levels = np.array([-1.0, 0.5, 1.5, 2.5, 4.0])
    segs, _, lev = iso_segments(v, f, values, levels)
    assert set(lev.tolist()) == {1, 2, 3}
    on_line = 2 * segs[:, :, 0] + segs[:, :, 1]
    np.testing.assert_allclose(on_line, np.repeat(levels[lev][:, None], 2, axis=1), atol=1e-12)


def test_iso_segments_validates_shapes():
    v, f = planar_grid()
    with pytest.raises(ValueError, match="values must have shape"):
        iso_segments(v, f, np.zeros(3), [0.5])
    segs, face, lev = iso_segments(v, f, v[:, 0], [10.0])
    assert segs.shape == (0, 2, 3) and face.size == lev.size == 0


# ----------------------------------------------------------------------------- spectrum


def test_spectrum_figure_draws_one_line_per_eigenvalue_per_family():
    spec = torus_spectrum(steps=5, k=6)
    fig = spectrum_figure(spec)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 2
    eig = np.array(spec["eigenvalues"])
    for ax, fam in zip(axes, spec["families"], strict=True):
        lines = ax.get_lines()
        assert len(lines) == 6
        for i, line in enumerate(lines):
            np.testing.assert_allclose(line.get_xdata(), fam["betas"])
            np.testing.assert_allclose(line.get_ydata(), eig[fam["rows"], i])
        assert ax.get_xlim() == pytest.approx((0.0, np.pi))
        # the phase-0 column is shared: every family starts at row 0
        assert [ln.get_ydata()[0] for ln in lines] == pytest.approx(eig[0].tolist())
    assert "genus 1" in fig._suptitle.get_text()


def test_spectrum_figure_sorts_betas_and_handles_no_families():
    spec = torus_spectrum(steps=4, k=3)
    fam = spec["families"][0]
    rev = {"generator": 0, "rows": fam["rows"][::-1], "betas": fam["betas"][::-1]}
    fig = spectrum_figure({**spec, "families": [rev]})
    line = fig.axes[0].get_lines()[0]
    assert np.all(np.diff(line.get_xdata()) > 0)
    np.testing.assert_allclose(line.get_ydata(), np.array(spec["eigenvalues"])[fam["rows"], 0])
    # a sphere: phase 0 only, no families -> one panel, one marker line per eigenvalue
    single = {"phases": [[]], "eigenvalues": [[0.0, 2.0, 2.0, 2.0]], "families": []}
    fig = spectrum_figure(single, topology={"genus": 0, "n_boundaries": 0})
    assert len(fig.axes) == 1 and len(fig.axes[0].get_lines()) == 4
    assert "genus 0" in fig._suptitle.get_text()


def test_spectrum_figure_rejects_inconsistent_input():
    spec = torus_spectrum()
    bad_rows = {**spec, "families": [{"generator": 0, "rows": [0, 99], "betas": [0.0, 1.0]}]}
    with pytest.raises(ValueError, match="uses row 99"):
        spectrum_figure(bad_rows)
    bad_len = {**spec, "families": [{"generator": 3, "rows": [0, 1], "betas": [0.0]}]}
    with pytest.raises(ValueError, match="generator 3 has 2 rows and 1 betas"):
        spectrum_figure(bad_len)
    with pytest.raises(ValueError, match="non-empty"):
        spectrum_figure({"eigenvalues": []})
    with pytest.raises(ValueError, match="phase rows"):
        spectrum_figure({**spec, "phases": spec["phases"][:2]})


def test_spectrum_png_size():
    spec = torus_spectrum()
    fig = spectrum_figure(spec, dpi=50)
    w, h = fig.get_size_inches() * 50
    img = decode(spectrum_png(spec, dpi=50))
    assert img.shape == (round(h), round(w), 4)
    assert img[..., :3].std() > 0.05  # something was drawn


# ------------------------------------------------------------------------ eigenfunction


def test_project_is_orthonormal_and_matches_the_view_convention():
    xy, depth = project(np.eye(3), (30.0, 40.0))
    frame = np.column_stack([xy, depth])  # rows: images of e_x, e_y, e_z
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-12)
    assert np.linalg.det(frame) == pytest.approx(1.0)
    # elevation 90: looking down the z axis, z is depth
    _, d = project(np.array([[0.0, 0.0, 2.0], [1.0, 1.0, 0.0]]), (90.0, 0.0))
    assert d == pytest.approx([2.0, 0.0])


def test_eigenfunction_figure_draws_faces_and_iso_lines():
    v, f = planar_grid(8, 6)
    values = v[:, 0] * np.exp(1j * v[:, 1])  # |f| = x
    fig = eigenfunction_figure(v, f, values, n_levels=4, view=(90.0, -90.0))
    coll = next(c for c in fig.axes[0].collections if isinstance(c, PolyCollection))
    levels = np.linspace(0.0, 3.0, 6)[1:-1]
    segs, _, _ = iso_segments(v, f, np.abs(values), levels)
    assert len(coll.get_paths()) == f.shape[0] + segs.shape[0]
    # iso-line pieces are the unfilled items
    assert int((coll.get_facecolors()[:, 3] == 0).sum()) == segs.shape[0]
    # face colours follow the phase: faces at larger y (phase) get a different colour
    colors = coll.get_facecolors()
    assert len({tuple(np.round(c, 3)) for c in colors[: f.shape[0]]}) > 5


def test_constant_modulus_draws_no_iso_lines_and_uniform_phase_colour():
    v, f = planar_grid(4, 4)
    values = np.full(v.shape[0], np.exp(0.7j))
    fig = eigenfunction_figure(v, f, values, view=(90.0, 0.0))
    coll = next(c for c in fig.axes[0].collections if isinstance(c, PolyCollection))
    assert len(coll.get_paths()) == f.shape[0]
    colors = np.asarray(coll.get_facecolors())[:, :3]
    # a flat mesh seen from above: same phase and same shading on every face
    np.testing.assert_allclose(colors, np.broadcast_to(colors[0], colors.shape), atol=1e-12)


def test_zeros_are_marked_where_they_project():
    v, f = planar_grid(4, 4)
    zeros = np.array([[1.0, 1.0, 0.0], [2.0, 0.5, 0.0]])
    fig = eigenfunction_figure(v, f, v[:, 0] + 1j * v[:, 1], zeros=zeros, view=(20.0, 30.0))
    marks = next(c for c in fig.axes[0].collections if isinstance(c, PathCollection))
    np.testing.assert_allclose(marks.get_offsets(), project(zeros, (20.0, 30.0))[0])


def test_eigenfunction_png_size_and_validation():
    v, f = planar_grid(4, 4)
    img = decode(eigenfunction_png(v, f, v[:, 0] + 0j, figsize=(4.0, 3.0), dpi=50))
    assert img.shape == (150, 200, 4)
    with pytest.raises(ValueError, match="values must have shape"):
        eigenfunction_figure(v, f, np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        eigenfunction_figure(v, f, np.full(v.shape[0], np.nan))
    with pytest.raises(ValueError, match="faces reference vertex"):
        eigenfunction_figure(v, f + 100, v[:, 0])


# ----------------------------------------------------------------------------- PR curves


def test_pr_curves_one_line_per_kind():
    curves = {
        "shapedna": ([0.0, 0.5, 1.0], [1.0, 0.7, 0.3]),
        "ext_shapedna": ([0.0, 0.5, 1.0], [1.0, 0.8, 0.5]),
    }
    fig = pr_curve_figure(curves)
    lines = fig.axes[0].get_lines()
    assert [ln.get_label() for ln in lines] == list(curves)
    for ln, (r, p) in zip(lines, curves.values(), strict=True):
        np.testing.assert_allclose(ln.get_xdata(), r)
        np.testing.assert_allclose(ln.get_ydata(), p)
    img = decode(pr_curve_png(curves, figsize=(4.0, 3.0), dpi=40))
    assert img.shape == (120, 160, 4)
    with pytest.raises(ValueError, match="empty"):
        pr_curve_figure({})
    with pytest.raises(ValueError, match="'bad'"):
        pr_curve_figure({"bad": ([0.0, 1.0], [1.0])})


def test_figure_png_uses_the_requested_dpi():
    fig = pr_curve_figure({"a": ([0.0, 1.0], [1.0, 0.5])}, figsize=(2.0, 2.0), dpi=30)
    assert decode(figure_png(fig, dpi=60)).shape[:2] == (120, 120)
