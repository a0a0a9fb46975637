"""Leave-one-out retrieval metrics of the Princeton Shape Benchmark.

Given a distance matrix over a labelled collection, every item in turn is the query and the other
N - 1 items are ranked by their distance to it. The metrics follow Shilane, Min, Kazhdan and
Funkhouser, "The Princeton Shape Benchmark" (SMI 2004):

* class size ``C`` counts the query itself, so a query has ``R = C - 1`` relevant items;
* ``nn``: 1 if the first retrieved item is relevant, else 0;
* ``ft`` (first tier): recall within the top ``C - 1`` retrieved;
* ``st`` (second tier): recall within the top ``2 (C - 1)`` retrieved (all N - 1 when fewer);
* ``e`` (E-measure): over the top ``K = min(32, N - 1)`` retrieved, ``2 / (1/P + 1/R_K)`` with
  precision ``P = h / K`` and recall ``R_K = h / R`` for ``h`` hits, i.e. ``2 h / (K + R)``; 0 when
  ``h = 0``. With a fixed depth it stays below 1 even for a perfect ranking unless ``R = K``;
* ``dcg``: ``G_i = 1`` if the i-th retrieved item is relevant, ``DCG_1 = G_1``,
  ``DCG_i = DCG_{i-1} + G_i / log2(i)`` over the whole ranking, divided by the ideal value
  ``1 + sum_{j=2}^{C-1} 1 / log2(j)``. Ranks 1 and 2 therefore weigh the same;
* ``map``: average precision ``(1/R) sum_k P@k`` over the ranks ``k`` of the relevant items,
  averaged over queries.

Conventions of this module:

* **Leave-one-out**: row ``q`` of ``distances`` ranks the others for query ``q``; the diagonal is
  ignored, so the query never retrieves itself. Smaller distance means more similar; the matrix
  need not be symmetric. ``+inf`` is allowed (ranked last), NaN is not.
* **Pessimistic ties**: items at exactly equal distance from the query are ranked with the
  irrelevant ones first (then by index, which does not change any metric). A descriptor cannot
  gain from ties, and every metric is invariant under a permutation of the collection.
* **Singleton classes**: a query whose class has no other member has no relevant item; it is
  excluded from every average and reported in ``excluded_labels``.
* **Averages**: ``overall`` is the mean over evaluated queries (as in the PSB tables), so large
  classes weigh more; ``class_averaged`` is the mean over classes of the per-class means.
* **Precision-recall**: interpolated precision ``P(r) = max{P@k : recall@k >= r}`` at the recall
  levels ``j / (L - 1)``, ``j = 0..L-1`` (11-point by default), averaged over evaluated queries.

Labels are compared as strings: each label must be a ``str`` or an integer, and ``str(label)`` is
its key in ``per_class``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral

import numpy as np
import numpy.typing as npt

__all__ = [
    "E_MEASURE_DEPTH",
    "METRIC_NAMES",
    "N_RECALL_LEVELS",
    "RetrievalMetrics",
    "label_keys",
    "retrieval_metrics",
]

#: Names of the scalar metrics, in report order.
METRIC_NAMES: tuple[str, ...] = ("nn", "ft", "st", "e", "dcg", "map")

#: Number of retrieved items the E-measure looks at (Princeton Shape Benchmark).
E_MEASURE_DEPTH: int = 32

#: Recall levels of the interpolated precision-recall curve (0, 0.1, ..., 1).
N_RECALL_LEVELS: int = 11


@dataclass(frozen=True)
class RetrievalMetrics:
    """Leave-one-out retrieval quality of one distance matrix.

    Attributes
    ----------
    labels : tuple of str
        Class key of each item, length N.
    overall : dict
        Metric name -> mean over evaluated queries, each in [0, 1].
    class_averaged : dict
        Metric name -> mean over evaluated classes of the per-class means.
    per_class : dict
        Class key -> {metric name -> mean over that class's queries}; singleton classes are absent.
    class_sizes : dict
        Class key -> number of items in the class (all classes, singletons included).
    per_query : dict
        Metric name -> (N,) float64 array; NaN for excluded queries.
    evaluated : (N,) bool array
        True for queries that have at least one other member of their class.
    pr_recall : (L,) float64 array
        Recall levels ``j / (L - 1)``.
    pr_precision : (L,) float64 array
        Interpolated precision at each level, averaged over evaluated queries.
    pr_precision_per_query : (N, L) float64 array
        Interpolated precision of each query; NaN rows for excluded queries.
    e_measure_depth : int
        Number of retrieved items ``K`` the E-measure used (``min(depth, N - 1)``).
    """

    labels: tuple[str, ...]
    overall: dict[str, float]
    class_averaged: dict[str, float]
    per_class: dict[str, dict[str, float]]
    class_sizes: dict[str, int]
    per_query: dict[str, np.ndarray]
    evaluated: np.ndarray
    pr_recall: np.ndarray
    pr_precision: np.ndarray
    pr_precision_per_query: np.ndarray
    e_measure_depth: int

    @property
    def n_items(self) -> int:
        """Number of items N in the collection."""
        return len(self.labels)

    @property
    def n_queries(self) -> int:
        """Number of queries that entered the averages."""
        return int(np.count_nonzero(self.evaluated))

    @property
    def n_excluded(self) -> int:
        """Number of queries left out because their class has no other member."""
        return self.n_items - self.n_queries

    @property
    def excluded_labels(self) -> tuple[str, ...]:
        """Sorted keys of the singleton classes whose queries were left out."""
        return tuple(sorted(k for k, size in self.class_sizes.items() if size < 2))

    @property
    def pr_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """``(recall, precision)``, both (L,), for plotting."""
        return self.pr_recall, self.pr_precision


def label_keys(labels: Sequence[object] | npt.ArrayLike) -> tuple[str, ...]:
    """Class keys of a label list: ``str(label)`` for each str or integer label.

    Parameters
    ----------
    labels : sequence of str or int, length N

    Returns
    -------
    tuple of str, length N

    Raises
    ------
    ValueError
        If ``labels`` is not one-dimensional, holds a label that is neither str nor integer, or two
        different labels have the same string form (``1`` and ``"1"``).
    """
    if isinstance(labels, np.ndarray):
        if labels.ndim != 1:
            raise ValueError(
                f"labels must be one-dimensional, got an array of shape {labels.shape}; "
                "pass one label per item"
            )
        items: list[object] = labels.tolist()
    elif isinstance(labels, str | bytes):
        raise ValueError("labels must be a sequence of labels, got a single string")
    else:
        items = list(labels)  # type: ignore[arg-type]
    keys: list[str] = []
    first: dict[str, object] = {}
    for i, label in enumerate(items):
        if isinstance(label, bool) or not isinstance(label, str | Integral):
            raise ValueError(
                f"label {label!r} at index {i} is a {type(label).__name__}; "
                "labels must be strings or integers"
            )
        key = str(label)
        seen = first.setdefault(key, label)
        if isinstance(seen, str) != isinstance(label, str):
            raise ValueError(
                f"labels {seen!r} and {label!r} (index {i}) have the same string form {key!r}; "
                "use labels of one type"
            )
        keys.append(key)
    return tuple(keys)


def _validate_distances(distances: npt.ArrayLike, n_labels: int) -> np.ndarray:
    d = np.asarray(distances)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise ValueError(f"distances must be a square (N, N) matrix, got shape {d.shape}")
    if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
        raise ValueError(f"distances must be real numbers, got dtype {d.dtype}")
    d = d.astype(np.float64, copy=False)
    n = d.shape[0]
    if n != n_labels:
        raise ValueError(
            f"distances is {n}x{n} but {n_labels} labels were given; pass one label per row"
        )
    if n < 2:
        raise ValueError(f"leave-one-out retrieval needs at least 2 items, got {n}")
    off = ~np.eye(n, dtype=bool)
    bad = np.isnan(d) & off
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ValueError(
            f"distances[{i}, {j}] is NaN ({int(bad.sum())} NaN entries off the diagonal); "
            "recompute the distances or drop the items whose descriptors are missing"
        )
    return d


def _check_depths(e_measure_depth: int, n_recall_levels: int) -> None:
    if not isinstance(e_measure_depth, Integral) or e_measure_depth < 1:
        raise ValueError(f"e_measure_depth must be a positive integer, got {e_measure_depth!r}")
    if not isinstance(n_recall_levels, Integral) or n_recall_levels < 2:
        raise ValueError(f"n_recall_levels must be an integer >= 2, got {n_recall_levels!r}")


def _ranked_relevance(d: np.ndarray, codes: np.ndarray, evaluated: np.ndarray) -> np.ndarray:
    """(Q, N-1) bool: for each evaluated query, whether its k-th retrieved item is relevant.

    The N - 1 others of every query are ranked by distance, ties with irrelevant items first
    (then by index)."""
    n = d.shape[0]
    off = ~np.eye(n, dtype=bool)
    others = np.broadcast_to(np.arange(n), (n, n))[off].reshape(n, n - 1)
    dist = d[off].reshape(n, n - 1)
    relevant = codes[others] == codes[:, None]
    order = np.lexsort((others, relevant, dist), axis=-1)
    return np.take_along_axis(relevant, order, axis=1)[evaluated]


def _query_scores(
    ranked: np.ndarray, hits: np.ndarray, n_rel: np.ndarray, depth: int
) -> dict[str, np.ndarray]:
    """Metric name -> (Q,) score of each query, from its ranked relevance ``ranked`` (Q, N-1),
    the hits within its top k ``hits`` (Q, N-1) and its number of relevant items ``n_rel`` (Q,);
    the E-measure looks at the top ``depth``."""
    n_others = ranked.shape[1]
    rows = np.arange(ranked.shape[0])
    ranks = np.arange(1, n_others + 1, dtype=np.float64)  # 1-based positions
    gain = np.ones(n_others)
    gain[1:] = 1.0 / np.log2(ranks[1:])
    return {
        "nn": ranked[:, 0].astype(np.float64),
        "ft": hits[rows, n_rel - 1] / n_rel,
        "st": hits[rows, np.minimum(2 * n_rel, n_others) - 1] / n_rel,
        "e": 2.0 * hits[:, depth - 1] / (depth + n_rel),
        "dcg": (ranked @ gain) / np.cumsum(gain)[n_rel - 1],
        "map": np.where(ranked, hits / ranks, 0.0).sum(axis=1) / n_rel,
    }


def _interpolated_precision(hits: np.ndarray, n_rel: np.ndarray, levels: int) -> np.ndarray:
    """(Q, levels) interpolated precision of each query at the recall levels ``j / (levels - 1)``
    (``hits`` (Q, N-1): hits within the top k): the best precision at or after the rank where
    the recall level is met."""
    rows = np.arange(hits.shape[0])
    precision_at = hits / np.arange(1, hits.shape[1] + 1, dtype=np.float64)
    best_after = np.maximum.accumulate(precision_at[:, ::-1], axis=1)[:, ::-1]
    steps = levels - 1
    pr_q = np.empty((hits.shape[0], levels))
    for j in range(levels):
        needed = -((-j * n_rel) // steps)  # ceil(j R / steps) hits, exact in integers
        first = np.argmax(hits >= needed[:, None], axis=1)
        pr_q[:, j] = best_after[rows, first]
    return pr_q


def _read_only_rows(values: np.ndarray, evaluated: np.ndarray) -> np.ndarray:
    """``values`` (Q, ...) of the evaluated queries spread over all N rows, NaN for the excluded
    ones; read-only."""
    full = np.full((evaluated.size, *values.shape[1:]), np.nan)
    full[evaluated] = values
    full.flags.writeable = False
    return full


def _class_means(
    per_query: dict[str, np.ndarray], evaluated: np.ndarray, codes: np.ndarray, n_classes: int
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The codes of the classes with an evaluated query, and per metric the mean over each of
    those classes' evaluated queries (same order)."""
    eval_codes = codes[evaluated]
    per_code_count = np.bincount(eval_codes, minlength=n_classes)
    present = np.flatnonzero(per_code_count)
    means = {
        name: np.bincount(eval_codes, weights=q[evaluated], minlength=n_classes)[present]
        / per_code_count[present]
        for name, q in per_query.items()
    }
    return present, means


def retrieval_metrics(
    distances: npt.ArrayLike,
    labels: Sequence[object] | npt.ArrayLike,
    *,
    e_measure_depth: int = E_MEASURE_DEPTH,
    n_recall_levels: int = N_RECALL_LEVELS,
) -> RetrievalMetrics:
    """Leave-one-out Princeton-Shape-Benchmark metrics of a distance matrix.

    Parameters
    ----------
    distances : (N, N) array_like of float
        ``distances[q, j]`` is the dissimilarity of item ``j`` to query ``q`` (smaller = closer).
        The diagonal is ignored; NaN elsewhere is an error.
    labels : sequence of str or int, length N
        Class of each item.
    e_measure_depth : int, optional
        Retrieved items the E-measure looks at (32 in the PSB); capped at N - 1.
    n_recall_levels : int, optional
        Number ``L >= 2`` of evenly spaced recall levels of the precision-recall curve.

    Returns
    -------
    RetrievalMetrics
        Overall, class-averaged, per-class and per-query values and the PR curve; the module
        docstring states the definitions and the conventions for ties and singleton classes.

    Raises
    ------
    ValueError
        On a non-square matrix, a label count that differs from N, N < 2, NaN distances, invalid
        labels, or when no class has two members (nothing to evaluate).

    Examples
    --------
    >>> d = [[0, 1, 5, 6], [1, 0, 5, 6], [5, 6, 0, 1], [6, 5, 1, 0]]
    >>> m = retrieval_metrics(d, ["a", "a", "b", "b"])
    >>> m.overall["nn"], m.overall["map"]
    (1.0, 1.0)
    """
    keys = label_keys(labels)
    d = _validate_distances(distances, len(keys))
    _check_depths(e_measure_depth, n_recall_levels)
    n = d.shape[0]

    class_names, codes, counts = np.unique(np.array(keys), return_inverse=True, return_counts=True)
    n_relevant = counts[codes] - 1  # (N,) relevant items per query; the query is not one
    evaluated = n_relevant > 0
    if not evaluated.any():
        raise ValueError(
            f"no class has two members among the {n} items, so no query has a relevant item; "
            "retrieval metrics need at least one class of size >= 2"
        )

    ranked = _ranked_relevance(d, codes, evaluated)  # (Q, N-1) bool
    n_rel = n_relevant[evaluated]  # (Q,)
    hits = np.cumsum(ranked, axis=1)  # hits within the top k
    depth = int(min(e_measure_depth, n - 1))
    scores = _query_scores(ranked, hits, n_rel, depth)
    per_query = {
        name: _read_only_rows(np.clip(scores[name], 0.0, 1.0), evaluated) for name in METRIC_NAMES
    }
    pr_q = _interpolated_precision(hits, n_rel, n_recall_levels)
    present, means = _class_means(per_query, evaluated, codes, class_names.size)

    recall = np.arange(n_recall_levels) / (n_recall_levels - 1)
    precision = pr_q.mean(axis=0)
    for arr in (recall, precision, evaluated):
        arr.flags.writeable = False
    return RetrievalMetrics(
        labels=keys,
        overall={name: float(np.mean(q[evaluated])) for name, q in per_query.items()},
        class_averaged={name: float(np.mean(m)) for name, m in means.items()},
        per_class={
            str(class_names[c]): {name: float(m[i]) for name, m in means.items()}
            for i, c in enumerate(present)
        },
        class_sizes={str(c): int(k) for c, k in zip(class_names, counts, strict=True)},
        per_query=per_query,
        evaluated=evaluated,
        pr_recall=recall,
        pr_precision=precision,
        pr_precision_per_query=_read_only_rows(pr_q, evaluated),
        e_measure_depth=depth,
    )
