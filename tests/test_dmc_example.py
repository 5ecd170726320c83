"""examples/dmc_point_mass.py: DMControl point_mass from pixels through stock TorchRL parts,
its joint discrete action, and the script run end to end (--quick)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "dmc_point_mass.py"

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported
pytest.importorskip("dm_control")


def _rendering_error() -> str | None:
    """Why MuJoCo cannot render offscreen here (MUJOCO_GL=egl), or None."""
    try:
        from dm_control import suite

        env = suite.load("point_mass", "easy")
        env.reset()
        assert env.physics.render(8, 8, camera_id=0).shape == (8, 8, 3)
    except Exception as err:  # no EGL device or driver: ImportError, RuntimeError, ...
        return f"{type(err).__name__}: {err}"
    return None


@pytest.fixture(scope="module")
def example():
    error = _rendering_error()
    if error:
        pytest.skip(f"no EGL rendering for MuJoCo (MUJOCO_GL=egl): {error}")
    import importlib.util

    spec = importlib.util.spec_from_file_location("dmc_point_mass", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_env_gives_one_joint_categorical_action_and_stacked_uint8_frames(example):
    import torch
    from tensordict import TensorDict
    from torchrl.data import Categorical
    from torchrl.envs import check_env_specs

    args = example.parse_args(["--quick"])
    env = example.make_env(args, seed=0)
    check_env_specs(env)
    assert isinstance(env.action_spec, Categorical) and env.action_spec.space.n == args.num_values**2
    assert env.observation_spec["pixels"].shape == (6, args.image_size, args.image_size)
    rollout = env.rollout(3)
    assert rollout["pixels"].dtype == torch.uint8 and rollout["action"].shape == (3,)
    # The joint index a = a_0 * n + a_1 reaches ActionDiscretizer as the two per-dim indices.
    joint = env.transform[-1]
    assert joint.inv(TensorDict(action=torch.arange(9), batch_size=[9]))["action"].tolist() == [
        [i, j] for i in range(3) for j in range(3)
    ]


@pytest.mark.slow
def test_dmc_point_mass_example_runs_and_prints_its_accuracy(example):
    proc = subprocess.run(
        [sys.executable, str(EXAMPLE), "--quick"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    accuracy = re.search(r"inverse-dynamics accuracy \(held out[^)]*\): ([0-9.]+) \(chance ([0-9.]+)", proc.stdout)
    assert accuracy, proc.stdout
    # 10 updates in --quick: about chance (0.11), so only a valid accuracy is checked; the
    # defaults reach 0.8-0.9 (README).
    assert 0.0 <= float(accuracy.group(1)) <= 1.0 and float(accuracy.group(2)) == pytest.approx(1 / 9, abs=0.01)
    assert re.search(r"metric loss \(held out.*-> [0-9.]+ trained", proc.stdout), proc.stdout
