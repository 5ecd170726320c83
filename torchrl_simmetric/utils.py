"""Small shared helpers: atomic file writes, torch files that carry a content hash, and the name
of the CPU a record was measured on."""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
from pathlib import Path

import torch

__all__ = [
    "ArtifactError",
    "check_int",
    "cpu_description",
    "cpu_model",
    "atomic_save",
    "atomic_write_json",
    "atomic_write_text",
    "load_checked",
    "save_checked",
]


class ArtifactError(RuntimeError):
    """A saved encoder or checkpoint is corrupt, truncated or not this library's."""


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to a temporary file, flush it to disk, then rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: str | os.PathLike, payload) -> None:
    atomic_write_text(path, json.dumps(payload, indent=2))


def atomic_save(obj, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file, then rename: a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_checked(payload, path: str | os.PathLike, *, format: str) -> None:
    """Save ``payload`` with ``torch.save`` inside a wrapper that records its SHA-256 and
    ``format``, atomically: :func:`load_checked` refuses the file if one byte of it changed."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    atomic_save({"format": format, "sha256": hashlib.sha256(data).hexdigest(), "payload": data}, path)


def load_checked(path: str | os.PathLike, *, formats: tuple[str, ...], recreate: str):
    """The payload :func:`save_checked` wrote at ``path``, after checking its hash, and the
    format it was saved as: ``(payload, format)``. A file saved without the wrapper (an older
    release) comes back as it is, with format ``None``.

    Raises:
        ArtifactError: the file cannot be read, fails its hash, or has a format not in
            ``formats``; the message names the file and ``recreate`` (the command that makes it again).
    """
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # corrupt bytes surface as many exception types
        raise ArtifactError(
            f"{path} is corrupt or truncated ({type(err).__name__}: {str(err)[:120]}); recreate it: {recreate}"
        ) from None
    if not (isinstance(blob, dict) and "sha256" in blob and "payload" in blob):
        return blob, None  # written before files carried a hash: the caller checks what it holds
    data = blob["payload"]
    if not isinstance(data, bytes) or hashlib.sha256(data).hexdigest() != blob["sha256"]:
        raise ArtifactError(
            f"{path} fails its content check (the file changed since it was written); recreate it: {recreate}"
        )
    if blob.get("format") not in formats:
        raise ArtifactError(
            f"{path} holds format {blob.get('format')!r}, this version reads {list(formats)}: recreate it: {recreate}"
        )
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as err:
        raise ArtifactError(f"{path} is corrupt ({type(err).__name__}); recreate it: {recreate}") from None
    return payload, blob["format"]


def check_int(name: str, value, *, minimum: int) -> None:
    """Refuse a setting that is not an integer >= ``minimum``, naming it."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}.")


def cpu_model() -> str:
    """The CPU's model name: the first ``model name`` line of /proc/cpuinfo, else
    :func:`platform.processor`, else ``"unknown"``."""
    return _cpuinfo_line("model name") or platform.processor() or "unknown"


#: The instruction sets that decide this library's speed on a CPU (and, through the kernels
#: they select, the float round-off of its results).
CPU_FEATURES = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def cpu_description() -> str:
    """The CPU a record was measured on, e.g. ``"AMD EPYC (2 cores; avx2 avx512f avx512_bf16)"``:
    its model name, the cores this process may use and which of :data:`CPU_FEATURES` it has. Run
    summaries and benchmark records carry it, since every time (and, through float round-off,
    every result) depends on the machine; two CPUs may share a model name but not these flags."""
    flags = set((_cpuinfo_line("flags") or "").split())
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    features = " ".join(f for f in CPU_FEATURES if f in flags) or "flags unknown"
    return f"{cpu_model()} ({cores} cores; {features})"


def _cpuinfo_line(key: str) -> str | None:
    """The value of the first ``key`` line of /proc/cpuinfo, or None (no such line or file)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.partition(":")[0].strip() == key:
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return None
