"""The store: database engine and sessions (db), tables (models), Alembic migrations, and
:class:`service.store.storage.Storage`, the one owner of meshes, descriptors, spectra, collections
and configs rows.
"""
