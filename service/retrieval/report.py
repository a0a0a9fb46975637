"""Benchmark report: report.json, report.md and pr.png for several descriptor kinds.

The JSON schema (``REPORT_VERSION`` 1) is::

    {
      "collection": str, "n_meshes": int, "n_classes": int,
      "kinds": {KIND: {"nn", "ft", "st", "e", "dcg", "map": float in [0, 1],
                       "per_class": {LABEL: {"nn", ..., "map": float in [0, 1]}}}},
      "report_version": 1,
      "n_queries": int, "n_excluded": int, "excluded_labels": [LABEL, ...],
      "class_sizes": {LABEL: int},
      "class_averaged": {KIND: {"nn", ..., "map": float}},
      "pr_curves": {KIND: {"recall": [float], "precision": [float]}},
      "conventions": {...}
    }

``n_classes`` counts every distinct label, singleton classes included; ``per_class`` lists only the
classes whose queries were evaluated (size >= 2). The scalar values of a kind are means over
queries; ``class_averaged`` holds the means over classes. Definitions: :mod:`service.retrieval.metrics`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from service.retrieval.metrics import METRIC_NAMES, RetrievalMetrics, label_keys

__all__ = [
    "JSON_NAME",
    "MARKDOWN_NAME",
    "METRIC_TITLES",
    "PNG_NAME",
    "REPORT_VERSION",
    "ReportPaths",
    "build_report",
    "render_markdown",
    "validate_report",
    "write_report",
]

REPORT_VERSION = 1
JSON_NAME = "report.json"
MARKDOWN_NAME = "report.md"
PNG_NAME = "pr.png"

#: Human-readable name of each metric, for tables.
METRIC_TITLES: dict[str, str] = {
    "nn": "Nearest neighbour",
    "ft": "First tier",
    "st": "Second tier",
    "e": "E-measure",
    "dcg": "Normalised DCG",
    "map": "Mean average precision",
}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class ReportPaths:
    """Files written by :func:`write_report`."""

    json: Path
    markdown: Path
    pr_png: Path


def _check_results(
    labels: Sequence[object], results: Mapping[str, RetrievalMetrics]
) -> tuple[str, ...]:
    if not results:
        raise ValueError("results is empty; pass at least one descriptor kind")
    keys = label_keys(labels)
    depths = set()
    for kind, result in results.items():
        if not isinstance(kind, str) or not kind.strip():
            raise ValueError(f"descriptor kind names must be non-empty strings, got {kind!r}")
        if not isinstance(result, RetrievalMetrics):
            raise ValueError(
                f"results[{kind!r}] is a {type(result).__name__}; "
                "pass the RetrievalMetrics returned by retrieval_metrics"
            )
        if result.labels != keys:
            raise ValueError(
                f"results[{kind!r}] was computed for {result.n_items} items with other labels "
                f"than the {len(keys)} labels given; compute every kind on the same collection"
            )
        depths.add(result.e_measure_depth)
    if len(depths) > 1:
        raise ValueError(
            f"the kinds used different E-measure depths {sorted(depths)}; use one depth for all"
        )
    return keys


def build_report(
    collection: str, labels: Sequence[object], results: Mapping[str, RetrievalMetrics]
) -> dict[str, Any]:
    """The report as a JSON-ready dict (schema in the module docstring).

    Parameters
    ----------
    collection : str
        Name of the benchmarked collection.
    labels : sequence of str or int, length N
        Class of each mesh, in the order the distance matrices used.
    results : mapping of str to RetrievalMetrics
        Descriptor kind -> its metrics on this collection; the report keeps this order.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        If ``results`` is empty, a kind name is not a non-empty string, or a result was computed
        for other labels or with another E-measure depth than the rest.
    """
    keys = _check_results(labels, results)
    first = next(iter(results.values()))
    kinds: dict[str, Any] = {}
    for kind, result in results.items():
        entry: dict[str, Any] = {name: result.overall[name] for name in METRIC_NAMES}
        entry["per_class"] = {
            label: {name: values[name] for name in METRIC_NAMES}
            for label, values in sorted(result.per_class.items())
        }
        kinds[kind] = entry
    return {
        "collection": str(collection),
        "n_meshes": len(keys),
        "n_classes": len(first.class_sizes),
        "kinds": kinds,
        "report_version": REPORT_VERSION,
        "n_queries": first.n_queries,
        "n_excluded": first.n_excluded,
        "excluded_labels": list(first.excluded_labels),
        "class_sizes": dict(sorted(first.class_sizes.items())),
        "class_averaged": {
            kind: {name: r.class_averaged[name] for name in METRIC_NAMES}
            for kind, r in results.items()
        },
        "pr_curves": {
            kind: {"recall": r.pr_recall.tolist(), "precision": r.pr_precision.tolist()}
            for kind, r in results.items()
        },
        "conventions": {
            "protocol": "leave-one-out: each mesh queries the other N - 1; itself never counts",
            "ties": "pessimistic: at equal distance, irrelevant meshes are ranked first",
            "overall": "mean over evaluated queries (class_averaged: mean over classes)",
            "excluded": "queries whose class has no other member are left out of all averages",
            "e_measure_depth": first.e_measure_depth,
            "pr_curve": "interpolated precision at evenly spaced recall levels, mean over queries",
        },
    }


def _fail(where: str, problem: str) -> NoReturn:
    raise ValueError(f"report{where}: {problem}")


def _check_metric_table(table: object, where: str) -> None:
    if not isinstance(table, Mapping):
        _fail(where, f"expected an object of metrics, got {type(table).__name__}")
    for name in METRIC_NAMES:
        if name not in table:
            _fail(where, f"missing metric {name!r}")
        value = table[name]
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(f"{where}[{name!r}]", f"expected a number, got {value!r}")
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            _fail(f"{where}[{name!r}]", f"{value!r} is not in [0, 1]")


def validate_report(report: Mapping[str, Any]) -> None:
    """Check a loaded report.json against the schema of this module.

    Parameters
    ----------
    report : mapping
        The parsed JSON document.

    Raises
    ------
    ValueError
        Naming the first offending field, e.g. ``report['kinds']['hks']['nn']: 1.5 is not in
        [0, 1]``.
    """
    if not isinstance(report, Mapping):
        raise ValueError(f"report: expected a JSON object, got {type(report).__name__}")
    for key in ("collection", "n_meshes", "n_classes", "kinds"):
        if key not in report:
            _fail("", f"missing required field {key!r}")
    if not isinstance(report["collection"], str):
        _fail("['collection']", f"expected a string, got {report['collection']!r}")
    for key in ("n_meshes", "n_classes"):
        value = report[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            _fail(f"[{key!r}]", f"expected a non-negative integer, got {value!r}")
    kinds = report["kinds"]
    if not isinstance(kinds, Mapping) or not kinds:
        _fail("['kinds']", "expected a non-empty object keyed by descriptor kind")
    for kind, entry in kinds.items():
        where = f"['kinds'][{kind!r}]"
        _check_metric_table(entry, where)
        extra = set(entry) - set(METRIC_NAMES) - {"per_class"}
        if extra:
            _fail(where, f"unexpected fields {sorted(extra)}")
        per_class = entry.get("per_class")
        if not isinstance(per_class, Mapping):
            _fail(f"{where}['per_class']", "missing or not an object keyed by class label")
        if len(per_class) > report["n_classes"]:
            _fail(
                f"{where}['per_class']",
                f"{len(per_class)} classes, more than n_classes = {report['n_classes']}",
            )
        for label, table in per_class.items():
            _check_metric_table(table, f"{where}['per_class'][{label!r}]")


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], n_text: int = 1) -> list[str]:
    align = ["---"] * n_text + ["---:"] * (len(header) - n_text)
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _strict_best(values: Sequence[float | None]) -> int | None:
    """Index of the one largest value as printed (3 decimals), or None when no value is
    larger than every other (a tie, a single value or none): only a strict best is bold."""
    shown = [round(v, 3) if v is not None else None for v in values]
    known = [v for v in shown if v is not None]
    if len(known) < 2:
        return None
    best = max(known)
    return shown.index(best) if known.count(best) == 1 else None


def _numbers(values: Sequence[float], bold_best: bool) -> list[str]:
    best = _strict_best(values) if bold_best else None
    cells = []
    for i, v in enumerate(values):
        text = f"{v:.3f}"
        cells.append(f"**{text}**" if i == best else text)
    return cells


def render_markdown(report: Mapping[str, Any]) -> str:
    """report.md for a report dict from :func:`build_report`.

    Tables: overall metrics (rows = metrics, columns = kinds, a row's strict best in bold: none
    when the best is tied as printed), the
    class-averaged variant, mean average precision per class across kinds, and one per-class table
    of all metrics for each kind.

    Parameters
    ----------
    report : mapping
        As returned by :func:`build_report`.

    Returns
    -------
    str
        Markdown text ending with a newline.
    """
    kinds = list(report["kinds"])
    sizes: Mapping[str, int] = report.get("class_sizes", {})
    lines = [f"# Retrieval benchmark: {_cell(report['collection'])}", ""]
    summary = (
        f"{report['n_meshes']} meshes in {report['n_classes']} classes; leave-one-out retrieval"
    )
    if "n_queries" in report:
        summary += f" over {report['n_queries']} queries"
    excluded = report.get("excluded_labels") or []
    if excluded:
        shown = ", ".join(_cell(x) for x in excluded[:20]) + (", ..." if len(excluded) > 20 else "")
        n_out = report.get("n_excluded", len(excluded))
        summary += (
            f"; {n_out} {'query' if n_out == 1 else 'queries'} excluded because the class has "
            f"no other member ({shown})"
        )
    lines += [summary + ".", ""]

    header = ["metric", *kinds]
    lines += ["## Overall (mean over queries)", ""]
    rows = [
        [f"{METRIC_TITLES[m]} ({m})", *_numbers([report["kinds"][k][m] for k in kinds], True)]
        for m in METRIC_NAMES
    ]
    lines += [*_table(header, rows), ""]

    if "class_averaged" in report:
        lines += ["## Class-averaged (mean over classes)", ""]
        avg = report["class_averaged"]
        rows = [
            [f"{METRIC_TITLES[m]} ({m})", *_numbers([avg[k][m] for k in kinds], True)]
            for m in METRIC_NAMES
        ]
        lines += [*_table(header, rows), ""]

    labels = sorted({label for k in kinds for label in report["kinds"][k]["per_class"]})
    lines += ["## Per class: mean average precision", ""]
    rows = []
    for label in labels:
        values = [report["kinds"][k]["per_class"].get(label, {}).get("map") for k in kinds]
        best = _strict_best(values)
        cells = []
        for i, v in enumerate(values):
            if v is None:
                cells.append("-")
            else:
                text = f"{v:.3f}"
                cells.append(f"**{text}**" if i == best else text)
        rows.append([_cell(label), str(sizes.get(label, "")), *cells])
    lines += [*_table(["class", "size", *kinds], rows, n_text=1), ""]

    for kind in kinds:
        lines += [f"## Per class: {_cell(kind)}", ""]
        per_class = report["kinds"][kind]["per_class"]
        rows = [
            [
                _cell(label),
                str(sizes.get(label, "")),
                *_numbers([per_class[label][m] for m in METRIC_NAMES], False),
            ]
            for label in sorted(per_class)
        ]
        lines += [*_table(["class", "size", *METRIC_NAMES], rows, n_text=1), ""]

    conventions = report.get("conventions", {})
    if conventions:
        lines += ["## Conventions", ""]
        lines += [f"- {_cell(key)}: {_cell(value)}" for key, value in conventions.items()]
        lines += [""]
    lines += ["## Precision-recall", "", f"![precision-recall curves]({PNG_NAME})", ""]
    return "\n".join(lines)


def write_report(
    out_dir: str | Path,
    collection: str,
    labels: Sequence[object],
    results: Mapping[str, RetrievalMetrics],
    extras: Mapping[str, Any] | None = None,
) -> ReportPaths:
    """Write report.json, report.md and pr.png into ``out_dir`` (created if missing).

    Parameters
    ----------
    out_dir : str or Path
        Output directory; existing report files in it are replaced.
    collection : str
        Name of the benchmarked collection.
    labels : sequence of str or int, length N
        Class of each mesh.
    results : mapping of str to RetrievalMetrics
        Descriptor kind -> metrics, all computed on these labels.
    extras : mapping, optional
        More top-level fields of report.json (``blocks``: the named blocks of each kind;
        ``calibrations``: the metric each calibrated kind was ranked in; ``ablation``).

    Returns
    -------
    ReportPaths

    Raises
    ------
    ValueError
        As :func:`build_report`, or if ``out_dir`` exists and is not a directory.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {str(out)!r} exists and is not a directory; pick a folder")
    report = build_report(collection, labels, results)
    validate_report(report)
    report.update(dict(extras or {}))
    from service.retrieval.plots import pr_curve_png

    curves = {}
    for kind, r in results.items():
        recall, precision = r.pr_curve
        curves[kind] = (recall.tolist(), precision.tolist())
    png = pr_curve_png(curves)
    if not png.startswith(_PNG_SIGNATURE):
        raise ValueError("the precision-recall plot did not render as PNG")
    out.mkdir(parents=True, exist_ok=True)
    paths = ReportPaths(out / JSON_NAME, out / MARKDOWN_NAME, out / PNG_NAME)
    text = json.dumps(report, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    paths.json.write_text(text, encoding="utf-8")
    paths.markdown.write_text(render_markdown(report), encoding="utf-8")
    paths.pr_png.write_bytes(png)
    return paths
