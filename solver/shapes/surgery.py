"""A thin strap glued onto a closed surface: the same shape with one small extra handle.

The retrieval benchmark's set (e) and the continuity tests of the canon kinds: a genus-0 shape
and the same shape with a thin tube between two nearby vertices (a mesh defect that closes a
gap, a strap of a bag) must stay near each other. The surgery is combinatorial: the one-rings of two vertices are cut out and their
boundary loops joined by a tube of rings around an arched path. The tube's radius is a fraction
of the mean edge length around the first vertex, so its conductance (circumference / length) is
small; its embedding may cross the surface, which no intrinsic quantity sees.
"""

from __future__ import annotations

import numpy as np

from ..thicken import vertex_normals
from ..tolerances import tol


def _link(faces: np.ndarray, a: int) -> np.ndarray:
    """The one-ring of vertex ``a`` as a cycle, counter-clockwise as its faces are oriented."""
    star = faces[np.any(faces == a, axis=1)]
    # rotate each face so that a comes first: (a, x, y) has the link edge x -> y
    shift = np.argmax(star == a, axis=1)
    rolled = np.array([np.roll(f, -s) for f, s in zip(star, shift, strict=True)])
    nxt = dict(zip(rolled[:, 1].tolist(), rolled[:, 2].tolist(), strict=True))
    start = int(rolled[0, 1])
    cycle = [start]
    while len(cycle) <= len(nxt):
        v = nxt[cycle[-1]]
        if v == start:
            break
        cycle.append(v)
    if len(cycle) != len(nxt):
        raise ValueError(f"vertex {a} is not an interior manifold vertex")
    return np.array(cycle)


def _frame(t: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = ref - (ref @ t) * t
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(t, e1)


def _angles(points: np.ndarray, centre: np.ndarray, t: np.ndarray, e1: np.ndarray) -> np.ndarray:
    d = points - centre
    e2 = np.cross(t, e1)
    return np.arctan2(d @ e2, d @ e1)


def _glued_pair(v: np.ndarray, f: np.ndarray, a: int, span: float) -> int:
    """The second glued vertex: the one whose distance from ``a`` is nearest ``span`` times the
    bounding-box diagonal, outside the two-ring of ``a`` (so that the two disks are apart)."""
    diag = np.linalg.norm(v.max(axis=0) - v.min(axis=0))
    dist = np.linalg.norm(v - v[a], axis=1)
    la = _link(f, a)
    near = set(la.tolist()) | {a}
    for u in la:  # keep the second disk away from the first one's two-ring
        near |= set(f[np.any(f == u, axis=1)].ravel().tolist())
    cand = np.argsort(np.abs(dist - span * diag))
    return int(next(c for c in cand if c not in near))


def _arch(
    v: np.ndarray, vn: np.ndarray, a: int, b: int, rho: float, m: int
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (r, 3) and unit tangents (r, 3) of the tube's rings: an arch from ``a`` to ``b``
    bulging along the mean outward normal, leaving along the normal at a and arriving against the
    normal at b, with rings about 1.5 times the spacing of ``m`` points around a circle of radius
    ``rho``."""
    up = vn[a] + vn[b]
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > tol.unit_direction else vn[a]
    chord = np.linalg.norm(v[b] - v[a])
    spacing = 2.0 * np.pi * rho / m * 1.5
    n_rings = max(int(np.ceil(1.6 * chord / spacing)), 4)
    t = np.linspace(0.0, 1.0, n_rings + 2)[1:-1]
    centres = (
        (1 - t)[:, None] * v[a]
        + t[:, None] * v[b]
        + (0.5 * chord * np.sin(np.pi * t))[:, None] * up
        + (rho * 2 * (1 - t) ** 8)[:, None] * vn[a]
        + (rho * 2 * t**8)[:, None] * vn[b]
    )
    tang = np.gradient(np.vstack([v[a], centres, v[b]]), axis=0)[1:-1]
    tang[0] = vn[a] * 0.5 + tang[0] / np.linalg.norm(tang[0]) * 0.5
    tang[-1] = -vn[b] * 0.5 + tang[-1] / np.linalg.norm(tang[-1]) * 0.5
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    return centres, tang


def _rings(
    v: np.ndarray,
    vn: np.ndarray,
    a: int,
    la: np.ndarray,
    centres: np.ndarray,
    tang: np.ndarray,
    rho: float,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The tube's rings (each (m, 3)), the angles ``psi`` (m,) of loop a's vertices and the last
    frame vector: ring j's vertex i sits at the angle of loop a's vertex i, in a frame carried
    along the path."""
    e1, _ = _frame(vn[a], v[la[0]] - v[a])
    psi = np.unwrap(_angles(v[la], v[a], vn[a], e1))
    if psi[-1] < psi[0]:  # the link must turn counter-clockwise about the outward normal
        raise ValueError("faces are not oriented outward around the first vertex")
    rings = []
    for c, tt in zip(centres, tang, strict=True):  # loops over the rings of the tube
        e1, e2 = _frame(tt, e1)
        rings.append(c + rho * (np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2))
    return rings, psi, e1


def _tube_faces(la: np.ndarray, ring_idx: np.ndarray) -> list[np.ndarray]:
    """Two triangles per quad between consecutive rings, loop a (``la``) first."""
    m = len(la)
    new_faces = []
    lower = la
    for upper in ring_idx:  # quads between consecutive rings (loop a first)
        i = np.arange(m)
        j = (i + 1) % m
        new_faces.append(np.stack([lower[i], lower[j], upper[j]], axis=1))
        new_faces.append(np.stack([lower[i], upper[j], upper[i]], axis=1))
        lower = upper
    return new_faces


def _zipper(
    v: np.ndarray,
    b: int,
    lb: np.ndarray,
    last: np.ndarray,
    last_ring: np.ndarray,
    centre: np.ndarray,
    tt: np.ndarray,
    e1: np.ndarray,
    psi: np.ndarray,
) -> np.ndarray:
    """Triangles (m + q, 3) zipping the last ring (vertex ids ``last``, points ``last_ring``
    about ``centre``) to loop b (``lb``) by angle about the arriving direction ``tt``."""
    m = len(last)
    e1, _ = _frame(tt, e1)
    ring_ang = psi - psi[0]
    lbr = lb[::-1]  # counter-clockwise about the arriving direction
    ang_b = np.mod(
        _angles(v[lbr], v[b], tt, e1) - _angles(last_ring[:1], centre, tt, e1)[0], 2 * np.pi
    )
    j0 = int(np.argmin(np.minimum(ang_b, 2 * np.pi - ang_b)))
    lbr = np.roll(lbr, -j0)
    ang_b = np.unwrap(np.roll(ang_b, -j0))
    ang_b = ang_b - ang_b[0]
    ang_r = np.append(ring_ang, 2 * np.pi)
    ang_b = np.append(ang_b, 2 * np.pi)
    q = len(lbr)
    ia, jb = 0, 0
    zipper = []
    while ia < m or jb < q:  # p + q steps around the seam
        if jb >= q or (ia < m and ang_r[ia + 1] <= ang_b[jb + 1]):
            zipper.append((last[ia % m], last[(ia + 1) % m], lbr[jb % q]))
            ia += 1
        else:
            zipper.append((last[ia % m], lbr[(jb + 1) % q], lbr[jb % q]))
            jb += 1
    return np.array(zipper)


def _compacted(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh without the vertices no face uses, faces renumbered."""
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    return v[used], remap[f]


def add_strap(
    vertices: np.ndarray,
    faces: np.ndarray,
    seed: int = 0,
    *,
    span: float = 0.1,
    thinness: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """The surface with a thin tube joining two of its vertices (genus + 1).

    Parameters
    ----------
    vertices, faces : the closed, consistently oriented surface
    seed : picks the first vertex
    span : distance between the two glued vertices as a fraction of the bounding-box diagonal
    thinness : tube radius as a fraction of the mean radius of the first vertex's one-ring

    Returns
    -------
    (vertices, faces) of the new surface; the two glued vertices are gone.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    vn = vertex_normals(v, f)
    a = int(np.random.default_rng(seed).integers(len(v)))
    b = _glued_pair(v, f, a, span)
    la, lb = _link(f, a), _link(f, b)
    rho = thinness * np.linalg.norm(v[la] - v[a], axis=1).mean()
    centres, tang = _arch(v, vn, a, b, rho, len(la))
    rings, psi, e1 = _rings(v, vn, a, la, centres, tang, rho)
    ring_idx = len(v) + np.arange(len(rings) * len(la)).reshape(len(rings), len(la))
    new_faces = _tube_faces(la, ring_idx)
    new_faces.append(_zipper(v, b, lb, ring_idx[-1], rings[-1], centres[-1], tang[-1], e1, psi))
    keep = ~np.any((f == a) | (f == b), axis=1)
    return _compacted(np.vstack([v, np.vstack(rings)]), np.vstack([f[keep]] + new_faces))
