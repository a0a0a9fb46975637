"""HTTP routes of the phasedna API, one thin module per resource; shared pieces in ``deps``.

The package itself imports nothing, so that :mod:`service.api.isolated` (imported by the query
computation's child processes) stays light; :func:`service.app.create_app` includes the routers.
"""
