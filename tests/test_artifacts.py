"""Saved encoders and checkpoints carry a content hash: a corrupted file is refused, naming the
file and the command that makes it again; files of the earlier format still load."""

import random

import pytest
import torch

from torchrl_simmetric import load_encoder
from torchrl_simmetric.checkpoint import load_checkpoint, save_checkpoint
from torchrl_simmetric.modules import CoordConvEncoder
from torchrl_simmetric.modules.io import save_encoder
from torchrl_simmetric.utils import ArtifactError

ENV = {"name": "nav2d", "kwargs": {"grid_size": 8}}


@pytest.fixture
def encoder_file(tmp_path):
    torch.manual_seed(0)
    enc = CoordConvEncoder(
        (3, 8, 8), latent_dim=8, hidden_channels=(4, 4), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    path = tmp_path / "multi_step_encoder.pt"
    save_encoder(enc, path, kind="multi_step", env=ENV)
    return enc, path


def test_a_saved_encoder_loads_back_identical(encoder_file):
    enc, path = encoder_file
    loaded = load_encoder(path, "multi_step")
    assert all(torch.equal(a, b) for a, b in zip(enc.state_dict().values(), loaded.state_dict().values()))


def test_random_bytes_in_an_encoder_are_refused_with_the_path_and_the_fix(encoder_file):
    _, path = encoder_file
    data = bytearray(path.read_bytes())
    start = len(data) // 3
    data[start : start + 4096] = random.Random(0).randbytes(4096)
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=rf"{path.name}.*(corrupt|content check).*recipes/pretrain.py"):
        load_encoder(path, "multi_step")


def test_sixteen_flipped_bits_in_an_encoder_are_refused(encoder_file):
    _, path = encoder_file
    data = bytearray(path.read_bytes())
    rng = random.Random(1)
    for _ in range(16):
        i = rng.randrange(len(data) // 4, 3 * len(data) // 4)  # inside the payload, away from the zip headers
        data[i] ^= 1 << rng.randrange(8)
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=path.name):
        load_encoder(path, "multi_step")


def test_an_encoder_of_the_earlier_format_still_loads(tmp_path):
    enc = CoordConvEncoder(
        (3, 8, 8), latent_dim=8, hidden_channels=(4, 4), kernel_sizes=(3, 3, 3), pool_after=(2, 1, 1)
    )
    path = tmp_path / "old.pt"
    torch.save(
        {
            "format": "torchrl_simmetric.encoder/1",
            "kind": "multi_step",
            "encoder_class": "CoordConvEncoder",
            "encoder_config": enc.config,
            "state_dict": enc.state_dict(),
            "env": ENV,
        },
        path,
    )
    loaded = load_encoder(path, "multi_step")
    assert loaded.env == ENV and all(
        torch.equal(a, b) for a, b in zip(enc.state_dict().values(), loaded.state_dict().values())
    )


def test_a_file_that_is_not_an_encoder_is_refused(tmp_path):
    path = tmp_path / "x.pt"
    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(ArtifactError, match="not an encoder saved by torchrl-simmetric"):
        load_encoder(path, "multi_step")


def test_a_corrupted_checkpoint_is_refused_and_an_intact_one_resumes(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"step": 7, "w": torch.arange(1000.0)})
    assert load_checkpoint(path, restore_rng=False)["step"] == 7
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=r"delete .*checkpoint.pt and rerun with resume=true"):
        load_checkpoint(path)
