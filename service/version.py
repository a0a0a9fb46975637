"""The installed version of phasedna, without importing the web stack (``phasedna --version``)."""

from __future__ import annotations


def package_version() -> str:
    """Installed version of the phasedna distribution ("0+unknown" from a bare checkout)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("phasedna")
    except PackageNotFoundError:
        return "0+unknown"
