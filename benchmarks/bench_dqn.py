"""DQN + HER throughput: env steps/s with one gradient update per env step, the share of the
time spent outside the Q-network's forward and backward passes (target < 30 %), and where the
rest goes. float32 and bf16 autocast (encoder only) are measured side by side in one run, on
the problems of the two presets (read from ``configs/``): ``paper`` (the recipe's default
Nav2D, 20x20 with 15 obstacles) and ``cpu`` (10x10 with 5 obstacles).

    python benchmarks/bench_dqn.py [--steps 500] [--problem paper cpu] [--num-envs 1 4]

The network is the paper's CoordConv encoder (latent 128) plus the 256-unit Q head; the
buffer is the HER buffer of the recipe (relabelling and rendering at sample time). The 256
warm-up steps that fill the buffer before the first update are run but not counted, nor is
the greedy evaluation the loop runs at its end. With
several envs the collector takes ``--steps-per-batch`` steps per batch (the ``cpu`` preset's
4 envs x 4 steps); one env steps once per batch, as in the paper.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_simmetric.config import env_kwargs
from torchrl_simmetric.dqn import DQNSettings, Stopwatch, train_dqn_her
from torchrl_simmetric.modules import CoordConvEncoder
from torchrl_simmetric.precision import resolve_autocast

PARTS = ("collect", "buffer_write", "sample", "loss", "backward", "optimizer", "target_update", "bookkeeping")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def problem(name: str) -> dict:
    """The Nav2D constructor arguments of a preset: the env config, with the preset's overrides."""
    env = OmegaConf.load(CONFIGS / "env" / "nav2d.yaml")
    preset = OmegaConf.load(CONFIGS / "preset" / f"{name}.yaml")
    return env_kwargs(OmegaConf.merge(env, preset.get("env", {})))


def measure(args, env_kwargs: dict, num_envs: int, autocast: str | None, device="cpu") -> dict:
    torch.manual_seed(0)
    g = env_kwargs["grid_size"]
    encoder = CoordConvEncoder((3, g, g))
    clock = Stopwatch()
    warmup = 256
    settings = DQNSettings(
        env_kwargs=env_kwargs,
        total_steps=args.steps + warmup,
        num_envs=num_envs,
        steps_per_batch=1 if num_envs == 1 else args.steps_per_batch,
        warmup_steps=warmup,
        eval_every=10**9,
        eval_episodes=1,
        autocast=autocast,
        device=device,
    )
    out = train_dqn_her(encoder, settings, clock=clock)
    timings = clock.timings
    # Only the steps with updates count: the warm-up steps before them only collect.
    warm = timings.pop("warmup")
    steady = {key: value - warm.get(key, 0.0) for key, value in timings.items()}
    steady["env_steps"] = out["env_steps"] - warm["env_steps"]
    # The greedy evaluation at the end is not part of a training step.
    steady["total"] -= steady.get("evaluation", 0.0)
    steady["network_forward"] -= steady.get("evaluation/network_forward", 0.0)
    return steady


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500, help="env steps after the 256 warm-up steps")
    parser.add_argument("--problem", nargs="+", default=["paper", "cpu"], choices=["paper", "cpu"])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--steps-per-batch", type=int, default=4, help="collector steps per batch when num_envs > 1")
    args = parser.parse_args()
    used, reason = resolve_autocast("auto", torch.device("cpu"))
    print(f"autocast=auto (the recipe's default) would use {used} on this machine: {reason}")
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.steps} steps after warm-up, "
        "1 update per env step"
    )
    header = (
        f"{'problem':>14} {'envs':>4} {'autocast':>8} {'steps/s':>8} {'outside net':>11}  "
        + " ".join(f"{p:>13}" for p in PARTS)
        + f" {'rest':>7}"
    )
    print(header)
    for name in args.problem:
        env_kwargs = problem(name)
        label = f"{name} {env_kwargs['grid_size']}x{env_kwargs['grid_size']}/{env_kwargs['num_obstacles']}"
        for num_envs in args.num_envs:
            for autocast in (None, "bf16"):
                t = measure(args, env_kwargs, num_envs, autocast)
                network = t["network_forward"] + t["backward"]
                ms = {p: 1000 * t.get(p, 0.0) / t["env_steps"] for p in PARTS}
                # The part of each that is not the Q-network's own passes.
                outside = {p: ms[p] - 1000 * t.get(f"{p}/network_forward", 0.0) / t["env_steps"] for p in PARTS}
                outside["backward"] = 0.0
                rest = 1000 * (t["total"] - sum(t.get(p, 0.0) for p in PARTS)) / t["env_steps"]
                print(
                    f"{label:>14} {num_envs:>4} {autocast or 'fp32':>8} {t['env_steps'] / t['total']:>8.1f} "
                    f"{100 * (1 - network / t['total']):>10.1f}%  "
                    + " ".join(f"{f'{ms[p]:.2f}/{outside[p]:.2f}':>13}" for p in PARTS)
                    + f" {rest:>7.2f}",
                    flush=True,
                )
    print(
        "(problem: preset, grid/obstacles; steps after the warm-up only, each with one update; per part: "
        "ms per env step, total/outside the Q-network's passes; 'rest': the loop's own time (the final greedy "
        "evaluation is left out); 'outside net' = 1 - (Q-network forward + backward) / total)"
    )


if __name__ == "__main__":
    main()
