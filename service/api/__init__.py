"""HTTP routes of the phasedna API, one thin module per resource; shared pieces in ``deps``.

The package itself imports nothing, so that importing one of its modules (as
:mod:`service.api.child_problems`, the problem codes of the computing children) stays light;
:func:`service.app.create_app` includes the routers.
"""
