"""Mixed precision that fits the machine: ``autocast=auto`` resolved once per device (bf16
where the device computes it natively, float32 elsewhere), and the autocast context both
training loops run their networks under."""

from __future__ import annotations

from contextlib import nullcontext

import torch

__all__ = ["AUTOCAST_CHOICES", "autocast_context", "resolve_autocast"]

AUTOCAST_CHOICES = ("auto", "bf16", "fp16", "none", "fp32")
# CPU flags of native bf16 matrix maths. Without them (e.g. AVX-512 alone) oneDNN emulates bf16
# and a bf16 step of the conv encoder measured 2.2x slower than fp32; with AMX, ~3x faster.
_CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def _read_cpu_flags() -> set[str] | None:
    """The ``flags`` of the first CPU in /proc/cpuinfo; None if there is no such line."""
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("flags"):
                return set(line.partition(":")[2].split())
    return None


def resolve_autocast(
    requested: str | None,
    device: str | torch.device,
    *,
    cpu_flags=None,
    cuda_bf16: bool | None = None,
) -> tuple[str, str]:
    """The autocast dtype to run on ``device`` for the setting ``requested``, and why.

    ``"auto"`` picks bf16 only where the device computes it natively, since emulated bf16 is
    slower than float32: on CUDA when the GPU supports bf16, on a CPU whose flags include
    ``amx_bf16`` or ``avx512_bf16``; float32 ("none") elsewhere. ``"bf16"`` and ``"fp16"``
    are used as given; ``None``, ``"none"`` and ``"fp32"`` all mean "none".

    Args:
        requested: one of "auto", "bf16", "fp16", "none", "fp32", or None.
        device: the device the networks run on.

    Keyword Args:
        cpu_flags: the CPU's flags (an iterable of strings) instead of those read from
            /proc/cpuinfo.
        cuda_bf16: whether the GPU supports bf16, instead of asking
            ``torch.cuda.is_bf16_supported``.

    Returns:
        ``(used, reason)``: ``used`` in {"bf16", "fp16", "none"} ("bf16" or "none" for
        "auto"), ``reason`` a short sentence for logs and summaries.

    Examples:
        >>> resolve_autocast("auto", "cpu", cpu_flags=["avx512f", "amx_bf16"])
        ('bf16', 'cpu flags include amx_bf16')
        >>> resolve_autocast("auto", "cpu", cpu_flags=["avx512f"])[0]
        'none'
        >>> resolve_autocast("fp32", "cpu")
        ('none', 'set explicitly')
    """
    if requested is not None and requested not in AUTOCAST_CHOICES:
        raise ValueError(f"autocast must be one of {', '.join(AUTOCAST_CHOICES)} (or null); got {requested!r}.")
    if requested != "auto":
        return ("none" if requested in (None, "none", "fp32") else requested), "set explicitly"
    device = torch.device(device)
    if device.type == "cuda":
        if cuda_bf16 is None:
            # Native support only (compute capability 8.0+): emulated bf16 is no faster.
            cuda_bf16 = torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False)
        return ("bf16", "cuda device supports bf16") if cuda_bf16 else ("none", "cuda device has no native bf16")
    if device.type != "cpu":
        return "none", f"auto picks bf16 only on cuda or cpu, not on {device.type}"
    if cpu_flags is None:
        try:
            cpu_flags = _read_cpu_flags()
        except OSError as err:
            return "none", f"cpu flags unreadable ({err.strerror}: /proc/cpuinfo)"
        if cpu_flags is None:
            return "none", "no cpu flags line in /proc/cpuinfo"
    cpu_flags = set(cpu_flags)
    found = [flag for flag in _CPU_BF16_FLAGS if flag in cpu_flags]
    if found:
        return "bf16", f"cpu flags include {found[0]}"
    return "none", "cpu has no amx_bf16 or avx512_bf16 (bf16 would be emulated, slower than fp32)"


def autocast_context(device: torch.device, dtype: str | None):
    """``torch.autocast`` for ``dtype`` in {"bf16", "fp16"}; a no-op for None / "none" / "fp32".

    ``"auto"`` is refused: it depends on the machine, so resolve it once with
    :func:`resolve_autocast` and pass the result.
    """
    if dtype == "auto":
        raise ValueError(
            "autocast_context got autocast='auto': resolve it first with "
            "resolve_autocast('auto', device), and pass the dtype it returns."
        )
    used, _ = resolve_autocast(dtype, device)
    if used == "none":
        return nullcontext()
    return torch.autocast(torch.device(device).type, dtype={"bf16": torch.bfloat16, "fp16": torch.float16}[used])
