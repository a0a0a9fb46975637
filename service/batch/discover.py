"""Which files a batch indexes: a folder (recursively) or a CSV manifest ``path,label[,name]``,
with class labels from the parent folder, a label file or the manifest."""

import csv
from dataclasses import dataclass
from pathlib import Path

# Environment of local worker processes (the job worker's computing process uses the same): one
# thread per BLAS / OpenMP runtime, since the parallelism comes from the processes.

#: File name endings picked up when indexing a folder (case-insensitive).
MESH_SUFFIXES = [".obj", ".ply", ".stl", ".off", ".mesh", ".msh", ".vtk"]

#: Longest mesh name stored (``meshes.name``); longer relative paths keep their tail.
_NAME_LEN = 255


class IndexingError(ValueError):
    """A batch that cannot start: missing path, malformed manifest or label file."""


# -- discovery ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class IndexItem:
    """One file to index.

    Attributes
    ----------
    path : Path
        The file.
    name : str
        Display name stored with the mesh: the path relative to the indexed folder (or as written
        in the manifest), ``/``-separated.
    label : str or None
        Class label.
    """

    path: Path
    name: str
    label: str | None


def _short_name(name: str) -> str:
    return name if len(name) <= _NAME_LEN else "..." + name[-(_NAME_LEN - 3) :]


def _clean_label(value: str | None) -> str | None:
    if value is None:
        return None
    value = value.strip()
    return value or None


def _read_csv_rows(path: Path, what: str) -> list[list[str]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise IndexingError(f"cannot read the {what} {path}: {exc}") from exc
    rows = [
        [cell.strip() for cell in row]
        for row in csv.reader(text.splitlines())
        if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")
    ]
    if rows and rows[0] and rows[0][0].lower() == "path":
        rows = rows[1:]  # header
    return rows


def _manifest(path: Path) -> list[IndexItem]:
    base = path.parent
    items = []
    for n, row in enumerate(_read_csv_rows(path, "manifest"), start=1):
        if len(row) < 2 or len(row) > 3 or not row[0]:
            raise IndexingError(
                f"{path}: row {n} {row!r} is not 'path,label[,name]'; fix the manifest "
                "(leave the label empty for an unlabelled mesh)"
            )
        file = Path(row[0])
        name = row[2] if len(row) == 3 and row[2] else file.as_posix()
        items.append(
            IndexItem(
                file if file.is_absolute() else base / file, _short_name(name), _clean_label(row[1])
            )
        )
    return items


def _label_file(path: Path) -> dict[Path, str | None]:
    base = path.parent
    labels: dict[Path, str | None] = {}
    for n, row in enumerate(_read_csv_rows(path, "label file"), start=1):
        if len(row) < 2 or not row[0]:
            raise IndexingError(f"{path}: row {n} {row!r} is not 'path,label'; fix the label file")
        file = Path(row[0])
        labels[(file if file.is_absolute() else base / file).resolve()] = _clean_label(row[1])
    return labels


def discover(source: str | Path, labels: str | None = None) -> list[IndexItem]:
    """The mesh files of a folder (recursive) or of a CSV manifest, with their labels.

    Parameters
    ----------
    source : str or Path
        A folder: every file ending in one of :data:`MESH_SUFFIXES` below it, sorted by relative
        path (hidden files and folders are ignored). Or a ``.csv`` manifest with rows
        ``path,label[,name]`` (optional header row ``path,label,...``; relative paths are relative
        to the manifest's folder; an empty label means unlabelled).
    labels : {"dirname", "none"} or path of a CSV, optional
        For a folder: ``"dirname"`` (default) labels each file with the name of the folder that
        contains it (files directly in ``source`` stay unlabelled); ``"none"`` leaves files unlabelled; a CSV file of ``path,label`` rows (paths
        relative to the CSV's folder) labels the files it lists, the others stay unlabelled.
        For a manifest the labels come from the manifest and only ``None`` is accepted.

    Returns
    -------
    list of IndexItem

    Raises
    ------
    IndexingError
        If ``source`` does not exist, is neither a folder nor a CSV file, or a CSV is malformed.
    """
    src = Path(source)
    if not src.exists():
        raise IndexingError(f"{src} does not exist; give a folder of meshes or a CSV manifest")
    if src.is_file():
        if src.suffix.lower() != ".csv":
            raise IndexingError(
                f"{src} is a file but not a .csv manifest; give a folder of meshes or a CSV "
                "with rows path,label[,name]"
            )
        if labels not in (None, "csv"):
            raise IndexingError(
                f"--labels {labels} cannot be combined with a manifest: its labels come from "
                "the manifest's second column"
            )
        return _manifest(src)
    mode = "dirname" if labels is None else labels
    table: dict[Path, str | None] | None = None
    if mode not in ("dirname", "none"):
        table = _label_file(Path(mode))
    files = sorted(
        (
            p
            for p in src.rglob("*")
            if p.suffix.lower() in MESH_SUFFIXES
            and p.is_file()
            and not any(part.startswith(".") for part in p.relative_to(src).parts)
        ),
        key=lambda p: p.relative_to(src).as_posix(),
    )
    items = []
    for p in files:
        if table is not None:
            label = table.get(p.resolve())
        elif mode == "dirname":
            label = _clean_label(p.parent.name) if p.parent != src else None
        else:
            label = None
        items.append(IndexItem(p, _short_name(p.relative_to(src).as_posix()), label))
    return items
