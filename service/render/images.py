"""PNG pictures of one surface: an eigenfunction with its zeros and cuts, and a thumbnail.

Both project orthographically with :func:`service.retrieval.plots.project` and paint faces back to front;
the eigenfunction picture is :func:`service.retrieval.plots.eigenfunction_figure` with each isolated zero
labelled by its index and the cuts drawn over it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from service.retrieval.plots import eigenfunction_figure, figure_png, project

#: Viewer elevation and azimuth (degrees) of every picture.
VIEW = (25.0, -60.0)


def display_vertices(vertices: Any) -> np.ndarray:
    """(n, 3) coordinates to draw: the first three (a planar mesh gets z = 0)."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.shape[1] >= 3:
        return np.ascontiguousarray(v[:, :3])
    return np.column_stack([v, np.zeros((v.shape[0], 3 - v.shape[1]))])


def eigenfunction_png(
    vertices: Any,
    faces: Any,
    values: Any,
    *,
    zero_points: Any,
    zero_indices: Sequence[int],
    cuts: Sequence[Sequence[int]],
    closed: Sequence[bool],
    title: str,
    size: int,
) -> bytes:
    """Phase as a cyclic colour, modulus as contour lines, isolated zeros marked with their index
    (+1 red, -1 blue), cuts dashed; ``size`` pixels wide."""
    v = display_vertices(vertices)
    dpi = 100.0
    width = size / dpi
    fig = eigenfunction_figure(
        v, faces, values, view=VIEW, title=title, figsize=(width, width * 0.84), dpi=dpi
    )
    ax = fig.axes[0]
    paths = []
    for path, is_closed in zip(cuts, closed, strict=True):
        idx = list(path) + ([path[0]] if is_closed else [])
        paths.append(project(v[np.asarray(idx, dtype=np.int64)], VIEW)[0])
    if paths:
        ax.add_collection(
            LineCollection(
                paths, colors="#222222", linewidths=1.4, linestyles="dashed", zorder=4, label="cuts"
            )
        )
    zp = np.asarray(zero_points, dtype=np.float64).reshape(-1, np.shape(vertices)[1])
    if zp.size:
        zxy = project(display_vertices(zp), VIEW)[0]
        signs = np.asarray(zero_indices, dtype=np.int64)
        colors = np.where(signs[:, None] > 0, [[0.85, 0.1, 0.1]], [[0.1, 0.25, 0.9]])
        ax.scatter(zxy[:, 0], zxy[:, 1], s=40, c=colors, edgecolors="white", zorder=6)
        for (x, y), s in zip(zxy, signs, strict=True):
            ax.annotate(
                f"{int(s):+d}",
                (x, y),
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=8,
                fontweight="bold",
                zorder=7,
                color="#b00000" if s > 0 else "#1030c0",
            )
    return figure_png(fig)


def thumbnail_png(vertices: Any, faces: Any, size: int) -> bytes:
    """The mesh in grey, shaded by the faces' inclination to the viewer, ``size`` pixels square."""
    v = display_vertices(vertices)
    f = np.asarray(faces, dtype=np.int64)
    xy, depth = project(v, VIEW)
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    _, eye = project(np.eye(3), VIEW)
    facing = np.abs(normal @ eye) / np.where(norm > 0, norm, 1.0)
    grey = 0.25 + 0.65 * facing
    rgba = np.column_stack([grey * 0.78, grey * 0.84, grey * 0.92, np.ones_like(grey)])
    order = np.argsort(depth[f].mean(axis=1), kind="stable")
    dpi = 100.0
    fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.add_collection(
        PolyCollection(
            cast(Any, xy[f][order]), facecolors=rgba[order], edgecolors=rgba[order], linewidths=0.2
        )
    )
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre, half = (lo + hi) / 2, 0.53 * float((hi - lo).max() or 1.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_axis_off()
    return figure_png(fig)
