"""Pictures and fields of one stored mesh: eigenfunctions with their zeros, nodal sets and
characteristic cycles, fine spectral-flow sweeps, thumbnails.

:mod:`service.render.fields` computes (arrays in, JSON-ready dicts out), :mod:`service.render.images`
draws PNGs, :mod:`service.render.tasks` is what the isolated child runs, and
:mod:`service.render.cache` keeps recent answers by (mesh, config, request).
"""
