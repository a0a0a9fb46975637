"""The collections of the store: which hold meshes, and their calibrated metrics.

A collection is a name meshes are uploaded to; its row in ``collection_state`` counts its meshes
and its changes (:mod:`service.store.rows`). Its calibrations, one per calibrated descriptor
kind, are read and measured by :mod:`service.store.calibrations`.
"""

from __future__ import annotations

from sqlalchemy import Engine, select

from service.store.calibrated_metric import Calibration
from service.store.calibrations import refresh_calibrations, stored_calibrations
from service.store.db import read_session
from service.store.models import CollectionState
from service.store.records import check_collection
from service.store.rows import retry_conflicts
from solver import DescriptorConfig

__all__ = ["CollectionRepository"]


class CollectionRepository:
    """The collections of the database of ``engine``, calibrated for ``config``."""

    def __init__(self, engine: Engine, config: DescriptorConfig) -> None:
        self.engine = engine
        self.config = config
        self.config_hash: str = config.config_hash

    def names(self) -> list[tuple[str, int]]:
        """Every collection that holds meshes, with its number of meshes, by name."""
        with read_session(self.engine) as s:
            rows = s.execute(
                select(CollectionState.collection, CollectionState.n_meshes)
                .where(CollectionState.n_meshes > 0)
                .order_by(CollectionState.collection)
            ).all()
        return [(str(name), int(n)) for name, n in rows]

    def calibrations(self, collection: str) -> list[Calibration]:
        """The calibration searched for each calibrated kind of ``collection`` (the identity
        where none is stored yet)."""
        check_collection(collection)
        return stored_calibrations(self.engine, self.config, self.config_hash, collection)

    def calibrate(self, collection: str) -> list[Calibration]:
        """Measure the calibrations of ``collection`` again from its stored descriptors, frozen
        ones too, and freeze them; a changed one advances the collection's ``generation``, so
        every neighbour index rebuilds under the new metric on its next query."""
        check_collection(collection)
        return retry_conflicts(
            lambda: refresh_calibrations(
                self.engine, self.config, self.config_hash, collection, force=True
            )
        )
