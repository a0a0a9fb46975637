"""Response models of the picture endpoints (documented in openapi.yaml; the bodies are the
JSON the render child produces)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CutOut(_Model):
    """A homology generator as a path of vertex indices."""

    vertices: list[int]
    closed: bool = Field(description="A closed loop (True) or a boundary-to-boundary arc.")
    component: int | None = Field(None, description="The connected component it lies on.")


class ZerosOut(_Model):
    """Isolated zeros of a complex eigenfunction (paper §4.4)."""

    index: int | None = Field(None, description="Eigenfunction index (0-based).")
    phases: list[float] | None = Field(None, description="Phase per generator (radians).")
    eigenvalue: float | None = None
    points: list[list[float]] = Field(description="Position of each zero (mesh coordinates).")
    faces: list[int] = Field(description="Face containing each zero.")
    indices: list[int] = Field(description="Index of each zero: +1 or -1.")
    index_sum: int = Field(description="0 on a closed surface, the boundary winding otherwise.")
    n_zeros: int


class EigenfunctionOut(_Model):
    """A complex eigenfunction of the bundle Laplacian at one phase vector."""

    index: int
    phases: list[float] = Field(description="Phase across each generator, shortest first.")
    eigenvalue: float
    n_vertices: int
    real: list[float]
    imag: list[float]
    modulus: list[float]
    phase: list[float] = Field(description="arg f per vertex, in (-π, π].")
    zeros: ZerosOut
    cuts: list[CutOut]
    n_components: int | None = Field(None, description="Connected components of the mesh.")
    zero_modes: int | None = Field(
        None,
        description="How many of the lowest eigenvalues vanish at these phases: one per "
        "component on which the bundle is trivial (eigenfunctions 0 .. zero_modes - 1 are "
        "constants on their components, and any mix of them is one).",
    )


class CurveOut(_Model):
    """A polyline of a zero set."""

    points: list[list[float]]
    closed: bool


class CycleOut(_Model):
    """Zero set of the first eigenfunction of one real bundle (paper §4.5)."""

    component: int | None = Field(None, description="The connected component it lies on.")
    phases: list[float] = Field(description="0 or π per generator.")
    homology_class: list[int] = Field(description="The Z_2 class in the basis of the cuts.")
    parity: list[int] = Field(description="Measured intersection parity with each cut.")
    eigenvalue: float
    length: float
    curves: list[CurveOut]


class NodalComponentOut(_Model):
    """A connected component that has homology generators."""

    component: int
    n_vertices: int
    area: float
    generators: list[int] = Field(description="Indices of its generators among the mesh's.")
    skipped: str | None = Field(
        None, description="Why its cycles were not computed (too many generators), or null."
    )


class NodalOut(_Model):
    """Characteristic cycles: one per homology generator, computed on each connected component
    that has generators (largest first), shortest first within a component."""

    n_generators: int
    n_components: int | None = None
    components: list[NodalComponentOut] = Field(default_factory=list)
    cycles: list[CycleOut]


class GeometryOut(_Model):
    """A triangle mesh as flat arrays (a solid: its boundary surface)."""

    kind: str = Field(description="'surface' or 'solid'.")
    n_vertices: int
    n_faces: int
    vertices: list[float] = Field(description="x, y, z of each vertex, concatenated.")
    faces: list[int] = Field(description="Three vertex indices per triangle, concatenated.")
