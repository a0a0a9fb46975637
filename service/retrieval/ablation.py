"""What each descriptor block buys on a labelled collection, and block weights fitted honestly.

:func:`ablation`: the leave-one-out mAP of every non-empty combination of a calibrated kind's
blocks, each block in its calibrated units (equal weight), so a user sees what the topology
blocks add on their data.

:func:`fit_weights`: block weights chosen by cross-validation that keeps *whole classes* out of
the fitting folds. The classes are dealt into folds; for each fold the weights (a small grid per
block, :data:`WEIGHT_GRID`) that maximise mAP over the other folds' meshes are applied to the
held-out fold, whose queries rank the held-out meshes only. What is reported is the mean of the
held-out mAPs -- never the mAP of weights fitted on the classes they are scored on.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.retrieval.benchmark import pairwise_distances
from service.retrieval.metrics import retrieval_metrics
from solver.blocks import Block
from solver.tolerances import SCORE_TIE

#: Weights tried per block by :func:`fit_weights` (0 drops the block).
WEIGHT_GRID = (0.0, 0.5, 1.0, 2.0)
#: Folds of whole classes (fewer when the collection has fewer classes).
FOLDS = 5


def _block_distances(x: np.ndarray, blocks: Sequence[Block]) -> list[np.ndarray]:
    """Squared distance matrix of each block (calibrated vectors ``x``)."""
    return [pairwise_distances(x[:, b.start : b.stop]) ** 2 for b in blocks]


def _map(d2: np.ndarray, labels: Sequence[str]) -> float:
    return float(retrieval_metrics(np.sqrt(np.maximum(d2, 0.0)), list(labels)).overall["map"])


def ablation(
    x: np.ndarray, blocks: Sequence[Block], labels: Sequence[str]
) -> list[tuple[tuple[str, ...], float]]:
    """mAP of every non-empty block combination of the calibrated vectors ``x`` (n, dim),
    largest combination first, then by size and block order."""
    parts = _block_distances(np.asarray(x, dtype=np.float64), blocks)
    out = []
    idx = range(len(blocks))
    for r in range(len(blocks), 0, -1):
        for combo in itertools.combinations(idx, r):
            d2 = sum(parts[i] for i in combo)
            out.append((tuple(blocks[i].name for i in combo), _map(d2, labels)))  # type: ignore[arg-type]
    return out


@dataclass(frozen=True)
class FitResult:
    """Cross-validated block weights.

    Attributes
    ----------
    cv_map : float
        Mean over folds of the held-out mAP (the only score reported for fitted weights).
    equal_map : float
        Mean over the same folds of the held-out mAP with equal weights (the default metric).
    fold_weights : list of dict block -> weight
        The weights each fold chose on its training classes.
    folds : list of list of str
        The held-out classes of each fold.
    """

    cv_map: float
    equal_map: float
    fold_weights: list[dict[str, float]]
    folds: list[list[str]]


def class_folds(labels: Sequence[str], folds: int = FOLDS, seed: int = 0) -> list[list[str]]:
    """The classes of ``labels`` dealt into ``min(folds, classes)`` folds (shuffled by
    ``seed``, deterministic), each class in exactly one fold."""
    classes = sorted(set(map(str, labels)))
    rng = np.random.default_rng(seed)
    order = [classes[i] for i in rng.permutation(len(classes))]
    k = max(2, min(folds, len(classes)))
    return [sorted(order[j::k]) for j in range(k)]


def fit_weights(
    x: np.ndarray,
    blocks: Sequence[Block],
    labels: Sequence[str],
    grid: Sequence[float] = WEIGHT_GRID,
    folds: int = FOLDS,
    seed: int = 0,
) -> FitResult:
    """Block weights for the calibrated vectors ``x`` by class-held-out cross-validation (see
    the module docs). ``ValueError`` with fewer than 4 classes of two or more members."""
    lab = np.asarray([str(v) for v in labels])
    sizes = {c: int((lab == c).sum()) for c in set(lab.tolist())}
    if sum(1 for n in sizes.values() if n >= 2) < 4:
        raise ValueError("--fit needs at least 4 classes of two or more meshes")
    parts = _block_distances(np.asarray(x, dtype=np.float64), blocks)
    combos = [w for w in itertools.product(grid, repeat=len(blocks)) if any(w)]
    held, equal, chosen = [], [], []
    split = class_folds(lab.tolist(), folds, seed)
    for test_classes in split:
        test = np.isin(lab, test_classes)
        train = ~test
        if len(set(lab[train].tolist())) < 2 or len(set(lab[test].tolist())) < 1 or test.sum() < 2:
            continue
        tr = np.ix_(train, train)
        best, best_w = -1.0, combos[0]
        for w in combos:  # loops over the small weight grid
            d2 = sum(wi * wi * p[tr] for wi, p in zip(w, parts, strict=True))
            score = _map(d2, lab[train].tolist())  # type: ignore[arg-type]
            if score > best + SCORE_TIE:
                best, best_w = score, w
        te = np.ix_(test, test)
        if max(sizes[c] for c in test_classes) < 2:
            continue
        d2 = sum(wi * wi * p[te] for wi, p in zip(best_w, parts, strict=True))
        held.append(_map(d2, lab[test].tolist()))  # type: ignore[arg-type]
        equal.append(_map(sum(p[te] for p in parts), lab[test].tolist()))  # type: ignore[arg-type]
        chosen.append({b.name: float(wi) for b, wi in zip(blocks, best_w, strict=True)})
    if not held:
        raise ValueError("no fold could be scored: too few classes with two or more meshes")
    return FitResult(float(np.mean(held)), float(np.mean(equal)), chosen, split)
