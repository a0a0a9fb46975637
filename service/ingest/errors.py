"""The loader's error: :class:`MeshLoadError`, a stable code from :mod:`service.error_codes`
with its HTTP status and a message that names the offending value."""

from __future__ import annotations

from service.error_codes import ERRORS, MESH_CODES

__all__ = ["ERROR_STATUS", "MeshLoadError", "check_caps", "invalid"]

#: HTTP status of each error code the loader raises (from :mod:`service.error_codes`).
ERROR_STATUS = {code: ERRORS[code].status for code in sorted(MESH_CODES)}


class MeshLoadError(ValueError):
    """An upload that cannot become a :class:`~solver.mesh.SurfaceMesh`.

    Parameters
    ----------
    code : str
        Stable machine-readable code, a key of :data:`ERROR_STATUS`.
    message : str
        What is wrong, with the offending value, and how to fix it.
    status : int, optional
        HTTP status; defaults to ``ERROR_STATUS[code]``.
    """

    def __init__(self, code: str, message: str, status: int | None = None) -> None:
        if code not in ERROR_STATUS:
            raise ValueError(
                f"unknown MeshLoadError code {code!r}; expected one of {list(ERROR_STATUS)}"
            )
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = ERROR_STATUS[code] if status is None else int(status)

    def __repr__(self) -> str:
        return f"MeshLoadError({self.code!r}, {self.message!r}, {self.status})"


def invalid(message: str) -> MeshLoadError:
    """A :class:`MeshLoadError` with code ``invalid_mesh``."""
    return MeshLoadError("invalid_mesh", message)


def check_caps(
    n_vertices: int, n_faces: int, max_vertices: int | None, max_faces: int | None, what: str
) -> None:
    """Raise ``too_large`` when ``what`` has more vertices or faces than the caps (None: no cap)."""
    if max_vertices is not None and n_vertices > max_vertices:
        raise MeshLoadError(
            "too_large",
            f"{what} has {n_vertices} vertices, more than the limit of {max_vertices}; "
            "simplify the mesh first",
        )
    if max_faces is not None and n_faces > max_faces:
        raise MeshLoadError(
            "too_large",
            f"{what} has {n_faces} faces, more than the limit of {max_faces}; "
            "simplify the mesh first",
        )
