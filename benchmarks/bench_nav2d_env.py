"""Batched Nav2D throughput against a straightforward single-env NumPy implementation.

    python benchmarks/bench_nav2d_env.py [--batch 1024] [--steps 2000] [--numpy-steps 100000]
        [--distractors 8 --distractor-noise 0.05] [--json PATH]

Both run random actions with automatic resets (episodes end at the goal or after 50 steps),
in the same process, one after the other. The torch env is driven through TorchRL's public
``step_and_maybe_reset`` (what collectors call), so TorchRL's own per-step work is included.
With ``--distractors k``, the torch env also runs with k distractors (and the noise), side by
side with the plain one, and the ratio of the two rates is printed.
"""

from __future__ import annotations

import argparse
import time
from collections import deque

import numpy as np
import torch
from record import add_json_option, run_args, write_record

from torchrl_simmetric.envs import Nav2DEnv


class NumpyNav2D:
    """One Nav2D world in NumPy, the way one would first write it: same rules as Nav2DEnv."""

    deltas = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])

    def __init__(self, size=20, num_obstacles=15, min_goal_dist=10, max_steps=50, seed=0):
        self.size, self.k, self.min_goal_dist, self.max_steps = size, num_obstacles, min_goal_dist, max_steps
        self.rng = np.random.default_rng(seed)

    def _path_exists(self):
        seen = np.zeros_like(self.obstacles)
        queue = deque([tuple(self.pos)])
        seen[tuple(self.pos)] = True
        while queue:
            r, c = queue.popleft()
            if (r, c) == tuple(self.goal):
                return True
            for dr, dc in self.deltas:
                nr, nc = r + dr, c + dc
                if 0 <= nr < self.size and 0 <= nc < self.size and not self.obstacles[nr, nc] and not seen[nr, nc]:
                    seen[nr, nc] = True
                    queue.append((nr, nc))
        return False

    def reset(self):
        while True:
            self.obstacles = np.zeros((self.size, self.size), dtype=bool)
            centres = self.rng.integers(0, self.size, (self.k, 2))
            self.obstacles[centres[:, 0], centres[:, 1]] = True
            free = np.argwhere(~self.obstacles)
            self.pos = free[self.rng.integers(len(free))]
            far = free[np.abs(free - self.pos).sum(-1) >= self.min_goal_dist]
            if len(far) == 0:
                continue
            self.goal = far[self.rng.integers(len(far))]
            if self._path_exists():
                break
        self.t = 0
        return self._obs()

    def _obs(self):
        grid = np.zeros((3, self.size, self.size), dtype=np.float32)
        grid[0] = self.obstacles
        grid[1, self.pos[0], self.pos[1]] = 1
        grid[2, self.goal[0], self.goal[1]] = 1
        return grid * 2 - 1

    def step(self, action):
        new = self.pos + self.deltas[action]
        if (new >= 0).all() and (new < self.size).all() and not self.obstacles[new[0], new[1]]:
            self.pos = new
        self.t += 1
        terminated = bool((self.pos == self.goal).all())
        truncated = self.t >= self.max_steps and not terminated
        return self._obs(), 0.0 if terminated else -1.0, terminated, truncated


def bench_numpy(steps: int) -> float:
    env = NumpyNav2D()
    env.reset()
    actions = np.random.default_rng(1).integers(0, 4, steps)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def bench_torch(batch: int, steps: int, device: str, **env_kwargs) -> dict[str, float]:
    """Random actions through ``step_and_maybe_reset``; the time split into the env's own
    ``_step`` and ``_reset`` (inside them: ``_output``, which copies the episode's fixed
    observation planes into a fresh tensor and marks the agents, and the drawing of new
    worlds) and the rest, which is TorchRL's work around them."""
    env = Nav2DEnv(batch_size=(batch,), device=device, seed=0, **env_kwargs)
    spent = {"_step": 0.0, "_reset": 0.0, "draw": 0.0, "_output": 0.0}

    def timed(name, fn):
        def run(*args, **kwargs):
            start = time.perf_counter()
            out = fn(*args, **kwargs)
            spent[name] += time.perf_counter() - start
            return out

        return run

    env._step, env._reset = timed("_step", env._step), timed("_reset", env._reset)
    env._worlds.draw = timed("draw", env._worlds.draw)
    env._output = timed("_output", env._output)  # inside both: the observation copy + the tensordict
    td = env.reset()
    gen = torch.Generator(device=device).manual_seed(1)
    actions = torch.randint(0, 4, (steps + 50, batch), generator=gen, device=device)
    for t in range(50):  # warm-up, and lets episodes desynchronise
        td.set("action", actions[t])
        _, td = env.step_and_maybe_reset(td)
    spent.update(dict.fromkeys(spent, 0.0))
    start = time.perf_counter()
    episodes = 0
    for t in range(50, 50 + steps):
        td.set("action", actions[t])
        out, td = env.step_and_maybe_reset(td)
        episodes += int(out.get(("next", "done")).sum())
    if device != "cpu":
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    per_step = {name: 1e6 * value / steps for name, value in spent.items()}
    per_step["torchrl"] = 1e6 * elapsed / steps - per_step["_step"] - per_step["_reset"]
    return {
        "rate": batch * steps / elapsed,
        "resets": episodes / elapsed,
        "us_per_step": 1e6 * elapsed / steps,
        **per_step,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--numpy-steps", type=int, default=100_000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--distractors", type=int, default=0, help="also time the env with k distractors")
    parser.add_argument("--distractor-noise", type=float, default=0.0)
    add_json_option(parser)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}")
    numpy_rate = bench_numpy(args.numpy_steps)
    res = bench_torch(args.batch, args.steps, args.device)
    print(f"numpy single env        : {numpy_rate:12,.0f} env steps/s")
    print(f"Nav2DEnv batch {args.batch:<8d}: {res['rate']:12,.0f} env steps/s ({res['resets']:,.0f} resets/s)")
    print(f"speed-up                : {res['rate'] / numpy_rate:12.1f} x")
    print(
        f"one batched step        : {res['us_per_step']:8.0f} us = env _step {res['_step']:.0f} + env _reset "
        f"{res['_reset']:.0f} + TorchRL around them {res['torchrl']:.0f}"
    )
    print(f"  of which new worlds    : {res['draw']:8.0f} us (layout draws + BFS path checks, in chunks)")
    print(
        f"  of which _output       : {res['_output']:8.0f} us (the fresh observation tensors: one per step, a second"
        " for the root whenever a world resets)"
    )
    figures = {
        "args": run_args(args),
        "numpy_rate": numpy_rate,
        "rate": res["rate"],
        "resets_per_s": res["resets"],
        "speedup": res["rate"] / numpy_rate,
        "us_per_step": res["us_per_step"],
        "us_step": res["_step"],
        "us_reset": res["_reset"],
        "us_torchrl": res["torchrl"],
        "us_draw": res["draw"],
        "us_output": res["_output"],
    }
    if args.distractors or args.distractor_noise:
        extra = {"distractors": args.distractors, "distractor_noise": args.distractor_noise}
        with_d = bench_torch(args.batch, args.steps, args.device, **extra)
        plain = bench_torch(args.batch, args.steps, args.device)  # again, beside it
        print(
            f"with {args.distractors} distractors, noise {args.distractor_noise}: {with_d['rate']:12,.0f} env steps/s "
            f"against {plain['rate']:,.0f} without (run again beside it): {with_d['rate'] / plain['rate']:.2f} x"
        )
        figures["distractors"] = {
            "k": args.distractors,
            "noise": args.distractor_noise,
            "rate": with_d["rate"],
            "plain_rate": plain["rate"],
            "ratio": with_d["rate"] / plain["rate"],
        }
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
