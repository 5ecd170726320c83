"""autocast=auto: bf16 only where the device computes it natively, float32 elsewhere."""

import pytest
import torch

from torchrl_simmetric.dqn import QNetwork
from torchrl_simmetric.modules import CoordConvEncoder
from torchrl_simmetric.precision import autocast_context, resolve_autocast

CPU = torch.device("cpu")


@pytest.mark.parametrize(
    "flags, used, reason",
    [
        (["fpu", "avx2", "avx512f", "amx_bf16", "amx_tile"], "bf16", "cpu flags include amx_bf16"),
        (["avx2", "avx512f", "avx512_bf16"], "bf16", "cpu flags include avx512_bf16"),
        (["avx2", "avx512f", "avx512bw"], "none", "no amx_bf16 or avx512_bf16"),
        (["avx2"], "none", "no amx_bf16 or avx512_bf16"),
        ([], "none", "no amx_bf16 or avx512_bf16"),
    ],
)
def test_auto_on_a_cpu_follows_its_flags(flags, used, reason):
    got, why = resolve_autocast("auto", CPU, cpu_flags=flags)
    assert got == used and reason in why
    assert resolve_autocast("auto", "cpu", cpu_flags=iter(flags))[0] == used  # any iterable, a device name


def test_auto_on_this_cpu_reads_proc_cpuinfo():
    used, reason = resolve_autocast("auto", CPU)
    assert used in ("bf16", "none") and reason


@pytest.mark.parametrize("cuda_bf16, used", [(True, "bf16"), (False, "none")])
def test_auto_on_cuda_follows_bf16_support(cuda_bf16, used):
    # A cuda device object needs no GPU; the CPU flags play no part there.
    got, reason = resolve_autocast("auto", torch.device("cuda"), cpu_flags=["amx_bf16"], cuda_bf16=cuda_bf16)
    assert got == used and "cuda" in reason


def test_auto_on_another_device_type_is_fp32():
    assert resolve_autocast("auto", torch.device("meta"), cpu_flags=["amx_bf16"])[0] == "none"


@pytest.mark.parametrize(
    "requested, used",
    [("bf16", "bf16"), ("fp16", "fp16"), ("none", "none"), ("fp32", "none"), (None, "none")],
)
def test_explicit_choices_pass_through_whatever_the_machine(requested, used):
    for flags in ([], ["amx_bf16"]):
        assert resolve_autocast(requested, CPU, cpu_flags=flags) == (used, "set explicitly")
    assert resolve_autocast(requested, torch.device("cuda"), cuda_bf16=False)[0] == used


@pytest.mark.parametrize("bad", ["bfloat16", "BF16", "true", ""])
def test_unknown_names_are_refused_naming_the_choices(bad):
    with pytest.raises(ValueError, match="autocast must be one of auto, bf16, fp16, none, fp32"):
        resolve_autocast(bad, CPU)
    with pytest.raises(ValueError, match="autocast must be one of"):
        autocast_context(CPU, bad)


def test_autocast_context_refuses_auto_unresolved():
    with pytest.raises(ValueError, match="resolve it first with resolve_autocast"):
        autocast_context(CPU, "auto")
    with autocast_context(CPU, resolve_autocast("auto", CPU, cpu_flags=["amx_bf16"])[0]):
        assert torch.is_autocast_enabled("cpu")
    with autocast_context(CPU, "none"):
        assert not torch.is_autocast_enabled("cpu")


def test_q_network_accepts_auto_and_refuses_unknown_names():
    encoder = CoordConvEncoder(
        (3, 8, 8), latent_dim=16, hidden_channels=(8, 8), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    net = QNetwork(encoder, num_actions=4, autocast="auto")
    assert net(torch.zeros(2, 3, 8, 8)).dtype == torch.float32  # the head runs in fp32 either way
    assert net._resolved["cpu"] == resolve_autocast("auto", CPU)[0]
    with pytest.raises(ValueError, match="autocast must be one of"):
        QNetwork(encoder, num_actions=4, autocast="bf17")
