"""The one cyclic colour map of phases, shared by the PNG pictures and the page's 3D view.

The table is ``service/static/phase-colours.json`` (shipped with the page, which samples it as a
texture): 256 RGB colours of matplotlib's perceptually uniform cyclic ``twilight_shifted`` map
(phase 0 light, ±pi dark), entry i for the phase ``-pi + 2 pi i / 256``; the pictures build
their matplotlib colour map from the same file, so a phase has one colour everywhere.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np

#: The table's file, served at ``/static/phase-colours.json``.
PHASE_COLOURS_FILE = Path(__file__).resolve().parents[1] / "static" / "phase-colours.json"


@cache
def phase_colours() -> np.ndarray:
    """(256, 3) float64 RGB in [0, 1]: the colour of the phase ``-pi + 2 pi i / 256``."""
    table = json.loads(PHASE_COLOURS_FILE.read_text())
    return np.asarray(table["rgb"], dtype=np.float64) / 255.0


def phase_colormap() -> object:
    """The table as a cyclic matplotlib colour map (use it over ``Normalize(-pi, pi)``)."""
    from matplotlib.colors import ListedColormap

    return ListedColormap(phase_colours(), name="phasedna-phase")
