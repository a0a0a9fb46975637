"""PNG plots: bundle spectra over the phase, complex eigenfunctions, precision-recall curves.

Figures are built with :class:`matplotlib.figure.Figure` on the Agg canvas (no pyplot, so no
global state and safe in worker threads) and returned as PNG bytes; nothing touches the disk.
Each ``*_png`` function has a ``*_figure`` twin that returns the Figure for inspection.

Eigenfunctions follow the paper (section 4): the complex phase ``arg f`` is a cyclic colour and the
modulus ``|f|`` is drawn as iso-lines. The surface is projected orthographically and painted back
to front, each face followed by its iso-line pieces, so that hidden lines stay hidden.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypedDict, Unpack, cast

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

__all__ = [
    "EigenfunctionOptions",
    "eigenfunction_figure",
    "eigenfunction_png",
    "figure_png",
    "iso_segments",
    "pr_curve_figure",
    "pr_curve_png",
    "project",
    "spectrum_figure",
    "spectrum_png",
]

_PI_TICKS = ([0, np.pi / 4, np.pi / 2, 3 * np.pi / 4, np.pi], ["0", "π/4", "π/2", "3π/4", "π"])


def figure_png(fig: Figure, dpi: float | None = None) -> bytes:
    """Render a Figure to PNG bytes of exactly ``figsize * dpi`` pixels."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi if dpi is not None else fig.dpi)
    return buf.getvalue()


# ------------------------------------------------------------------------------------ spectra
def _topology_text(topology: Mapping[str, Any] | None) -> str:
    if not topology:
        return ""
    parts = []
    if "genus" in topology:
        parts.append(f"genus {topology['genus']}")
    if "n_boundaries" in topology:
        parts.append(f"{topology['n_boundaries']} boundary loops")
    if topology.get("n_components", 1) != 1:
        parts.append(f"{topology['n_components']} components")
    if "n_vertices" in topology:
        parts.append(f"{topology['n_vertices']} vertices")
    return ", ".join(parts)


def spectrum_figure(
    spectrum_json: Mapping[str, Any],
    *,
    topology: Mapping[str, Any] | None = None,
    title: str | None = None,
    dpi: float = 100,
) -> Figure:
    """Eigenvalues against the phase, one panel per family (paper Fig. 7).

    Parameters
    ----------
    spectrum_json : mapping
        ``{"phases": (S, G), "eigenvalues": (S, k), "families": [{"generator": j, "rows": [...],
        "betas": [...]}, ...]}`` as produced by ``Descriptor.spectrum_json()``; ``rows`` index
        the grid and include row 0 (all phases 0), shared by every family. An optional
        ``"topology"`` entry is used for the title.
    topology : mapping, optional
        Overrides ``spectrum_json["topology"]`` in the title.
    title : str, optional
        First title line.
    dpi : float
        Resolution; each panel is 4 x 3.2 inches.

    Returns
    -------
    Figure
        Panel j draws one line per eigenvalue index over the phase beta in [0, pi] of family j
        (x sorted). Without families (genus 0 and one boundary, or a lattice plan), one panel
        draws each eigenvalue index over the grid rows.
    """
    eig = np.asarray(spectrum_json.get("eigenvalues", []), dtype=np.float64)
    if eig.ndim != 2 or eig.shape[0] == 0:
        raise ValueError(
            f"spectrum_json['eigenvalues'] must be a non-empty (S, k) table, got shape {eig.shape}"
        )
    phases = np.asarray(spectrum_json.get("phases", np.zeros((eig.shape[0], 0))), dtype=float)
    if phases.shape[0] != eig.shape[0]:
        raise ValueError(
            f"spectrum_json has {phases.shape[0]} phase rows but {eig.shape[0]} eigenvalue rows"
        )
    families = list(spectrum_json.get("families", []))
    for fam in families:
        fam_rows, fam_betas = list(fam.get("rows", [])), list(fam.get("betas", []))
        if len(fam_rows) != len(fam_betas) or not fam_rows:
            raise ValueError(
                f"family of generator {fam.get('generator')} has {len(fam_rows)} rows and "
                f"{len(fam_betas)} betas; they must match and be non-empty"
            )
        if min(fam_rows) < 0 or max(fam_rows) >= eig.shape[0]:
            raise ValueError(
                f"family of generator {fam.get('generator')} uses row {max(fam_rows)}, but the "
                f"grid has {eig.shape[0]} rows"
            )
    n_panels = max(len(families), 1)
    ncols = min(n_panels, 3)
    nrows = math.ceil(n_panels / ncols)
    fig = Figure(figsize=(4.0 * ncols, 3.2 * nrows + 0.5), dpi=dpi)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    k = eig.shape[1]
    colors = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.9, max(k, 1)))
    if families:
        for ax, fam in zip(axes, families, strict=False):
            rows = np.asarray(fam["rows"], dtype=np.int64)
            betas = np.asarray(fam["betas"], dtype=np.float64)
            order = np.argsort(betas, kind="stable")
            for i in range(k):
                ax.plot(betas[order], eig[rows[order], i], color=colors[i], lw=1.2, marker=".")
            ax.set_xlim(0.0, np.pi)
            ax.set_xticks(*_PI_TICKS)
            ax.set_xlabel("phase β")
            ax.set_title(f"generator {fam['generator']}", fontsize=10)
    else:
        ax = axes[0]
        x = np.arange(eig.shape[0])
        for i in range(k):
            ax.plot(x, eig[:, i], color=colors[i], lw=1.2, marker=".")
        ax.set_xlabel("phase grid row")
        ax.set_title("no phase families (phase 0 only)" if eig.shape[0] == 1 else "phase grid")
    for ax in axes[:n_panels:ncols]:
        ax.set_ylabel("eigenvalue λ")
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    for ax in axes[:n_panels]:
        ax.grid(True, alpha=0.3)
    topo = _topology_text(topology if topology is not None else spectrum_json.get("topology"))
    heading = " — ".join(t for t in (title, topo) if t)
    if heading:
        fig.suptitle(heading, fontsize=11)
    fig.tight_layout()
    return fig


def spectrum_png(
    spectrum_json: Mapping[str, Any],
    *,
    topology: Mapping[str, Any] | None = None,
    title: str | None = None,
    dpi: float = 100,
) -> bytes:
    """PNG of :func:`spectrum_figure` (same parameters)."""
    return figure_png(spectrum_figure(spectrum_json, topology=topology, title=title, dpi=dpi))


# ------------------------------------------------------------------------------ iso-lines
def iso_segments(
    vertices: Any, faces: Any, values: Any, levels: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Iso-line pieces of a piecewise-linear function on a triangle mesh.

    Parameters
    ----------
    vertices : array_like, shape (n, d)
    faces : array_like, shape (m, 3)
    values : array_like, shape (n,)
        Real function values at the vertices (linear on each triangle).
    levels : array_like, shape (L,)

    Returns
    -------
    segments : ndarray, shape (S, 2, d)
        End points of every piece: where a triangle edge crosses the level, by linear
        interpolation. A vertex counts as above a level when its value is >= the level, so each
        triangle is cut 0 or 2 times per level.
    face_index : ndarray, shape (S,)
        Triangle of each piece.
    level_index : ndarray, shape (S,)
        Index into ``levels`` of each piece.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    s = np.asarray(values, dtype=np.float64)
    c = np.atleast_1d(np.asarray(levels, dtype=np.float64))
    if s.shape != (v.shape[0],):
        raise ValueError(f"values must have shape ({v.shape[0]},), got {s.shape}")
    sf = s[f]  # (m, 3)
    above = sf[None, :, :] >= c[:, None, None]  # (L, m, 3)
    cut = above != np.roll(above, -1, axis=2)  # edge j runs from corner j to corner j+1
    lev, face = np.nonzero(cut.sum(axis=2) == 2)
    if lev.size == 0:
        d = v.shape[1]
        return np.zeros((0, 2, d)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    # the two cut edges of each cut triangle, in corner order: (K, 2) edge numbers 0..2
    edge = np.nonzero(cut[lev, face])[1].reshape(-1, 2)
    corners = f[face]  # (K, 3)
    a = np.take_along_axis(corners, edge, axis=1)  # edge start vertex
    b = np.take_along_axis(corners, (edge + 1) % 3, axis=1)  # edge end vertex
    sa, sb = s[a], s[b]  # differ: one is above the level, the other not
    t = (c[lev][:, None] - sa) / (sb - sa)
    segments = v[a] + t[:, :, None] * (v[b] - v[a])  # (K, 2, d)
    return segments, face, lev


# ------------------------------------------------------------------------- eigenfunctions
def project(
    points: Any, view: tuple[float, float] = (25.0, -60.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic projection for a viewer at ``view = (elevation, azimuth)`` in degrees.

    Returns ``(xy (n, 2), depth (n,))``; larger depth is closer to the viewer. The convention
    matches matplotlib's ``view_init(elev, azim)``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[1] == 2:
        p = np.column_stack([p, np.zeros(p.shape[0])])
    elev, azim = np.radians(view[0]), np.radians(view[1])
    eye = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    right = np.array([-np.sin(azim), np.cos(azim), 0.0])
    up = np.cross(eye, right)
    return np.column_stack([p @ right, p @ up]), p @ eye


#: Below this fraction of its largest modulus a function counts as zero (no phase, drawn grey),
#: as on the web page's 3D view.
OFF_MODULUS = 1e-6


class EigenfunctionOptions(TypedDict, total=False):
    """The keyword options of :func:`eigenfunction_figure` (and so of :func:`eigenfunction_png`)."""

    view: tuple[float, float]
    n_levels: int
    zeros: Any
    title: str | None
    figsize: tuple[float, float]
    dpi: float


def _checked_surface(
    vertices: Any, faces: Any, values: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(v (n, 3) float64, f (m, 3) int64, z (n,) complex128)`` of a complex function on a
    surface, a planar ``(n, 2)`` one lifted to z = 0; ``ValueError`` naming the bad argument."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"vertices must have shape (n, 3) or (n, 2), got {v.shape}")
    if v.shape[1] == 2:
        v = np.column_stack([v, np.zeros(v.shape[0])])
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or f.size == 0:
        raise ValueError(f"faces must be a non-empty (m, 3) array, got shape {f.shape}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"faces reference vertex {int(f.max())}, but there are {v.shape[0]}")
    z = np.asarray(values, dtype=np.complex128)
    if z.shape != (v.shape[0],):
        raise ValueError(f"values must have shape ({v.shape[0]},), got {z.shape}")
    if not np.isfinite(z).all():
        raise ValueError("values contain NaN or infinity")
    return v, f, z


def _face_shading(v: np.ndarray, f: np.ndarray, view: tuple[float, float]) -> np.ndarray:
    """(m,) brightness of each face, 0.55 (seen edge-on) to 1 (facing the viewer)."""
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    _, eye_depth = project(np.eye(3), view)  # eye direction = depths of the unit vectors
    facing = np.abs(normal @ eye_depth) / np.where(norm > 0, norm, 1.0)
    return 0.55 + 0.45 * facing


def _live(z: np.ndarray) -> np.ndarray:
    """(n,) bool: where ``|f|`` is above :data:`OFF_MODULUS` of its largest value (elsewhere it
    vanishes to rounding, as on other components of the mesh, and has no phase)."""
    modulus = np.abs(z)
    return modulus > OFF_MODULUS * float(modulus.max())


def _phase_colours(
    f: np.ndarray, z: np.ndarray, live: np.ndarray, cmap: Any, phase_norm: Normalize
) -> np.ndarray:
    """(m, 4) RGBA of each face: the cyclic colour of the phase of ``f``'s mean over its corners;
    grey for a face with no ``live`` corner."""
    rgba = cmap(phase_norm(np.angle(z[f].mean(axis=1))))
    rgba[~live[f].any(axis=1), :3] = 0.82
    return rgba


def _modulus_levels(z: np.ndarray, live: np.ndarray, n_levels: int) -> np.ndarray:
    """``n_levels`` iso-values of ``|f|`` evenly spaced strictly inside its range over the
    ``live`` vertices; none for a constant modulus."""
    modulus = np.abs(z)
    lo, hi = float(modulus[live].min()) if live.any() else 0.0, float(modulus.max())
    return np.linspace(lo, hi, n_levels + 2)[1:-1] if hi > lo and n_levels > 0 else np.zeros(0)


def _painted_back_to_front(
    v: np.ndarray,
    f: np.ndarray,
    rgba: np.ndarray,
    z: np.ndarray,
    levels: np.ndarray,
    view: tuple[float, float],
) -> PolyCollection:
    """The faces, back to front, each followed by its own iso-line pieces of ``|f|`` (painter's
    algorithm: hidden lines stay hidden), as one collection of projected triangles; a line piece
    (p, q) is the degenerate triangle (p, q, q)."""
    xy, depth = project(v, view)
    segs, seg_face, _ = iso_segments(v, f, np.abs(z), levels)
    seg_xy = project(segs.reshape(-1, 3), view)[0].reshape(-1, 2, 2)
    face_depth = depth[f].mean(axis=1)
    items = np.concatenate([face_depth, face_depth[seg_face]])
    kind = np.concatenate([np.zeros(f.shape[0]), np.ones(seg_face.size)])
    order = np.lexsort((kind, items))
    polys = np.concatenate([xy[f], seg_xy[:, [0, 1, 1]]])  # one (N, 3, 2) array
    face_colors = np.concatenate([rgba, np.zeros((seg_face.size, 4))])
    edge_colors = np.concatenate([rgba, np.tile([0.05, 0.05, 0.05, 1.0], (seg_face.size, 1))])
    widths = np.concatenate([np.full(f.shape[0], 0.3), np.full(seg_face.size, 0.8)])
    return PolyCollection(
        cast(Any, polys[order]),  # an (N, 3, 2) array of polygons
        facecolors=face_colors[order],
        edgecolors=edge_colors[order],
        linewidths=widths[order],
        closed=True,
    )


def _mark_zeros(ax: Any, zeros: Any, view: tuple[float, float]) -> None:
    """White dots at the isolated zeros ``zeros`` (z, 3) (nothing for None or none)."""
    if zeros is None:
        return
    zp = np.asarray(zeros, dtype=np.float64).reshape(-1, 3)
    if zp.size:
        zxy = project(zp, view)[0]
        ax.scatter(
            zxy[:, 0], zxy[:, 1], s=36, facecolors="white", edgecolors="black", zorder=5,
            label="zeros",
        )  # fmt: skip


def _frame(ax: Any, xy: np.ndarray) -> None:
    """Equal-aspect limits around the projected points ``xy`` (n, 2), 3 % padding, no axes."""
    pad = 0.03 * float(np.ptp(xy, axis=0).max() or 1.0)
    ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
    ax.set_ylim(xy[:, 1].min() - pad, xy[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()


def eigenfunction_figure(
    vertices: Any,
    faces: Any,
    values: Any,
    *,
    view: tuple[float, float] = (25.0, -60.0),
    n_levels: int = 8,
    zeros: Any = None,
    title: str | None = None,
    figsize: tuple[float, float] = (6.0, 5.0),
    dpi: float = 100,
) -> Figure:
    """A complex function on a surface: phase as a cyclic colour, modulus as iso-lines.

    Parameters
    ----------
    vertices : array_like, shape (n, 3) or (n, 2)
    faces : array_like, shape (m, 3)
    values : array_like, shape (n,), complex
        Function values at the vertices (e.g. an eigenvector).
    view : (float, float)
        Elevation and azimuth of the viewer, degrees.
    n_levels : int
        Number of iso-lines of ``|f|``, evenly spaced strictly between its minimum and maximum.
    zeros : array_like, shape (z, 3), optional
        Points to mark as isolated zeros.
    title : str, optional
    figsize, dpi
        Figure size in inches and resolution.

    Returns
    -------
    Figure
        Faces are coloured by the phase of the mean of ``f`` over their corners (the cyclic
        map of :mod:`service.render.colours`, ``twilight_shifted`` over [-pi, pi], which the
        web page's 3D view shares) and shaded by their inclination to the viewer.
    """
    from service.render.colours import phase_colormap

    v, f, z = _checked_surface(vertices, faces, values)
    cmap = cast(Any, phase_colormap())  # the page's 3D view uses the same table
    phase_norm = Normalize(-np.pi, np.pi)
    live = _live(z)
    rgba = _phase_colours(f, z, live, cmap, phase_norm)
    rgba[:, :3] *= _face_shading(v, f, view)[:, None]
    levels = _modulus_levels(z, live, n_levels)

    fig = Figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot()
    ax.add_collection(_painted_back_to_front(v, f, rgba, z, levels, view))
    _mark_zeros(ax, zeros, view)
    _frame(ax, project(v, view)[0])
    bar = fig.colorbar(ScalarMappable(phase_norm, cmap), ax=ax, shrink=0.7, label="phase arg f")
    bar.set_ticks([-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi], labels=["-π", "-π/2", "0", "π/2", "π"])
    ax.set_title(title or f"|f| iso-lines ({levels.size} levels), phase as colour", fontsize=10)
    return fig


def eigenfunction_png(
    vertices: Any, faces: Any, values: Any, **options: Unpack[EigenfunctionOptions]
) -> bytes:
    """PNG of :func:`eigenfunction_figure` (same parameters)."""
    return figure_png(eigenfunction_figure(vertices, faces, values, **options))


# ----------------------------------------------------------------------- benchmark curves
def pr_curve_figure(
    curves: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    *,
    title: str | None = None,
    figsize: tuple[float, float] = (5.0, 4.0),
    dpi: float = 100,
) -> Figure:
    """Precision-recall curves, one line per descriptor kind.

    Parameters
    ----------
    curves : mapping kind -> (recall, precision)
        Equal-length sequences with values in [0, 1].
    """
    if not curves:
        raise ValueError("curves is empty; give at least one kind -> (recall, precision)")
    fig = Figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot()
    for kind, (recall, precision) in curves.items():
        r = np.asarray(recall, dtype=np.float64)
        p = np.asarray(precision, dtype=np.float64)
        if r.shape != p.shape or r.ndim != 1:
            raise ValueError(
                f"curve {kind!r}: recall {r.shape} and precision {p.shape} must be equal-length 1-D"
            )
        ax.plot(r, p, lw=1.5, marker=".", label=str(kind))
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(title or "precision-recall", fontsize=10)
    fig.tight_layout()
    return fig


def pr_curve_png(
    curves: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    *,
    title: str | None = None,
    figsize: tuple[float, float] = (5.0, 4.0),
    dpi: float = 100,
) -> bytes:
    """PNG of :func:`pr_curve_figure` (same parameters)."""
    return figure_png(pr_curve_figure(curves, title=title, figsize=figsize, dpi=dpi))
