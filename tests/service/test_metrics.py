"""Tests of the leave-one-out Princeton-Shape-Benchmark metrics in service.retrieval.metrics."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from service.retrieval.metrics import (
    E_MEASURE_DEPTH,
    METRIC_NAMES,
    RetrievalMetrics,
    label_keys,
    retrieval_metrics,
)


def distances_from_rankings(n: int, rankings: dict[int, list[int]], seed: int = 0) -> np.ndarray:
    """Distance matrix whose row q ranks the others as ``rankings[q]`` (random for other rows)."""
    rng = np.random.default_rng(seed)
    d = np.zeros((n, n))
    for q in range(n):
        order = rankings.get(q)
        if order is None:
            order = list(rng.permutation([j for j in range(n) if j != q]))
        assert sorted(order) == [j for j in range(n) if j != q]
        d[q, order] = np.arange(1, n)
    return d


def reference_metrics(
    d: np.ndarray, labels: list, depth: int = E_MEASURE_DEPTH, levels: int = 11
) -> dict[int, dict]:
    """Per-query metrics written straight from the definitions, one query at a time."""
    n = len(labels)
    out: dict[int, dict] = {}
    for q in range(n):
        others = [j for j in range(n) if j != q]
        ranking = sorted(others, key=lambda j: (d[q, j], labels[j] == labels[q], j))
        g = [1 if labels[j] == labels[q] else 0 for j in ranking]
        c = sum(1 for lab in labels if lab == labels[q])
        r = c - 1
        if r == 0:
            continue
        k_e = min(depth, n - 1)
        h_e = sum(g[:k_e])
        if h_e == 0:
            e = 0.0
        else:
            p, rc = h_e / k_e, h_e / r
            e = 2.0 / (1.0 / p + 1.0 / rc)
        dcg = float(g[0])
        for i in range(2, n):
            dcg += g[i - 1] / math.log2(i)
        ideal = 1.0 + sum(1.0 / math.log2(j) for j in range(2, c))
        hits = 0
        precisions, ap = [], 0.0
        recalls = []
        for k, gk in enumerate(g, start=1):
            hits += gk
            precisions.append(hits / k)
            recalls.append(Fraction(hits, r))
            if gk:
                ap += hits / k
        pr = []
        for j in range(levels):
            level = Fraction(j, levels - 1)
            pr.append(max(p for p, rc in zip(precisions, recalls, strict=True) if rc >= level))
        out[q] = {
            "nn": float(g[0]),
            "ft": sum(g[:r]) / r,
            "st": sum(g[: 2 * r]) / r,
            "e": e,
            "dcg": dcg / ideal,
            "map": ap / r,
            "pr": pr,
        }
    return out


def query(m: RetrievalMetrics, q: int) -> dict[str, float]:
    return {name: float(m.per_query[name][q]) for name in METRIC_NAMES}


# ---------------------------------------------------------------- hand-computed rankings


def test_hand_computed_query_with_three_member_class() -> None:
    labels = ["a", "a", "a", "b", "b", "c"]
    # Query 0 (class a, R = 2) retrieves b, a, b, a, c: hits at ranks 2 and 4.
    d = distances_from_rankings(6, {0: [3, 1, 4, 2, 5]})
    m = retrieval_metrics(d, labels)
    got = query(m, 0)
    assert got["nn"] == 0.0
    assert got["ft"] == 0.5  # one of the two relevant in the top C - 1 = 2
    assert got["st"] == 1.0  # both in the top 2 (C - 1) = 4
    assert got["e"] == pytest.approx(2 * 2 / (5 + 2))  # K = N - 1 = 5 retrieved, 2 hits
    assert got["dcg"] == pytest.approx((1 / math.log2(2) + 1 / math.log2(4)) / (1 + 1))
    assert got["map"] == pytest.approx((1 / 2 + 2 / 4) / 2)


def test_query_whose_class_has_no_other_member_is_excluded() -> None:
    labels = ["a", "a", "a", "b", "b", "c"]
    d = distances_from_rankings(6, {}, seed=3)
    m = retrieval_metrics(d, labels)
    assert m.n_items == 6
    assert m.n_queries == 5
    assert m.n_excluded == 1
    assert m.excluded_labels == ("c",)
    assert not m.evaluated[5] and m.evaluated[:5].all()
    for name in METRIC_NAMES:
        assert np.isnan(m.per_query[name][5])
        assert m.overall[name] == pytest.approx(np.mean(m.per_query[name][:5]))
    assert np.isnan(m.pr_precision_per_query[5]).all()
    assert set(m.per_class) == {"a", "b"}
    assert m.class_sizes == {"a": 3, "b": 2, "c": 1}


def test_class_of_size_two_with_neighbour_at_rank_two() -> None:
    labels = ["a", "a", "b", "b", "b"]
    d = distances_from_rankings(5, {0: [2, 1, 3, 4]})
    got = query(retrieval_metrics(d, labels), 0)
    # R = 1: first tier is the nearest neighbour, second tier is "in the top 2".
    assert got["nn"] == 0.0
    assert got["ft"] == 0.0
    assert got["st"] == 1.0
    # PSB DCG: ranks 1 and 2 both weigh 1/1, so a single relevant item at rank 2 scores 1.
    assert got["dcg"] == 1.0
    assert got["map"] == 0.5
    assert got["e"] == pytest.approx(2 * 1 / (4 + 1))


def test_class_of_size_two_with_neighbour_at_rank_three() -> None:
    labels = ["a", "a", "b", "b", "b"]
    d = distances_from_rankings(5, {0: [2, 3, 1, 4]})
    got = query(retrieval_metrics(d, labels), 0)
    assert (got["nn"], got["ft"], got["st"]) == (0.0, 0.0, 0.0)
    assert got["dcg"] == pytest.approx(1 / math.log2(3))
    assert got["map"] == pytest.approx(1 / 3)


def test_second_tier_counts_everything_when_two_tiers_exceed_the_collection() -> None:
    labels = ["a", "a", "a", "b"]
    # R = 2, 2R = 4 > N - 1 = 3: the second tier is the whole ranking, so recall 1.
    d = distances_from_rankings(4, {0: [3, 1, 2]})
    got = query(retrieval_metrics(d, labels), 0)
    assert got["ft"] == 0.5
    assert got["st"] == 1.0


def test_dcg_normalised_by_ideal_ranking_of_class() -> None:
    labels = ["a"] * 4 + ["b"] * 4
    # Query 0, R = 3, relevant at ranks 1, 3 and 5.
    d = distances_from_rankings(8, {0: [1, 4, 2, 5, 3, 6, 7]})
    got = query(retrieval_metrics(d, labels), 0)
    dcg = 1 + 1 / math.log2(3) + 1 / math.log2(5)
    ideal = 1 + 1 / math.log2(2) + 1 / math.log2(3)
    assert got["dcg"] == pytest.approx(dcg / ideal)
    assert got["map"] == pytest.approx((1 / 1 + 2 / 3 + 3 / 5) / 3)
    assert got["ft"] == pytest.approx(2 / 3)
    assert got["st"] == 1.0


def test_e_measure_looks_at_the_top_32_only() -> None:
    n = 40
    labels = ["a", "a", "a"] + ["b"] * (n - 3)
    # Query 0: its two relevant items at ranks 1 and 35 (beyond the top 32).
    rest = list(range(3, n))
    order = [1] + rest[:33] + [2] + rest[33:]
    d = distances_from_rankings(n, {0: order})
    m = retrieval_metrics(d, labels)
    assert m.e_measure_depth == 32
    p, r = 1 / 32, 1 / 2
    assert m.per_query["e"][0] == pytest.approx(2 / (1 / p + 1 / r))
    # A deeper window sees the second hit.
    deep = retrieval_metrics(d, labels, e_measure_depth=36)
    assert deep.per_query["e"][0] == pytest.approx(2 * 2 / (36 + 2))


def test_e_measure_is_zero_without_hits_in_window() -> None:
    labels = ["a", "a", "b", "b", "b"]
    d = distances_from_rankings(5, {0: [2, 3, 4, 1]})
    m = retrieval_metrics(d, labels, e_measure_depth=3)
    assert m.per_query["e"][0] == 0.0


def test_precision_recall_curve_of_one_query() -> None:
    labels = ["a", "a", "a", "b", "b", "b"]
    # Query 0, R = 2: hits at ranks 1 and 4 -> precision 1 up to recall 1/2, then 2/4.
    d = distances_from_rankings(6, {0: [1, 3, 4, 2, 5]})
    m = retrieval_metrics(d, labels)
    expected = [1.0] * 6 + [0.5] * 5
    np.testing.assert_allclose(m.pr_precision_per_query[0], expected)
    np.testing.assert_allclose(m.pr_recall, np.linspace(0, 1, 11))


def test_recall_levels_are_met_exactly_without_rounding_error() -> None:
    # R = 10: recall 0.3 is met by exactly 3 hits (0.1 * 3 * 10 is 3.0000000000000004 in floats).
    n = 20
    labels = ["a"] * 11 + ["b"] * 9
    others = list(range(1, n))
    relevant = others[:10]
    irrelevant = others[10:]
    order = relevant[:3] + irrelevant + relevant[3:]
    d = distances_from_rankings(n, {0: order})
    m = retrieval_metrics(d, labels)
    pr = m.pr_precision_per_query[0]
    assert pr[3] == 1.0  # recall 0.3 reached at rank 3
    assert pr[4] == pytest.approx(10 / 19)  # recall 0.4 needs rank 13: best later precision 10/19


# ---------------------------------------------------------------- ties


def test_all_tied_distances_rank_irrelevant_items_first() -> None:
    labels = ["a", "a", "b", "b"]
    d = np.ones((4, 4))
    m = retrieval_metrics(d, labels)
    for q in range(4):
        got = query(m, q)
        # Pessimistic ties: the ranking is b, b, a for query 0.
        assert got["nn"] == 0.0
        assert got["ft"] == 0.0
        assert got["st"] == 0.0
        assert got["map"] == pytest.approx(1 / 3)
        assert got["dcg"] == pytest.approx(1 / math.log2(3))


def test_tie_between_relevant_and_irrelevant_at_rank_one_counts_as_miss() -> None:
    labels = ["a", "a", "b", "b", "b"]
    d = distances_from_rankings(5, {0: [1, 2, 3, 4]})
    d[0, 2] = d[0, 1]  # the relevant item 1 ties with the irrelevant item 2
    tied = query(retrieval_metrics(d, labels), 0)
    assert tied["nn"] == 0.0 and tied["map"] == 0.5
    d[0, 2] = d[0, 1] + 1e-12  # a strictly closer relevant item wins
    untied = query(retrieval_metrics(d, labels), 0)
    assert untied["nn"] == 1.0 and untied["map"] == 1.0


def test_ties_among_relevant_items_do_not_hurt() -> None:
    labels = ["a", "a", "a", "b"]
    d = np.array([[0, 1, 1, 2], [1, 0, 1, 2], [1, 1, 0, 2], [2, 2, 2, 0]], dtype=float)
    m = retrieval_metrics(d, labels)
    for q in range(3):
        assert query(m, q) == {**dict.fromkeys(METRIC_NAMES, 1.0), "e": pytest.approx(2 * 2 / 5)}


# ---------------------------------------------------------------- global properties


def block_distances(sizes: list[int], seed: int) -> tuple[np.ndarray, list[str]]:
    """Within-class distances in [0, 1), between-class in [2, 3): a perfect ranking."""
    rng = np.random.default_rng(seed)
    labels = [f"c{k}" for k, size in enumerate(sizes) for _ in range(size)]
    codes = np.repeat(np.arange(len(sizes)), sizes)
    n = codes.size
    d = rng.random((n, n))
    d[codes[:, None] != codes[None, :]] += 2.0
    return d, labels


def test_perfect_ranking_scores_one() -> None:
    d, labels = block_distances([4, 4, 4, 4], seed=1)
    m = retrieval_metrics(d, labels)
    for name in ("nn", "ft", "st", "dcg", "map"):
        assert m.overall[name] == 1.0
        assert all(v[name] == 1.0 for v in m.per_class.values())
    # The fixed-depth E-measure is capped by 2R / (K + R) with K = min(32, N - 1) = 15.
    assert m.overall["e"] == pytest.approx(2 * 3 / (15 + 3))
    np.testing.assert_array_equal(m.pr_precision, np.ones(11))
    # With the window equal to the class size minus one, E reaches 1 too.
    assert retrieval_metrics(d, labels, e_measure_depth=3).overall["e"] == 1.0


def test_reversed_ranking_gives_nn_zero() -> None:
    d, labels = block_distances([3, 3, 3], seed=2)
    m = retrieval_metrics(-d, labels)  # every relevant item is now the farthest
    assert m.overall["nn"] == 0.0
    assert m.overall["ft"] == 0.0
    assert m.overall["st"] == 0.0  # 2R = 4 <= 6 irrelevant items come first
    # Every query: six misses, then hits at ranks 7 and 8.
    assert m.overall["map"] == pytest.approx((1 / 7 + 2 / 8) / 2)
    assert m.overall["dcg"] == pytest.approx((1 / math.log2(7) + 1 / math.log2(8)) / 2)
    assert m.overall["e"] == pytest.approx(2 * 2 / (8 + 2))  # K = N - 1 = 8 sees both hits
    assert retrieval_metrics(-d, labels, e_measure_depth=6).overall["e"] == 0.0


def test_overall_is_mean_over_queries_and_class_average_over_classes() -> None:
    labels = ["a", "a", "a", "b", "b"]
    # Class a: every query retrieves the two b first; class b: perfect.
    d = np.array(
        [
            [0, 5, 5, 1, 1],
            [5, 0, 5, 1, 1],
            [5, 5, 0, 1, 1],
            [5, 5, 5, 0, 1],
            [5, 5, 5, 1, 0],
        ],
        dtype=float,
    )
    m = retrieval_metrics(d, labels)
    assert m.per_class["a"]["nn"] == 0.0
    assert m.per_class["b"]["nn"] == 1.0
    assert m.overall["nn"] == pytest.approx(2 / 5)
    assert m.class_averaged["nn"] == pytest.approx(1 / 2)
    # Query 0: ranking b, b, a, a -> AP = (1/3 + 2/4) / 2.
    assert m.per_class["a"]["map"] == pytest.approx((1 / 3 + 2 / 4) / 2)


def test_diagonal_is_ignored() -> None:
    d, labels = block_distances([3, 2, 4], seed=4)
    base = retrieval_metrics(d, labels)
    for diag in (np.nan, -np.inf, np.inf, 1e9):
        d2 = d.copy()
        np.fill_diagonal(d2, diag)
        assert retrieval_metrics(d2, labels).overall == base.overall


def test_row_q_is_the_ranking_of_query_q() -> None:
    labels = ["a", "a", "b", "b"]
    d = distances_from_rankings(4, {0: [1, 2, 3]})
    before = query(retrieval_metrics(d, labels), 0)
    d[1:, 0] = [100.0, -100.0, -100.0]  # other rows' view of item 0 changes, row 0 does not
    after = query(retrieval_metrics(d, labels), 0)
    assert before == after


@pytest.mark.parametrize("integer_distances", [False, True])
def test_permutation_of_the_collection_leaves_metrics_unchanged(integer_distances: bool) -> None:
    rng = np.random.default_rng(7)
    n = 30
    labels = [f"k{c}" for c in rng.integers(0, 5, n)]
    d = rng.random((n, n))
    if integer_distances:
        d = np.floor(d * 3)  # many ties: pessimistic ties keep the metrics invariant
    m = retrieval_metrics(d, labels)
    perm = rng.permutation(n)
    mp = retrieval_metrics(d[np.ix_(perm, perm)], [labels[i] for i in perm])
    for name in METRIC_NAMES:
        assert mp.overall[name] == pytest.approx(m.overall[name], rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(mp.per_query[name], m.per_query[name][perm], rtol=1e-12)
    assert mp.per_class.keys() == m.per_class.keys()
    for label in m.per_class:
        assert mp.per_class[label] == pytest.approx(m.per_class[label], rel=1e-12)
    np.testing.assert_allclose(mp.pr_precision, m.pr_precision, rtol=1e-12)


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(2, 12),
    data=st.data(),
    integer=st.booleans(),
)
def test_matches_definitions_and_stays_in_unit_interval(
    n: int, data: st.DataObject, integer: bool
) -> None:
    labels = data.draw(st.lists(st.integers(0, 3), min_size=n, max_size=n))
    assume(max(labels.count(c) for c in set(labels)) >= 2)
    if integer:
        values = st.integers(0, 3).map(float)
    else:
        values = st.floats(0, 10, allow_nan=False)
    d = np.array(data.draw(st.lists(values, min_size=n * n, max_size=n * n))).reshape(n, n)
    depth = data.draw(st.integers(1, 40))
    m = retrieval_metrics(d, labels, e_measure_depth=depth)
    ref = reference_metrics(d, labels, depth=depth)
    assert set(np.flatnonzero(m.evaluated)) == set(ref)
    for q, expected in ref.items():
        for name in METRIC_NAMES:
            assert m.per_query[name][q] == pytest.approx(expected[name], rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(m.pr_precision_per_query[q], expected["pr"], rtol=1e-12)
    for table in (m.overall, m.class_averaged, *m.per_class.values()):
        for name in METRIC_NAMES:
            assert 0.0 <= table[name] <= 1.0
    assert ((m.pr_precision >= 0) & (m.pr_precision <= 1)).all()
    assert (np.diff(m.pr_precision) <= 1e-15).all()  # interpolated precision never rises


# ---------------------------------------------------------------- labels and errors


def test_integer_and_string_labels_give_the_same_metrics() -> None:
    d, labels = block_distances([3, 2, 2], seed=5)
    codes = np.array([int(s[1:]) for s in labels])
    by_str = retrieval_metrics(-d, labels)
    by_int = retrieval_metrics(-d, codes)
    assert by_int.overall == by_str.overall
    assert set(by_int.per_class) == {"0", "1", "2"}


def test_label_keys() -> None:
    assert label_keys(["x", 3, np.int64(3)]) == ("x", "3", "3")
    with pytest.raises(ValueError, match=r"labels 1 and '1' \(index 1\) have the same string form"):
        label_keys([1, "1"])
    with pytest.raises(ValueError, match=r"label 1\.5 at index 2 is a float; labels must be"):
        label_keys(["a", "b", 1.5])
    with pytest.raises(ValueError, match=r"labels must be one-dimensional, got an array of shape"):
        label_keys(np.zeros((2, 2), dtype=int))


@pytest.mark.parametrize(
    ("distances", "labels", "message"),
    [
        (np.zeros((3, 2)), ["a", "a", "b"], r"square \(N, N\) matrix, got shape \(3, 2\)"),
        (np.zeros(4), ["a"] * 4, r"got shape \(4,\)"),
        (np.zeros((3, 3)), ["a", "a"], r"distances is 3x3 but 2 labels were given"),
        (np.zeros((1, 1)), ["a"], r"needs at least 2 items, got 1"),
        (np.zeros((3, 3)), ["a", "b", "c"], r"no class has two members among the 3 items"),
        (np.array([["a", "b"], ["c", "d"]]), ["a", "a"], r"distances must be real numbers"),
    ],
)
def test_invalid_input_is_rejected(distances: np.ndarray, labels: list, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        retrieval_metrics(distances, labels)


def test_nan_distance_is_rejected_with_its_position() -> None:
    d = np.zeros((3, 3))
    d[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"distances\[2, 0\] is NaN \(1 NaN entries off the diag"):
        retrieval_metrics(d, ["a", "a", "b"])


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"e_measure_depth": 0}, r"e_measure_depth must be a positive integer, got 0"),
        ({"n_recall_levels": 1}, r"n_recall_levels must be an integer >= 2, got 1"),
    ],
)
def test_invalid_options_are_rejected(kw: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        retrieval_metrics(np.zeros((2, 2)), ["a", "a"], **kw)


def test_results_are_read_only() -> None:
    d, labels = block_distances([2, 2], seed=6)
    m = retrieval_metrics(d, labels)
    with pytest.raises(ValueError):
        m.per_query["nn"][0] = 0.5
    with pytest.raises(ValueError):
        m.pr_precision[0] = 0.5
