"""The store: database engine, sessions and schema checks (db), tables (models), Alembic
migrations, the row writes (rows), and :class:`service.store.storage.Storage`, the one owner of
meshes, descriptors, spectra, collections and configs rows. Nothing here imports
:mod:`service.jobs`; the job queue calls :mod:`service.store.rows` for the rows it touches.
"""
