"""The store: database engine, sessions and schema checks (db), tables (models), Alembic
migrations, the row writes (rows), one repository per aggregate (meshes, jobs, descriptors,
collections and their calibrations), the calibrated metric the store measures after every
descriptor write (calibrated_metric, pure numpy), the records and argument checks they share
(records), and :class:`service.store.storage.Storage`, the facade over them. The store imports
nothing above it: no neighbour index, queue, API, batch or command. The index is made by :mod:`service.retrieval.backends` for
a store and given to it.
"""
