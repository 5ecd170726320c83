"""Egocentric Point Mass throughput, side by side in one run:

- the bare MuJoCo rate of the env's own model: a Python loop of ``mj_step(nstep=frame_skip)``
  over ``batch`` MjData (the floor any Python-driven batch of MuJoCo sims pays);
- the torch rasteriser alone (frames/s; target >= 30,000), beside the issue's yardstick: a
  plain ``grid_sample`` crop of the occupancy map around each agent (one channel, no goal,
  agent or line), in alternating rounds, with the ratio of the two;
- the env: env steps/s through TorchRL's ``step_and_maybe_reset`` (physics + rendering +
  partial resets), random actions (target: >= 10,000 at batch 64);
- collection: transitions/s of ``collect_dataset`` and bytes per stored transition
  (targets: 1,000,000 in <= 5 minutes, <= 64 bytes).

    python benchmarks/bench_point_mass.py [--batch 64] [--steps 300] [--collect 200000] [--collect-envs 256]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import mujoco
import torch
import torch.nn.functional as F
from record import add_json_option, run_args, write_record

from torchrl_simmetric.data import CollectionSettings, collect_dataset, load_dataset_meta
from torchrl_simmetric.envs import EgocentricPointMassEnv, render_egocentric


def bare_mujoco(env: EgocentricPointMassEnv, steps: int) -> float:
    model, datas = env._model, env._datas
    controls = env._controls
    for i, data in enumerate(datas):
        data.ctrl[:] = controls[i % len(controls)]
    started = time.perf_counter()
    for _ in range(steps):
        for data in datas:
            mujoco.mj_step(model, data, env.frame_skip)
    return steps * len(datas) / (time.perf_counter() - started)


def _arenas(env: EgocentricPointMassEnv):
    n = env.batch_size[0]
    g = torch.Generator().manual_seed(0)
    obstacles = torch.rand(n, env.grid_size, env.grid_size, generator=g) < 0.1
    position = torch.rand(n, 2, generator=g) * env.grid_size
    goal = torch.rand(n, 2, generator=g) * env.grid_size
    return obstacles, position, goal


def rasteriser(env: EgocentricPointMassEnv, repeats: int) -> float:
    obstacles, position, goal = _arenas(env)
    kwargs = dict(image_size=env.image_size, view_size=env.view_size)
    render_egocentric(obstacles, position, goal, **kwargs)
    started = time.perf_counter()
    for _ in range(repeats):
        render_egocentric(obstacles, position, goal, **kwargs)
    return repeats * obstacles.shape[0] / (time.perf_counter() - started)


def grid_sample_crop(env: EgocentricPointMassEnv, repeats: int) -> float:
    """The yardstick: ``grid_sample`` (nearest) of a view_size window of the occupancy map
    centred on each agent, image_size pixels square."""
    obstacles, position, _ = _arenas(env)
    n, g, s = obstacles.shape[0], env.grid_size, env.image_size

    def crop():
        occupancy = obstacles.float().unsqueeze(1)  # [N, 1, G, G]
        scale = env.view_size / g
        theta = torch.zeros(n, 2, 3)
        theta[:, 0, 0] = theta[:, 1, 1] = scale
        theta[:, 0, 2] = position[:, 1] / g * 2 - 1  # x: columns
        theta[:, 1, 2] = position[:, 0] / g * 2 - 1  # y: rows
        grid = F.affine_grid(theta, [n, 1, s, s], align_corners=False)
        return F.grid_sample(occupancy, grid, mode="nearest", align_corners=False)

    crop()
    started = time.perf_counter()
    for _ in range(repeats):
        crop()
    return repeats * n / (time.perf_counter() - started)


def env_steps(env: EgocentricPointMassEnv, steps: int) -> float:
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    actions = torch.randint(0, env.NUM_ACTIONS, (steps, *env.batch_size), generator=g)
    started = time.perf_counter()
    for t in range(steps):
        td.set("action", actions[t])
        _, td = env.step_and_maybe_reset(td)
    return steps * env.batch_size.numel() / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--collect", type=int, default=200_000, help="transitions to collect (0: skip)")
    parser.add_argument("--collect-envs", type=int, default=256)
    add_json_option(parser)
    args = parser.parse_args()
    env = EgocentricPointMassEnv(batch_size=(args.batch,), seed=0)
    env.reset()
    print(
        f"torch {torch.__version__}, mujoco {mujoco.__version__}, {torch.get_num_threads()} threads, "
        f"batch {args.batch}, {env.grid_size}x{env.grid_size} arena, {env.image_size}px, "
        f"frame_stack {env.frame_stack}, frame_skip {env.frame_skip}"
    )
    figures = {
        "args": run_args(args),
        "mujoco": mujoco.__version__,
        "grid_size": env.grid_size,
        "image_size": env.image_size,
        "frame_stack": env.frame_stack,
        "frame_skip": env.frame_skip,
        "bare_mujoco_steps_per_s": bare_mujoco(env, args.steps),
    }
    print(
        f"bare MuJoCo loop (mj_step x{env.frame_skip} per env step) : "
        f"{figures['bare_mujoco_steps_per_s']:>10,.0f} env steps/s"
    )
    # Alternating rounds, medians: the machine's speed drifts between runs.
    ours, yardstick = [], []
    for _ in range(5):
        ours.append(rasteriser(env, args.steps // 10 or 1))
        yardstick.append(grid_sample_crop(env, args.steps // 10 or 1))
    ours, yardstick = sorted(ours)[2], sorted(yardstick)[2]
    figures.update(rasteriser_frames_per_s=ours, crop_frames_per_s=yardstick, rasteriser_crop_ratio=ours / yardstick)
    print(f"torch rasteriser (median of 5 rounds)         : {ours:>10,.0f} frames/s  (target >= 30,000)")
    print(
        f"grid_sample crop of the occupancy, same rounds: {yardstick:>10,.0f} frames/s  "
        f"(rasteriser / crop: {ours / yardstick:.2f})"
    )
    env = EgocentricPointMassEnv(batch_size=(args.batch,), seed=0)
    figures["env_steps_per_s"] = env_steps(env, args.steps)
    print(
        f"env, physics + rendering + resets             : {figures['env_steps_per_s']:>10,.0f} env steps/s  "
        "(target >= 10,000)"
    )
    if args.collect:
        with tempfile.TemporaryDirectory() as tmp:
            started = time.perf_counter()
            settings = CollectionSettings(
                env_name="point_mass",
                num_transitions=args.collect,
                epsilon=0.2,
                num_envs=args.collect_envs,
                frames_per_batch=args.collect_envs * 32,
            )
            out = collect_dataset(f"{tmp}/pm", settings, progress=False)
            seconds = time.perf_counter() - started
            meta = load_dataset_meta(out)
        rate = args.collect / seconds
        print(
            f"collection ({args.collect_envs} envs, eps 0.2)                : {rate:>10,.0f} transitions/s "
            f"-> 1,000,000 in {1e6 / rate / 60:.1f} min (target <= 5)"
        )
        print(
            f"bytes per stored transition                   : {meta['bytes_on_disk'] / args.collect:>10.1f}  "
            "(target <= 64)"
        )
        figures["collection"] = {
            "transitions_per_s": rate,
            "minutes_per_million": 1e6 / rate / 60,
            "bytes_per_transition": meta["bytes_on_disk"] / args.collect,
        }
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
