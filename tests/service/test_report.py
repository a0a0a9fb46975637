"""Tests of the benchmark report writer in service.retrieval.report."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg

from service.retrieval.metrics import METRIC_NAMES, RetrievalMetrics, retrieval_metrics
from service.retrieval.report import (
    JSON_NAME,
    MARKDOWN_NAME,
    PNG_NAME,
    build_report,
    render_markdown,
    validate_report,
    write_report,
)

REQUIRED_TOP = {"collection", "n_meshes", "n_classes", "kinds"}
KIND_KEYS = {*METRIC_NAMES, "per_class"}


def collection() -> tuple[list[str], dict[str, RetrievalMetrics]]:
    """12 meshes: classes of 4, 4, 3 and one singleton; a perfect and a noisy descriptor."""
    rng = np.random.default_rng(11)
    labels = ["chair"] * 4 + ["plane"] * 4 + ["cup"] * 3 + ["lonely"]
    codes = np.unique(labels, return_inverse=True)[1]
    n = len(labels)
    perfect = rng.random((n, n)) + 2.0 * (codes[:, None] != codes[None, :])
    noisy = rng.random((n, n))
    results = {
        "shapedna": retrieval_metrics(perfect, labels),
        "hks": retrieval_metrics(noisy, labels),
    }
    return labels, results


@pytest.fixture()
def written(tmp_path: Path) -> tuple[Path, list[str], dict[str, RetrievalMetrics]]:
    labels, results = collection()
    out = tmp_path / "nested" / "out"
    paths = write_report(out, "toy", labels, results)
    assert paths.json == out / JSON_NAME
    assert paths.markdown == out / MARKDOWN_NAME
    assert paths.pr_png == out / PNG_NAME
    return out, labels, results


def test_report_json_matches_schema(written) -> None:
    out, labels, results = written
    report = json.loads((out / JSON_NAME).read_text(encoding="utf-8"))
    validate_report(report)
    assert REQUIRED_TOP <= set(report)
    assert report["collection"] == "toy"
    assert report["n_meshes"] == 12
    assert report["n_classes"] == 4  # the singleton class counts as a class
    assert list(report["kinds"]) == ["shapedna", "hks"]
    for kind, entry in report["kinds"].items():
        assert set(entry) == KIND_KEYS
        # The singleton class has no evaluated query, so no per-class entry.
        assert set(entry["per_class"]) == {"chair", "cup", "plane"}
        for table in (entry, *entry["per_class"].values()):
            for name in METRIC_NAMES:
                assert isinstance(table[name], float)
                assert 0.0 <= table[name] <= 1.0
        for name in METRIC_NAMES:
            assert entry[name] == results[kind].overall[name]
    assert report["n_queries"] == 11
    assert report["n_excluded"] == 1
    assert report["excluded_labels"] == ["lonely"]
    assert report["class_sizes"] == {"chair": 4, "cup": 3, "lonely": 1, "plane": 4}
    perfect = report["kinds"]["shapedna"]
    assert [perfect[m] for m in ("nn", "ft", "st", "dcg", "map")] == [1.0] * 5
    curve = report["pr_curves"]["shapedna"]
    assert curve["recall"] == pytest.approx(np.linspace(0, 1, 11).tolist())
    assert curve["precision"] == [1.0] * 11


def test_report_json_round_trips(written) -> None:
    out, labels, results = written
    loaded = json.loads((out / JSON_NAME).read_text(encoding="utf-8"))
    assert loaded == build_report("toy", labels, results)


def test_report_md_has_a_column_per_kind(written) -> None:
    out, labels, results = written
    text = (out / MARKDOWN_NAME).read_text(encoding="utf-8")
    assert text.startswith("# Retrieval benchmark: toy\n")
    lines = text.splitlines()
    assert lines.count("| metric | shapedna | hks |") == 2  # overall and class-averaged
    assert "| class | size | shapedna | hks |" in lines
    assert "## Per class: shapedna" in lines and "## Per class: hks" in lines
    assert "1 query excluded because the class has no other member (lonely)" in text
    overall = lines[lines.index("## Overall (mean over queries)") + 2 :][:8]
    for name in METRIC_NAMES:
        row = next(line for line in overall if f"({name}) |" in line)
        cells = [c.strip().strip("*") for c in row.strip("|").split("|")]
        assert cells[1:] == [f"{results[k].overall[name]:.3f}" for k in ("shapedna", "hks")]
    # The perfect descriptor wins the nearest-neighbour row, and is marked as best.
    nn_row = next(line for line in overall if "(nn)" in line)
    assert "| **1.000** |" in nn_row
    assert f"![precision-recall curves]({PNG_NAME})" in text


def test_report_md_escapes_table_separators() -> None:
    labels, results = collection()
    report = build_report("a|b", labels, {"hks|v2": results["hks"]})
    text = render_markdown(report)
    assert "| metric | hks\\|v2 |" in text.splitlines()
    assert text.startswith("# Retrieval benchmark: a\\|b\n")


def test_pr_png_is_an_image(written) -> None:
    out, _, _ = written
    data = (out / PNG_NAME).read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    img = mpimg.imread(out / PNG_NAME)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert np.ptp(img[..., :3]) > 0.5  # not a blank canvas


def test_write_report_replaces_previous_files(tmp_path: Path) -> None:
    labels, results = collection()
    write_report(tmp_path, "first", labels, results)
    write_report(tmp_path, "second", labels, {"hks": results["hks"]})
    report = json.loads((tmp_path / JSON_NAME).read_text(encoding="utf-8"))
    assert report["collection"] == "second"
    assert list(report["kinds"]) == ["hks"]


# ---------------------------------------------------------------- errors


def test_write_report_rejects_results_for_other_labels(tmp_path: Path) -> None:
    labels, results = collection()
    other = labels[::-1]
    with pytest.raises(
        ValueError, match=r"results\['shapedna'\] was computed for 12 items with other"
    ):
        write_report(tmp_path, "toy", other, results)
    assert not (tmp_path / JSON_NAME).exists()


def test_write_report_rejects_empty_and_bad_kinds(tmp_path: Path) -> None:
    labels, results = collection()
    with pytest.raises(ValueError, match=r"results is empty; pass at least one descriptor kind"):
        write_report(tmp_path, "toy", labels, {})
    with pytest.raises(ValueError, match=r"kind names must be non-empty strings, got ' '"):
        write_report(tmp_path, "toy", labels, {" ": results["hks"]})
    with pytest.raises(ValueError, match=r"results\['hks'\] is a dict; pass the RetrievalMetrics"):
        write_report(tmp_path, "toy", labels, {"hks": {"nn": 1.0}})


def test_write_report_rejects_mixed_e_measure_depths(tmp_path: Path) -> None:
    labels, results = collection()
    d = np.random.default_rng(0).random((12, 12))
    shallow = retrieval_metrics(d, labels, e_measure_depth=5)
    with pytest.raises(ValueError, match=r"different E-measure depths \[5, 11\]"):
        write_report(tmp_path, "toy", labels, {"a": results["hks"], "b": shallow})


def test_write_report_rejects_a_file_as_folder(tmp_path: Path) -> None:
    labels, results = collection()
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(ValueError, match=r"exists and is not a directory"):
        write_report(target, "toy", labels, results)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda r: r.pop("n_classes"), r"report: missing required field 'n_classes'"),
        (
            lambda r: r["kinds"]["hks"].__setitem__("nn", 1.5),
            r"report\['kinds'\]\['hks'\]\['nn'\]: 1.5 is not in \[0, 1\]",
        ),
        (
            lambda r: r["kinds"]["hks"]["per_class"]["cup"].pop("dcg"),
            r"report\['kinds'\]\['hks'\]\['per_class'\]\['cup'\]: missing metric 'dcg'",
        ),
        (
            lambda r: r["kinds"]["hks"].__setitem__("n_queries", 11),
            r"report\['kinds'\]\['hks'\]: unexpected fields \['n_queries'\]",
        ),
        (lambda r: r.__setitem__("n_meshes", -1), r"expected a non-negative integer, got -1"),
        (lambda r: r.__setitem__("kinds", {}), r"report\['kinds'\]: expected a non-empty object"),
        (
            lambda r: r["kinds"]["hks"].pop("per_class"),
            r"\['per_class'\]: missing or not an object keyed by class label",
        ),
    ],
)
def test_validate_report_names_the_offending_field(mutate, message: str) -> None:
    labels, results = collection()
    report = copy.deepcopy(build_report("toy", labels, results))
    validate_report(report)
    mutate(report)
    with pytest.raises(ValueError, match=message):
        validate_report(report)


def test_only_a_strict_best_is_bold() -> None:
    """Two kinds with the same distances tie on every metric: nothing is bold; a third, worse
    kind does not make the tied pair bold either; a strictly better one is."""
    labels, results = collection()
    tied = build_report(
        "toy", labels, {"a": results["shapedna"], "b": results["shapedna"], "c": results["hks"]}
    )
    lines = render_markdown(tied).splitlines()
    start = lines.index("## Overall (mean over queries)") + 4  # title, blank, header, rule
    overall = lines[start : start + len(METRIC_NAMES)]
    start = lines.index("## Per class: mean average precision") + 4
    per_class = lines[start : start + 3]
    assert all(r.startswith("| ") for r in overall + per_class) and "| chair | 4 |" in per_class[0]
    assert not any("**" in row for row in overall + per_class), overall + per_class
    alone = build_report("toy", labels, {"a": results["shapedna"], "c": results["hks"]})
    lines = render_markdown(alone).splitlines()
    start = lines.index("## Overall (mean over queries)") + 4
    overall = lines[start : start + len(METRIC_NAMES)]
    for name in METRIC_NAMES:
        row = next(line for line in overall if f"({name}) |" in line)
        a, c = (results[k].overall[name] for k in ("shapedna", "hks"))
        assert ("**" in row) == (round(a, 3) != round(c, 3)), row
