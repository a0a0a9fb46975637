"""The cached descriptor matrix of one (collection, kind, config hash) and its maintenance:
vectors decoded from stored blobs, rows appended or replaced as descriptors are written, the
centre, row statistics, principal axes and projections the exact search
(:mod:`service.retrieval.neighbors`) bounds its distances with."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np

from solver.tolerances import BASIS_DEFECT_FLOOR

#: Unit roundoff of float32 and of float64 (half the machine epsilon): the rounding bounds of
#: the exact search's candidate tests are multiples of these.
U32 = float(np.finfo(np.float32).eps) / 2
U64 = float(np.finfo(np.float64).eps) / 2

#: Rows per chunk when row statistics are computed in float64 (bounds the temporary memory).
_CHUNK = 65536

#: Principal axes the matrix is projected on for the lower-bound pruning of exact queries.
PRUNE_AXES = 16
#: Matrices with fewer rows skip the pruning (one product over the whole matrix is as quick).
PRUNE_MIN_ROWS = 4096


@dataclass
class Matrix:
    """Cached descriptor vectors of one (collection, kind, config hash).

    ``centre`` is the mean the query is centred on (fixed between re-centrings), ``xc`` the
    float64 product of every row with it, ``row_seq`` the ``seq`` each row was written with.
    """

    seq: int = -1
    generation: int = -1
    dim: int | None = None
    ids: list[str] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    labels: list[str | None] = field(default_factory=list)
    data: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    sq_norms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    row_of: dict[str, int] = field(default_factory=dict)
    row_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    centre: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xc: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Rows the matrix had when ``centre`` was last computed.
    centred_at: int = 0
    #: Principal axes of the centred rows (dim, r) and the rows projected on them (n, r),
    #: with float32 ``|proj|^2`` and a bound on each projection's rounding (see :func:`_pruned`).
    basis: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    proj: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    proj_sq: np.ndarray = field(default_factory=lambda: np.zeros(0))
    proj_err: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Upper bounds of ``sqrt(proj_sq)`` and ``proj_err`` over the rows.
    proj_norm_max: float = 0.0
    proj_err_max: float = 0.0
    #: ``|V^T z| <= basis_gain |z|`` for every z (V is orthonormal up to rounding).
    basis_gain: float = 1.0
    #: Digest of the calibration the rows are scaled by ("" for none: the stored vectors as
    #: they are; :func:`metric_digest`).
    metric: str = ""

    def __len__(self) -> int:
        return len(self.ids)


#: One stored descriptor as read for the cache: mesh id, name, label, vector bytes, dim, seq.
Row = tuple[str, str, "str | None", bytes, int, int]


def _row_stats(data: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 ``|x|^2`` and ``x . centre`` of every row of ``data``, in bounded chunks."""
    sq = np.empty(len(data))
    xc = np.empty(len(data))
    for a in range(0, len(data), _CHUNK):
        block = data[a : a + _CHUNK].astype(np.float64)
        sq[a : a + _CHUNK] = np.einsum("ij,ij->i", block, block)
        xc[a : a + _CHUNK] = block @ centre
    return sq, xc


def _principal_axes(data: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, float]:
    """The ``PRUNE_AXES`` leading principal axes (dim, r) of ``data`` about ``centre`` and the
    gain bound ``sqrt(1 + |V^T V - I|_F)`` (with a margin for its own rounding)."""
    dim = data.shape[1]
    r = min(PRUNE_AXES, dim)
    cov = np.zeros((dim, dim))
    for a in range(0, len(data), _CHUNK):
        block = data[a : a + _CHUNK].astype(np.float64) - centre
        cov += block.T @ block
    _, vecs = np.linalg.eigh(cov)
    basis = np.ascontiguousarray(vecs[:, ::-1][:, :r])
    defect = float(np.linalg.norm(basis.T @ basis - np.eye(r))) + BASIS_DEFECT_FLOOR
    return basis, float(np.sqrt(1.0 + defect))


def _projections(
    data: np.ndarray, centre: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float32 projections of ``data - centre`` on ``basis``, their float64 ``|.|^2`` and a bound
    on their distance to the exact projections (float32 rounding, measured, plus the float64
    rounding of the product)."""
    dim, r = basis.shape
    proj = np.empty((len(data), r), np.float32)
    err = np.empty(len(data))
    for a in range(0, len(data), _CHUNK):
        block = data[a : a + _CHUNK].astype(np.float64)
        z = (block - centre) @ basis
        proj[a : a + _CHUNK] = z
        gap = proj[a : a + _CHUNK].astype(np.float64) - z
        size = np.sqrt(np.einsum("ij,ij->i", block, block)) + float(np.linalg.norm(centre))
        err[a : a + _CHUNK] = (
            1.01 * np.sqrt(np.einsum("ij,ij->i", gap, gap)) + 4.0 * dim * r * U64 * size
        )
    p64 = proj.astype(np.float64)
    return proj, np.einsum("ij,ij->i", p64, p64).astype(np.float32), err


def metric_digest(scales: np.ndarray | None) -> str:
    """Short digest of a calibration's diagonal ("" for None: no scaling)."""
    if scales is None:
        return ""
    return hashlib.sha256(np.asarray(scales, "<f8").tobytes()).hexdigest()[:16]


def scaled_rows(vecs: np.ndarray, scales: np.ndarray | None) -> np.ndarray:
    """Stored float32 vectors (n, dim) in the calibrated metric: times ``scales`` (float64
    product, rounded once to float32); unchanged for None."""
    if scales is None:
        return vecs
    return (vecs.astype(np.float64) * scales).astype(np.float32)


def _vectors(rows: list[Row]) -> tuple[np.ndarray, int]:
    """The (n, dim) float32 matrix of ``rows``' blobs, decoded at once from one joined buffer."""
    dims = set(map(int, {r[4] for r in rows}))
    if len(dims) != 1:
        raise RuntimeError(
            f"descriptors of one kind and config have different lengths {sorted(dims)}; "
            "the database is inconsistent"
        )
    dim = dims.pop()
    buf = b"".join([r[3] for r in rows])
    if len(buf) != 4 * dim * len(rows):
        raise RuntimeError(f"a stored descriptor's length differs from its row's dim={dim}")
    return np.frombuffer(buf, dtype="<f4").reshape(len(rows), dim).astype(np.float32), dim  # a copy


def merged(m: Matrix, rows: list[Row], scales: np.ndarray | None = None) -> Matrix:
    """A new matrix: ``m`` with ``rows`` appended (new meshes) or replacing (recomputed ones),
    their vectors scaled by the calibration diagonal ``scales`` (None: as stored)."""
    out = replace(m, ids=list(m.ids), names=list(m.names), labels=list(m.labels))
    out.row_of = dict(m.row_of)
    if not rows:
        return out
    vecs, dim = _vectors(rows)
    vecs = scaled_rows(vecs, scales)
    _check_compatible(m, out, dim, scales)
    target = _place_rows(out, rows, full_read=len(m) == 0)
    seqs = np.array([r[5] for r in rows], dtype=np.int64)
    out.dim = dim
    out.data, out.row_seq = _written(m, len(out.ids), vecs, seqs, target)
    if len(m) == 0 or len(out) >= 2 * max(m.centred_at, 1):
        _recentre(out)
    else:
        _restate_rows(m, out, np.unique(target))
    if len(out.proj_sq) and out.proj.shape[1]:
        out.proj_norm_max = float(np.sqrt(out.proj_sq.max())) * (1 + 4 * U32)
        out.proj_err_max = float(out.proj_err.max())
    return out


def _check_compatible(m: Matrix, out: Matrix, dim: int, scales: np.ndarray | None) -> None:
    """Take the metric of the first rows of an empty matrix; refuse rows of another
    calibration or another length than ``m``'s."""
    if len(m) == 0:
        out.metric = metric_digest(scales)
    elif out.metric != metric_digest(scales):
        raise RuntimeError("rows of another calibration cannot be merged into this matrix")
    if m.dim is not None and dim != m.dim:
        raise RuntimeError(
            f"descriptors of one kind and config have different lengths {sorted({dim, m.dim})}; "
            "the database is inconsistent"
        )


def _place_rows(out: Matrix, rows: list[Row], full_read: bool) -> np.ndarray:
    """The matrix row each fetched row lands in: its mesh's row, or a new one appended to
    ``out``'s ids, names and labels (the same mesh twice in one batch lands on one row)."""
    fetched = [r[0] for r in rows]
    if full_read and len(set(fetched)) == len(fetched):  # every mesh once, in order
        out.ids, out.names, out.labels = fetched, [r[1] for r in rows], [r[2] for r in rows]
        out.row_of = dict(zip(fetched, range(len(fetched)), strict=True))
        return np.arange(len(rows), dtype=np.int64)
    target = np.empty(len(rows), dtype=np.int64)
    for j, (mesh_id, name, label, _blob, _d, _seq) in enumerate(rows):
        row = out.row_of.get(mesh_id)
        if row is None:
            row = out.row_of[mesh_id] = len(out.ids)
            out.ids.append(mesh_id)
            out.names.append(name)
            out.labels.append(label)
        target[j] = row
    return target


def _written(
    m: Matrix, n: int, vecs: np.ndarray, seqs: np.ndarray, target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The (n, dim) data and per-row ``seq`` after writing ``vecs`` / ``seqs`` to the rows
    ``target`` of ``m``'s (the later of two rows of one mesh wins)."""
    if len(m) == 0 and n == len(vecs):  # rows in matrix order
        return vecs, seqs
    data = np.empty((n, vecs.shape[1]), np.float32)
    row_seq = np.empty(n, np.int64)
    if len(m):
        data[: len(m)] = m.data
        row_seq[: len(m)] = m.row_seq
    _, last = np.unique(target[::-1], return_index=True)
    keep = len(target) - 1 - last
    data[target[keep]] = vecs[keep]
    row_seq[target[keep]] = seqs[keep]
    return data, row_seq


def _recentre(out: Matrix) -> None:
    """Centre ``out`` on the mean of its rows and compute every row's statistics, with the
    principal axes and projections when it is large enough to prune."""
    data, n, dim = out.data, len(out), out.data.shape[1]
    out.centre = data.mean(axis=0, dtype=np.float64)
    out.sq_norms, out.xc = _row_stats(data, out.centre)
    out.centred_at = n
    if n >= PRUNE_MIN_ROWS:
        out.basis, out.basis_gain = _principal_axes(data, out.centre)
        out.proj, out.proj_sq, out.proj_err = _projections(data, out.centre, out.basis)
    else:
        out.basis = np.zeros((dim, 0))
        out.proj = np.zeros((n, 0), np.float32)
        out.proj_sq, out.proj_err = np.zeros(n, np.float32), sq0(n)


def _restate_rows(m: Matrix, out: Matrix, touched: np.ndarray) -> None:
    """Keep ``m``'s centre and axes: statistics and projections of the ``touched`` rows only."""
    n, n_old = len(out), len(m)
    sq, xc = sq0(n), sq0(n)
    sq[:n_old], xc[:n_old] = m.sq_norms, m.xc
    sq[touched], xc[touched] = _row_stats(out.data[touched], out.centre)
    out.sq_norms, out.xc = sq, xc
    r = out.basis.shape[1]
    proj = np.zeros((n, r), np.float32)
    psq, perr = np.zeros(n, np.float32), sq0(n)
    proj[:n_old], psq[:n_old], perr[:n_old] = m.proj, m.proj_sq, m.proj_err
    if r:
        proj[touched], psq[touched], perr[touched] = _projections(
            out.data[touched], out.centre, out.basis
        )
    out.proj, out.proj_sq, out.proj_err = proj, psq, perr


def sq0(n: int) -> np.ndarray:
    """``n`` float64 zeros."""
    return np.zeros(n)
