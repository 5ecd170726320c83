"""Output folders this library owns: a marker that says what wrote a folder, and a replacement
that never deletes anything else.

Every folder the library writes as a whole (a dataset today) holds a small JSON marker,
:data:`MARKER_FILE`, with the folder's ``kind`` and format version. ``overwrite=true`` replaces a
folder only when it is empty or its marker names the same kind, never the working directory or
one of its ancestors, and the new content is built in a hidden sibling and swapped in: a run that
fails or is interrupted leaves the old folder as it was.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> root = Path(tempfile.mkdtemp())
    >>> (root / "notes").mkdir(); _ = (root / "notes" / "todo.txt").write_text("mine")
    >>> check_replaceable(root / "notes", "dataset")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchrl_simmetric.folders.FolderError: ... holds files torchrl-simmetric did not write (todo.txt)...
    >>> write_marker(root / "data", "dataset", format_version=1)
    >>> check_replaceable(root / "data", "dataset").name  # our own dataset: may be replaced
    'data'
    >>> read_marker(root / "data")["kind"]
    'dataset'
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from torchrl_simmetric.utils import atomic_write_json

__all__ = ["MARKER_FILE", "FolderError", "check_replaceable", "read_marker", "replace_folder", "write_marker"]

#: The marker's file name, inside the folder it describes.
MARKER_FILE = ".torchrl_simmetric.json"
_LIBRARY = "torchrl_simmetric"
#: Older datasets carry no marker; their ``meta.json`` format tag says the same.
_LEGACY_TAGS = {"meta.json": ("format", "torchrl_simmetric.dataset", "dataset")}


class FolderError(FileExistsError):
    """An output folder may not be written or replaced (it holds someone else's files, is the
    working directory, or was written by another recipe)."""


def write_marker(folder: str | os.PathLike, kind: str, *, format_version: int, **fields: Any) -> None:
    """Write ``folder``'s marker (atomically): ``kind``, ``format_version`` and ``fields``."""
    atomic_write_json(
        Path(folder) / MARKER_FILE, {"library": _LIBRARY, "kind": kind, "format_version": format_version, **fields}
    )


def read_marker(folder: str | os.PathLike) -> dict[str, Any] | None:
    """``folder``'s marker, or ``None`` when it has none (or an unreadable one). A dataset from
    before markers is recognised by its ``meta.json`` format tag (``kind="dataset"``)."""
    folder = Path(folder)
    try:
        marker = json.loads((folder / MARKER_FILE).read_text())
        if isinstance(marker, dict) and marker.get("library") == _LIBRARY and isinstance(marker.get("kind"), str):
            return marker
    except (OSError, json.JSONDecodeError):
        pass
    for name, (key, value, kind) in _LEGACY_TAGS.items():
        try:
            meta = json.loads((folder / name).read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(meta, dict) and meta.get(key) == value:
            return {"library": _LIBRARY, "kind": kind, "format_version": meta.get("version"), "legacy": True}
    return None


def _is_cwd_or_ancestor(path: Path) -> bool:
    cwd = Path.cwd().resolve()
    return cwd == path or path in cwd.parents


def check_replaceable(path: str | os.PathLike, kind: str) -> Path:
    """Refuse, with the reason and the fix, to replace ``path`` by a new folder of ``kind``
    unless it does not exist, is empty, or holds this library's own ``kind`` output. Returns
    the resolved path (the one to write to).

    Raises:
        FolderError: ``path`` is the working directory or one of its ancestors, a file, another
            kind's output, or a folder with files this library did not write.
    """
    given = Path(path)
    resolved = given.expanduser().resolve()
    if _is_cwd_or_ancestor(resolved):
        raise FolderError(
            f"out_dir={given} is the working directory or one of its ancestors ({resolved}): replacing it would "
            f"delete everything in it. Write to a folder of its own, e.g. out_dir=outputs/{kind}s/<name>."
        )
    if not resolved.exists():
        return resolved
    if not resolved.is_dir():
        raise FolderError(f"out_dir={given} is a file, not a folder: choose another out_dir (nothing was changed).")
    entries = sorted(p.name for p in resolved.iterdir())
    if not entries:
        return resolved
    marker = read_marker(resolved)
    if marker is None:
        shown = ", ".join(entries[:3]) + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")
        raise FolderError(
            f"out_dir={given} holds files torchrl-simmetric did not write ({shown}): overwrite=true replaces only "
            f"an empty folder or this library's own {kind}. Choose another out_dir, or move those files yourself."
        )
    if marker["kind"] != kind:
        raise FolderError(
            f"out_dir={given} holds a torchrl-simmetric {marker['kind']}, not a {kind}: overwrite=true replaces "
            f"only a {kind}. Choose another out_dir."
        )
    return resolved


def replace_folder(new: str | os.PathLike, dest: str | os.PathLike) -> None:
    """Move the finished folder ``new`` to ``dest``, replacing what is there (checked by
    :func:`check_replaceable` first). The old folder is renamed aside, the new one renamed in,
    then the old one deleted: at no moment is neither complete on disk, and if the second rename
    fails the old folder is put back."""
    new, dest = Path(new), Path(dest)
    if not dest.exists():
        os.replace(new, dest)
        return
    aside = dest.with_name(f".{dest.name}.replaced-{os.getpid()}")
    shutil.rmtree(aside, ignore_errors=True)
    os.replace(dest, aside)
    try:
        os.replace(new, dest)
    except BaseException:
        os.replace(aside, dest)
        raise
    shutil.rmtree(aside, ignore_errors=True)
