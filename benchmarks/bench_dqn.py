"""DQN + HER throughput: env steps/s with one gradient update per env step, and the share of
the time spent outside the Q-network's forward and backward passes.

    python benchmarks/bench_dqn.py [--steps 2000] [--grid 20] [--obstacles 15] [--num-envs 1]

The network is the paper's CoordConv encoder (latent 128) plus the 256-unit Q head.
"""
from __future__ import annotations

import argparse

import torch

from torchrl_simmetric.dqn import train_dqn_her
from torchrl_simmetric.modules import CoordConvEncoder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--grid", type=int, default=20)
    parser.add_argument("--obstacles", type=int, default=15)
    parser.add_argument("--num-envs", type=int, default=1)
    args = parser.parse_args()
    env_kwargs = dict(grid_size=args.grid, num_obstacles=args.obstacles, min_goal_dist=min(10, args.grid - 2))
    encoder = CoordConvEncoder((3, args.grid, args.grid))
    timings: dict = {}
    warmup = 256
    out = train_dqn_her(
        encoder, env_kwargs=env_kwargs, total_steps=args.steps + warmup, num_envs=args.num_envs,
        warmup_steps=warmup, eval_every=10**9, eval_episodes=1, timings=timings,
    )
    network = timings["network_forward"] + timings["backward"]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, grid {args.grid}, {args.num_envs} env(s)")
    print(f"env steps/s (1 update per step) : {out['env_steps'] / timings['total']:,.1f}")
    print(f"network forward + backward      : {network:.1f} s of {timings['total']:.1f} s")
    print(f"time outside the network        : {100 * (1 - network / timings['total']):.1f} %  (target < 30 %)")


if __name__ == "__main__":
    main()
