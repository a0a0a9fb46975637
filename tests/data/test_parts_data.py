"""The labelled CAD parts of ../shared/data-parts (retrieval set (f)): every part the loader
accepts is described, the collection gets its calibrated metric from the stored descriptors, and
the benchmark ranks every labelled part."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from service.batch.indexing import index_collection
from service.error_codes import MESH_CODES
from service.retrieval.benchmark import run_benchmark
from service.settings import Settings
from service.store.calibrated_metric import FREEZE_MESHES, MIN_MESHES
from service.store.storage import Storage
from solver.blocks import kind_blocks

pytestmark = pytest.mark.slow


def test_every_accepted_part_is_described_calibrated_and_benchmarked(
    parts_dir: Path, tmp_path: Path
) -> None:
    manifest = tmp_path / "parts.csv"
    with (parts_dir / "MANIFEST.tsv").open(newline="") as fh, manifest.open("w") as out:
        w = csv.writer(out)
        w.writerow(["path", "label", "name"])
        rows = list(csv.DictReader(fh, delimiter="\t"))
        for row in rows:
            w.writerow([str(parts_dir / row["path"]), row["class_label"], row["path"]])
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'parts.db'}", workers=0)
    summary = index_collection(manifest, settings, collection="parts", workers=2, max_faces=6000)
    failed = [
        f"{f.name}: {f.code}: {f.message}" for f in summary.failed if f.code not in MESH_CODES
    ]
    assert failed == [], "accepted parts the solver could not describe:\n" + "\n".join(failed)
    assert len(summary.indexed) + len(summary.failed) == len(rows)
    assert len(summary.indexed) >= 90
    with Storage(settings) as st:
        (cal,) = st.calibrations("parts")
        assert cal.kind == "blocks" and cal.n_meshes == len(summary.indexed)
        assert cal.version >= 1 and cal.frozen == (cal.n_meshes >= FREEZE_MESHES)
        assert cal.n_meshes >= MIN_MESHES
        names = [b.name for b in kind_blocks(st.config, "blocks")]
        assert [b.name for b in cal.blocks] == names
        # every block of a genus-rich collection is measured, none is degenerate
        assert all(np.isfinite(b.scale) and b.scale > 0 and b.mean_distance > 0 for b in cal.blocks)
        result, _ = run_benchmark(st, "parts", ["shapedna", "hks", "blocks"], None)
    assert result.data.n_meshes == len(summary.indexed)
    assert len(set(result.data.labels)) == len({r["class_label"] for r in rows})
    for kind, r in result.results.items():
        assert 0.0 < r.overall["map"] <= 1.0, kind
