"""The store: database engine, sessions and schema checks (db), tables (models), Alembic
migrations, the row writes (rows), one repository per aggregate (meshes, jobs, descriptors,
collections and their calibrations), the records and argument checks they share (records), and
:class:`service.store.storage.Storage`, the facade over them. The store imports nothing above
it but the calibrated metric (:mod:`service.retrieval.calibration`, pure numpy): no neighbour
index, queue, API, batch or command. The index is made by :mod:`service.retrieval.backends` for
a store and given to it.
"""
