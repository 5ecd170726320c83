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

import glob
import hashlib
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from torchrl_simmetric.utils import atomic_write_json, cpu_description
from torchrl_simmetric.version import __version__

__all__ = [
    "EXTENDING",
    "MARKER_FILE",
    "FolderError",
    "check_progress",
    "check_replaceable",
    "check_resume",
    "finished_summary",
    "open_run_folder",
    "read_marker",
    "record_progress",
    "recover_replaced",
    "replace_folder",
    "run_settings",
    "settings_hash",
    "stamp_summary",
    "write_marker",
]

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


def record_progress(run_dir: str | os.PathLike, key: str, value: int) -> None:
    """Record in ``run_dir``'s run marker that the run has checkpointed ``value`` of its setting
    ``key`` (e.g. ``total_steps``: 5000 env steps done): a resume that asks for less is then
    refused before anything is written (:func:`check_progress`). Nothing happens in a folder that
    holds no run marker (a loop run outside a recipe)."""
    marker = read_marker(run_dir)
    if marker is None or "settings" not in marker:
        return
    atomic_write_json(Path(run_dir) / MARKER_FILE, {**marker, "done": {**marker.get("done", {}), key: int(value)}})


def _is_cwd_or_ancestor(path: Path) -> bool:
    cwd = Path.cwd().resolve()
    return cwd == path or path in cwd.parents


def check_replaceable(path: str | os.PathLike, kind: str, expected: set[str] | None = None) -> Path:
    """Refuse, with the reason and the fix, to replace ``path`` by a new folder of ``kind``
    unless it does not exist, is empty, or holds this library's own ``kind`` output. Returns
    the resolved path (the one to write to).

    ``expected``: the names a folder of ``kind`` holds; any other entry (a user's notes added
    to a dataset folder) is refused too.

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
    extra = sorted(set(entries) - ({MARKER_FILE} | set(expected))) if expected is not None else []
    if extra:
        raise FolderError(
            f"out_dir={given} holds a {kind} of this library and files it did not write ({', '.join(extra[:3])}): "
            "overwrite=true would delete them. Move them out, or choose another out_dir."
        )
    return resolved


def _aside(dest: Path) -> str:
    """The name :func:`replace_folder` gives the old folder while it swaps the new one in."""
    return f".{dest.name}.replaced-"


def recover_replaced(dest: str | os.PathLike) -> None:
    """Finish a :func:`replace_folder` that a crash cut short: if ``dest`` is missing but its old
    copy is still aside (killed between the two renames), the old copy is put back; old copies
    beside a complete ``dest`` of this library's (killed before the old one was deleted) are
    deleted. Asides beside a ``dest`` this library did not write are left alone and named. One
    writer per ``dest`` at a time is assumed (two collections into one folder race anyway)."""
    dest = Path(dest)
    if not dest.parent.is_dir():
        return
    asides = []
    for path in dest.parent.glob(glob.escape(_aside(dest)) + "*"):
        try:
            asides.append((path.stat().st_mtime, path))
        except FileNotFoundError:  # another process finished its swap meanwhile
            continue
    asides = [path for _, path in sorted(asides)]
    if asides and not dest.exists():
        restored = asides.pop()  # the newest: the folder that was there last
        os.replace(restored, dest)
        print(f"{dest}: put back the folder an interrupted replacement had moved aside ({restored.name})", flush=True)
    if not asides:
        return
    if read_marker(dest) is None:
        names = ", ".join(p.name for p in asides)
        print(
            f"{dest} is not this library's output, so the copies an interrupted replacement left beside it are kept: "
            f"{names} (move or delete them yourself)",
            flush=True,
        )
        return
    for stale in asides:
        shutil.rmtree(stale, ignore_errors=True)


def replace_folder(new: str | os.PathLike, dest: str | os.PathLike) -> None:
    """Move the finished folder ``new`` to ``dest``, replacing what is there (checked by
    :func:`check_replaceable` first). The old folder is renamed aside, the new one renamed in,
    then the old one deleted: at no moment is neither complete on disk; if the second rename
    fails the old folder is put back; if the process is killed between the renames,
    :func:`recover_replaced` puts it back (a collection calls it before checking its folder)."""
    new, dest = Path(new), Path(dest)
    if not dest.exists():
        os.replace(new, dest)
        return
    aside = dest.with_name(f"{_aside(dest)}{os.getpid()}")
    shutil.rmtree(aside, ignore_errors=True)
    os.replace(dest, aside)
    try:
        os.replace(new, dest)
    except BaseException:
        os.replace(aside, dest)
        raise
    shutil.rmtree(aside, ignore_errors=True)


# ---------------------------------------------------------------------------- run folders
#: The run-folder marker's format version (recipes' out_dir).
RUN_FORMAT = 1
#: Settings that only extend or observe a run: they may differ when it resumes (a key, or a
#: group whose every key is such a setting).
EXTENDING = (
    "out_dir",
    "resume",
    "progress",
    "logger",
    "log_every",
    "checkpoint_every",
    "device",
    "analysis",
    "total_steps",
    "single_step.steps",
    "multi_step.steps",
    "eval",
    "seeds",
    "inits",
    "n_jobs",
    "launcher",
    # reproduce's pretraining overrides: its pretraining folder compares the settings they
    # compose to, so other strings that compose the same run are not refused for their spelling.
    "pretrain_overrides",
)


#: Settings that name a folder: compared as absolute paths (``outputs/r`` and ``./outputs/r`` agree).
PATH_SETTINGS = ("dataset", "encoder_path", "single_step.from_run")
#: Results-deciding settings added in a later version, with the value every run made before
#: them had: a resume compares a run that does not record one with this value.
ADDED_SETTINGS = {
    "env.distractors": 0,
    "env.distractor_noise": 0.0,
    "autoencoder.steps": 0,
    "autoencoder.lr": 1e-3,
    "multi_step.autocast": None,  # phi's stage ran under the run's autocast
}


def _flatten(config: Mapping, prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def run_settings(config: Mapping, extending: tuple[str, ...] = EXTENDING) -> dict[str, Any]:
    """The settings of a recipe's resolved ``config`` that decide its results: every key,
    flattened (``"multi_step.gamma"``), but those in ``extending`` (or under one of them)."""
    return {
        key: os.path.abspath(value) if key in PATH_SETTINGS and isinstance(value, str) else value
        for key, value in sorted(_flatten(config).items())
        if not any(key == e or key.startswith(e + ".") for e in extending)
    }


def settings_hash(settings: Mapping) -> str:
    """A short SHA-256 of ``settings`` (:func:`run_settings`), independent of key order."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _recorded_settings(run_dir: Path) -> tuple[str | None, dict | None]:
    """The kind and settings a run folder records: its marker's, or (a run written before
    markers) those of its ``config.yaml``, its kind told by the keys only one recipe has."""
    marker = read_marker(run_dir)
    if marker is not None:  # a dataset's marker records no settings: its kind alone refuses a resume
        return marker["kind"], marker.get("settings")
    config_path = run_dir / "config.yaml"
    if not config_path.exists():
        return None, None
    import yaml  # a dependency of hydra-core; only needed for runs written before markers

    config = yaml.safe_load(config_path.read_text()) or {}
    kind = next((k for key, k in _KIND_KEYS if key in config), None)
    return kind, run_settings(config)


#: A key only one recipe's own config file has (no preset sets it), and that recipe's kind.
_KIND_KEYS = (("pretrain_overrides", "reproduce"), ("encoder_path", "dqn_her"), ("analysis", "pretrain"))


def check_resume(run_dir: str | os.PathLike, kind: str, settings: Mapping) -> None:
    """Refuse to resume ``run_dir`` as a ``kind`` run with ``settings`` unless it holds a run of
    that kind whose recorded settings are the same (:data:`EXTENDING` ones aside), naming each
    key that differs with both values. Keys that only one side records (settings added in a
    later version, whose defaults keep the earlier behaviour) are not compared, but those of
    :data:`ADDED_SETTINGS`, which are compared with the value they stand for."""
    run_dir = Path(run_dir)
    recorded_kind, recorded = _recorded_settings(run_dir)
    if recorded_kind is None and run_dir.is_dir() and any(run_dir.iterdir()):
        shown = ", ".join(sorted(p.name for p in run_dir.iterdir())[:3])
        raise FolderError(
            f"resume=true, but {run_dir} holds files that are not a torchrl-simmetric run ({shown}): check out_dir "
            "(nothing was changed there)."
        )
    if recorded_kind is not None and recorded_kind != kind:
        raise FolderError(
            f"resume=true, but {run_dir} holds a {recorded_kind} run, not a {kind} run: check out_dir "
            "(nothing was changed there)."
        )
    if recorded is None:
        return
    # A key only one side has is a setting added (or dropped) since the run was made: its default
    # keeps the old behaviour, so only the keys both record are compared, and a known added one
    # (ADDED_SETTINGS) with the value runs had before it.
    recorded = {**{k: v for k, v in ADDED_SETTINGS.items() if k in settings}, **recorded}
    keys = sorted(set(recorded) & set(settings))
    missing = object()
    differ = [k for k in keys if recorded.get(k, missing) != settings.get(k, missing)]
    if differ:

        def shown(value):
            return "(unset)" if value is missing else repr(value)

        lines = [
            f"  {k}: {shown(recorded.get(k, missing))} there, {shown(settings.get(k, missing))} now" for k in differ
        ]
        raise FolderError(
            f"resume=true, but {run_dir} was run with other settings that change its results:\n"
            + "\n".join(lines[:12])
            + ("\n  ..." if len(lines) > 12 else "")
            + "\nResume with the recorded settings, or start a new run in another out_dir (nothing was changed there)."
        )


def check_progress(run_dir: str | os.PathLike, config: Mapping) -> None:
    """Refuse to resume ``run_dir`` with a resolved ``config`` that asks for fewer steps than its
    checkpoints hold (the marker's ``done``, :func:`record_progress`), naming both."""
    flat = _flatten(config)
    done = (read_marker(run_dir) or {}).get("done", {})
    short = [(k, v) for k, v in done.items() if isinstance(flat.get(k), int) and flat[k] < v]
    if short:
        raise FolderError(
            f"resume=true, but {run_dir} holds a run that has done "
            + ", ".join(f"{k}={v}" for k, v in short)
            + ": resume with "
            + ", ".join(f"{k} >= {v}" for k, v in short)
            + " (more steps extend a run; fewer cannot undo them), or start a new run in another out_dir "
            "(nothing was changed there)."
        )


def open_run_folder(run_dir: str | os.PathLike, kind: str, config: Mapping, *, resume: bool) -> Path:
    """Check, then claim ``run_dir`` for a ``kind`` recipe run with the resolved ``config``:
    a new run needs an absent or empty folder; ``resume`` needs a run of the same kind with the
    same results-deciding settings (:func:`check_resume`). Only when every check has passed is
    the marker written (kind, format, :func:`settings_hash`, the settings) and a previous
    ``summary.json`` moved aside to ``summary.previous.json`` (the run is unfinished until it
    writes a new one, :func:`stamp_summary`)."""
    run_dir = Path(run_dir)
    settings = run_settings(config)
    if run_dir.exists() and not run_dir.is_dir():
        raise FolderError(f"out_dir={run_dir} is a file: choose a folder.")
    holds = run_dir.exists() and any(run_dir.iterdir())
    if holds and not resume:
        raise FolderError(f"{run_dir} already holds a run: pass resume=true to continue it, or another out_dir.")
    done = {}
    if holds:
        check_resume(run_dir, kind, settings)
        check_progress(run_dir, config)
        done = (read_marker(run_dir) or {}).get("done", {})  # what its checkpoints hold (record_progress)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_marker(
        run_dir,
        kind,
        format_version=RUN_FORMAT,
        settings_hash=settings_hash(settings),
        settings=settings,
        **({"done": done} if done else {}),
    )
    summary = run_dir / "summary.json"
    if summary.exists():
        os.replace(summary, run_dir / "summary.previous.json")
    return run_dir


def stamp_summary(run_dir: str | os.PathLike, summary: Mapping) -> dict:
    """``summary`` with the run's settings hash, the library's version, the CPU
    (:func:`~torchrl_simmetric.utils.cpu_description`) and the number of CPU threads torch used,
    to be written last: a folder is finished when its summary carries the hash its marker records
    (:func:`finished_summary`). A run repeats its numbers from its seed at the same thread count
    and CPU; another count changes the order of float reductions and so the numbers, and another
    CPU may select kernels that round differently."""
    marker = read_marker(run_dir) or {}
    return {
        **summary,
        "settings_hash": marker.get("settings_hash"),
        "version": __version__,
        "cpu": cpu_description(),
        "threads": torch.get_num_threads(),
    }


#: Keys a finished run's recorded config may differ in and still count as the same run.
_SAME_RUN_IGNORES = ("out_dir", "resume", "progress")


def finished_summary(run_dir: str | os.PathLike, kind: str, config: Mapping) -> dict | None:
    """The summary of a finished ``kind`` run in ``run_dir`` made with ``config``, or ``None``
    if it is not finished (no summary; a summary that does not carry the settings hash its
    marker records, i.e. stale or from an interrupted resume; or one written for another
    config, e.g. fewer steps). Raises :class:`FolderError` if the folder holds another kind of
    run or one with other results-deciding settings (:func:`check_resume`)."""
    run_dir = Path(run_dir)
    settings = run_settings(config)
    if (run_dir / "summary.json").exists() or read_marker(run_dir) is not None:
        check_resume(run_dir, kind, settings)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    marker = read_marker(run_dir) or {}
    recorded = marker.get("settings_hash")
    if recorded is None or summary.get("settings_hash") != recorded or recorded != settings_hash(settings):
        return None
    same = run_settings(summary.get("config") or {}, _SAME_RUN_IGNORES) == run_settings(config, _SAME_RUN_IGNORES)
    return summary if same else None
