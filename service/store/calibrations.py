"""Stored calibrations (table ``calibrations``, migration 0006): read, measure, write.

A calibration (:class:`service.store.calibrated_metric.Calibration`) is measured on the raw stored
descriptors of one (collection, kind, config hash). :func:`refresh_calibrations` measures every
calibrated kind of a collection again unless its stored calibration is frozen (``force``: also
then, as ``phasedna calibrate`` does); a calibration whose scales changed is written with the
next version and advances the collection's ``generation``, so every process's neighbour index
(exact matrices, their snapshots, hnswlib / faiss graphs) rebuilds its vectors under the new
metric on its next query, and pgvector's embeddings of the space are rewritten in the same
transaction (:func:`service.store.embeddings.rescale_space`).

The store calls it after every write of descriptors while the collection is below
:data:`service.store.calibrated_metric.FREEZE_MESHES` meshes (one measurement over at most that many
rows); from then on the calibration stays as it is.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, insert, select, update

from service.settings import load_config
from service.store.calibrated_metric import (
    FREEZE_MESHES,
    MIN_MESHES,
    SAMPLE_ROWS,
    Calibration,
    even_sample,
    identity,
    measure,
)
from service.store.db import write_engine
from service.store.embeddings import rescale_space
from service.store.models import (
    CalibrationRow,
    CollectionState,
    DescriptorConfigRow,
    DescriptorRow,
    utcnow,
)
from service.store.rows import retry_conflicts
from solver.blocks import CALIBRATED_KINDS, kind_blocks

__all__ = [
    "calibration_of",
    "read_calibration",
    "refresh_after_write",
    "refresh_calibrations",
    "stored_calibrations",
]


def read_calibration(
    conn: Connection, collection: str, kind: str, config_hash: str
) -> Calibration | None:
    """The stored calibration of (collection, kind, config hash), or None."""
    row = conn.execute(
        select(CalibrationRow.data).where(
            CalibrationRow.collection == collection,
            CalibrationRow.kind == kind,
            CalibrationRow.config_hash == config_hash,
        )
    ).scalar_one_or_none()
    return None if row is None else Calibration.from_json(json.loads(row))


def calibration_of(
    conn: Connection, config: Any, config_hash: str, collection: str, kind: str
) -> Calibration:
    """The calibration searched for (collection, kind): the stored one, else the identity."""
    got = read_calibration(conn, collection, kind, config_hash)
    return (
        got
        if got is not None
        else identity(collection, kind, config_hash, kind_blocks(config, kind))
    )


def stored_calibrations(
    engine: Engine, config: Any, config_hash: str, collection: str
) -> list[Calibration]:
    """The calibration of every calibrated kind of ``config`` in ``collection`` (identity where
    none is stored)."""
    with engine.connect() as conn:
        return [
            calibration_of(conn, config, config_hash, collection, kind)
            for kind in CALIBRATED_KINDS
            if kind in config.kinds
        ]


def _raw_vectors(
    conn: Connection, collection: str, kind: str, config_hash: str
) -> tuple[np.ndarray, int] | None:
    """An even sample of the raw stored vectors of (collection, kind, config hash) and how many
    there are; None when there are none."""
    rows = conn.execute(
        select(DescriptorRow.dim, DescriptorRow.vector)
        .where(
            DescriptorRow.collection == collection,
            DescriptorRow.kind == kind,
            DescriptorRow.config_hash == config_hash,
        )
        .order_by(DescriptorRow.mesh_id)
    ).all()
    if not rows:
        return None
    pick = even_sample(len(rows), SAMPLE_ROWS)
    return np.stack([np.frombuffer(bytes(rows[int(i)][1]), "<f4") for i in pick]), len(rows)


def refresh_calibrations(
    engine: Engine, config: Any, config_hash: str, collection: str, *, force: bool = False
) -> list[Calibration]:
    """Measure the calibrated kinds of ``collection`` again (frozen ones only with ``force``)
    and store those that changed; returns the calibration of every calibrated kind."""
    out = []
    with write_engine(engine).begin() as conn:
        changed = False
        for kind in CALIBRATED_KINDS:
            if kind not in config.kinds:
                continue
            blocks = kind_blocks(config, kind)
            old = read_calibration(conn, collection, kind, config_hash)
            if old is not None and old.frozen and not force:
                out.append(old)
                continue
            got = _raw_vectors(conn, collection, kind, config_hash)
            if got is None:  # no descriptors of this kind
                out.append(old or identity(collection, kind, config_hash, blocks))
                continue
            x, n = got
            if old is None and n < MIN_MESHES:
                out.append(identity(collection, kind, config_hash, blocks))
                continue
            version = (old.version if old is not None else 0) + 1
            new = measure(
                collection,
                kind,
                config_hash,
                blocks,
                x,
                version,
                frozen=True if force else n >= FREEZE_MESHES,
            )
            new = Calibration(
                new.collection,
                new.kind,
                new.config_hash,
                new.version,
                n,
                new.frozen,
                new.method,
                new.blocks,
            )
            same = old is not None and np.array_equal(old.scales(), new.scales())
            if same and old is not None and old.frozen == new.frozen:
                out.append(old)
                continue
            _write(conn, new, new=old is None)
            if not same:
                rescale_space(conn, collection, kind, config_hash, new.scales())
                changed = True
            out.append(new)
        if changed:
            conn.execute(
                update(CollectionState)
                .where(CollectionState.collection == collection)
                .values(generation=CollectionState.generation + 1, updated_at=utcnow())
            )
    return out


def refresh_after_write(
    engine: Engine, config_hash: str, collection: str, config: Any | None = None
) -> None:
    """After descriptors of ``collection`` were written: measure its calibrations again while
    they are not frozen (a few small reads once they are). ``config``: the configuration of
    ``config_hash`` if the caller has it (else read from ``descriptor_configs``)."""
    if config is None:
        with engine.connect() as conn:
            text = conn.execute(
                select(DescriptorConfigRow.config_json).where(
                    DescriptorConfigRow.config_hash == config_hash
                )
            ).scalar_one_or_none()
        if text is None:
            return
        config = load_config(text)
    with engine.connect() as conn:
        frozen = [
            c is not None and c.frozen
            for c in (
                read_calibration(conn, collection, kind, config_hash)
                for kind in CALIBRATED_KINDS
                if kind in config.kinds
            )
        ]
    if not all(frozen):
        retry_conflicts(lambda: refresh_calibrations(engine, config, config_hash, collection))


def _write(conn: Connection, cal: Calibration, *, new: bool) -> None:
    values = {
        "version": cal.version,
        "n_meshes": cal.n_meshes,
        "frozen": cal.frozen,
        "method": cal.method,
        "data": json.dumps(cal.to_json()),
        "updated_at": utcnow(),
    }
    if new:
        conn.execute(
            insert(CalibrationRow).values(
                collection=cal.collection,
                kind=cal.kind,
                config_hash=cal.config_hash,
                created_at=utcnow(),
                **values,
            )
        )
    else:
        conn.execute(
            update(CalibrationRow)
            .where(
                CalibrationRow.collection == cal.collection,
                CalibrationRow.kind == cal.kind,
                CalibrationRow.config_hash == cal.config_hash,
            )
            .values(**values)
        )
