"""DQN + HER throughput: env steps/s with one gradient update per env step, the share of the
time spent outside the Q-network's forward and backward passes (target < 30 %), and where the
rest goes. float32 and bf16 autocast (encoder only) are measured side by side in one run, on
the problems of the two presets (read from ``configs/``): ``paper`` (the recipe's default
Nav2D, 20x20 with 15 obstacles) and ``cpu`` (10x10 with four 2x2 obstacles).

    python benchmarks/bench_dqn.py [--steps 500] [--problem paper cpu] [--num-envs 1 4] [--json PATH]
    python benchmarks/bench_dqn.py --update-flops [--seeds 5] [--problem cpu] [--json PATH]

``--update-flops`` measures one gradient update alone (DQNLoss forward, backward, Adam, the
soft update, on a batch of 32): its FLOPs (PyTorch's ``FlopCounterMode``) and the FLOP/s it
achieves, beside a square float32 matmul of the same FLOPs on this machine; then the update of
``--seeds`` Q-networks as one batched network (``torch.func.vmap`` over stacked parameters,
Adam on the stacked tensors, which is the same elementwise update per seed) against as many
separate updates, per seed: whether training the seeds of an init in one process would pay.

The network is the paper's CoordConv encoder (latent 128) plus the 256-unit Q head; the
buffer is the HER buffer of the recipe (relabelling and rendering at sample time). The 256
warm-up steps that fill the buffer before the first update are run but not counted, nor is
the greedy evaluation the loop runs at its end. With
several envs the collector takes ``--steps-per-batch`` steps per batch (the ``cpu`` preset's
4 envs x 4 steps); one env steps once per batch, as in the paper.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from record import add_json_option, run_args, write_record
from tensordict import TensorDict
from torch.func import functional_call, stack_module_state, vmap
from torch.utils.flop_counter import FlopCounterMode

from torchrl_simmetric.config import env_kwargs
from torchrl_simmetric.dqn import DQNSettings, QNetwork, Stopwatch, make_dqn, train_dqn_her
from torchrl_simmetric.dqn.loop import make_update
from torchrl_simmetric.envs import Nav2DEnv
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
    if "warmup" not in timings:
        raise SystemExit(
            f"no update ran in {args.steps} steps after the {warmup} warm-up steps: give --steps at least "
            f"one collector batch more ({settings.num_envs * settings.steps_per_batch} env steps; e.g. --steps 64)"
        )
    warm = timings.pop("warmup")
    steady = {key: value - warm.get(key, 0.0) for key, value in timings.items()}
    steady["env_steps"] = out["env_steps"] - warm["env_steps"]
    # The greedy evaluation at the end is not part of a training step.
    steady["total"] -= steady.get("evaluation", 0.0)
    steady["network_forward"] -= steady.get("evaluation/network_forward", 0.0)
    return steady


def _median_seconds(fn, reps: int) -> float:
    fn()  # warm-up (allocations, lazy init)
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _q_batch(env_kwargs: dict, batch: int, device) -> TensorDict:
    """A DQN minibatch of real observations of the problem (states and next states)."""
    env = Nav2DEnv(**env_kwargs, batch_size=(batch,), seed=0, device=device)
    td = env.reset()
    td["action"] = torch.randint(4, (batch,), device=device)
    out = env.step(td)
    return out.select("observation", "action", "next").exclude(("next", "desired_goal"), ("next", "achieved_goal"))


def _update_flops(qnet: torch.nn.Module, batch: TensorDict) -> int:
    """The FLOPs of one double-DQN update's network passes, counted on a plain QNetwork (the
    counter cannot enter the loss's functional parameters): the online network on s and s', the
    target on s', and the backward pass through the online network on s."""
    obs, nxt = batch["observation"], batch["next", "observation"]
    with FlopCounterMode(display=False) as counter:
        q_s = qnet(obs)
        with torch.no_grad():
            qnet(nxt)
            qnet(nxt)
        q_s.sum().backward()
    return counter.get_total_flops()


def update_flops(args, env_kwargs: dict, device="cpu") -> dict:
    """One update's FLOPs and FLOP/s beside a same-FLOPs matmul; N seeds batched vs separate
    (all on one batch: the networks' work, not the buffer's). Returns the printed figures."""
    torch.manual_seed(0)
    g = env_kwargs["grid_size"]
    settings = DQNSettings(env_kwargs=env_kwargs, total_steps=1, device=device)
    batch = _q_batch(env_kwargs, 32, device)

    def make_update_fn():
        parts = make_dqn(CoordConvEncoder((3, g, g)), settings)
        return make_update(parts.loss, parts.optimizer, parts.updater)

    update = make_update_fn()
    flops = _update_flops(QNetwork(CoordConvEncoder((3, g, g)), 4).to(device), batch)
    seconds = _median_seconds(lambda: update(batch), args.reps)
    n = max(16, round((flops / 2) ** (1 / 3)))
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    matmul_s = _median_seconds(lambda: a @ b, args.reps)
    print(
        f"update ({g}x{g}, batch 32, fp32): {flops / 1e6:.1f} MFLOP in {1e3 * seconds:.2f} ms = "
        f"{flops / seconds / 1e9:.2f} GFLOP/s; a {n}x{n} matmul of the same FLOPs: {2 * n**3 / matmul_s / 1e9:.2f} "
        f"GFLOP/s ({(2 * n**3 / matmul_s) / (flops / seconds):.1f}x the update's)"
    )
    # N seeds: separate updates (each its own networks), then one vmapped update of N stacked networks.
    updates = [make_update_fn() for _ in range(args.seeds)]
    separate_s = _median_seconds(lambda: [u(batch) for u in updates], args.reps)
    batched = _batched_update(g, args.seeds, batch, device)
    batched_s = _median_seconds(batched, args.reps)
    print(
        f"{args.seeds} seeds: separate updates {1e3 * separate_s / args.seeds:.2f} ms per seed, one batched "
        f"network {1e3 * batched_s / args.seeds:.2f} ms per seed: {separate_s / batched_s:.2f}x "
        "(>= 1.5x: worth training the seeds of an init in one process)"
    )
    return {
        "grid": g,
        "update_mflop": flops / 1e6,
        "update_ms": 1e3 * seconds,
        "update_gflop_per_s": flops / seconds / 1e9,
        "matmul_n": n,
        "matmul_gflop_per_s": 2 * n**3 / matmul_s / 1e9,
        "matmul_ratio": (2 * n**3 / matmul_s) / (flops / seconds),
        "seeds": args.seeds,
        "separate_ms_per_seed": 1e3 * separate_s / args.seeds,
        "batched_ms_per_seed": 1e3 * batched_s / args.seeds,
        "batched_speedup": separate_s / batched_s,
    }


def _batched_update(grid: int, seeds: int, batch: TensorDict, device):
    """One double-DQN update of ``seeds`` Q-networks at once: parameters stacked [N, ...] and the
    network called through ``torch.func.vmap``; the same loss as DQNLoss (smooth L1 on the
    double-DQN target, gamma 0.99), Adam on the stacked tensors, the soft update of the targets."""
    nets = [QNetwork(CoordConvEncoder((3, grid, grid)), 4).to(device) for _ in range(seeds)]
    params, buffers = stack_module_state(nets)
    params = {k: v.detach().requires_grad_() for k, v in params.items()}
    target = {k: v.detach().clone() for k, v in params.items()}
    base = copy.deepcopy(nets[0]).to("meta")
    base.encoder.channels_last = False  # vmap cannot query other memory formats
    optimizer = torch.optim.Adam(list(params.values()), lr=1e-4, foreach=True)
    obs, nxt = batch["observation"], batch["next", "observation"]
    action, reward = batch["action"], batch["next", "reward"].squeeze(-1)
    not_done = (~batch["next", "terminated"].squeeze(-1)).float()

    def q(p, b, x):
        return functional_call(base, (p, b), (x,))

    def step():
        q_all = vmap(q, in_dims=(0, 0, None))(params, buffers, torch.cat((obs, nxt)))  # [N, 2B, A]
        q_s, q_next_online = q_all[:, : obs.shape[0]], q_all[:, obs.shape[0] :].detach()
        with torch.no_grad():
            q_next_target = vmap(q, in_dims=(0, 0, None))(target, buffers, nxt)
            best = q_next_online.argmax(-1, keepdim=True)
            td_target = reward + 0.99 * not_done * q_next_target.gather(-1, best).squeeze(-1)
        chosen = q_s.gather(-1, action.expand(seeds, -1).unsqueeze(-1)).squeeze(-1)
        loss = torch.nn.functional.smooth_l1_loss(chosen, td_target, reduction="none").mean(-1).sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(list(target.values()), list(params.values()), 0.005)

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=500, help="env steps after the 256 warm-up steps")
    parser.add_argument("--problem", nargs="+", default=["paper", "cpu"], choices=["paper", "cpu"])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--steps-per-batch", type=int, default=4, help="collector steps per batch when num_envs > 1")
    parser.add_argument("--update-flops", action="store_true", help="measure one update's FLOP/s and batched seeds")
    parser.add_argument("--seeds", type=int, default=5, help="--update-flops: Q-networks batched into one")
    parser.add_argument("--reps", type=int, default=30, help="--update-flops: timed repetitions (median)")
    parser.add_argument("--device", default="cpu")
    add_json_option(parser)
    args = parser.parse_args()
    figures = {"args": run_args(args)}
    if args.update_flops:
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}")
        figures["update_flops"] = {name: update_flops(args, problem(name), device=args.device) for name in args.problem}
        if args.json:
            write_record(args.json, figures)
        return
    used, reason = resolve_autocast("auto", torch.device("cpu"))
    print(f"autocast=auto (the recipe's default) would use {used} on this machine: {reason}")
    figures["autocast_auto"] = used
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
    figures["problems"], figures["throughput"] = {}, {}
    for name in args.problem:
        env_kwargs = problem(name)
        label = f"{name} {env_kwargs['grid_size']}x{env_kwargs['grid_size']}/{env_kwargs['num_obstacles']}"
        figures["problems"][name] = {"grid_size": env_kwargs["grid_size"], "num_obstacles": env_kwargs["num_obstacles"]}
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
                row = figures["throughput"].setdefault(name, {}).setdefault(f"{num_envs}_envs", {})
                row[autocast or "fp32"] = {
                    "steps_per_s": t["env_steps"] / t["total"],
                    "outside_network_pct": 100 * (1 - network / t["total"]),
                    "parts_ms": ms,
                    "parts_outside_ms": outside,
                    "rest_ms": rest,
                }
    print(
        "(problem: preset, grid/obstacles; steps after the warm-up only, each with one update; per part: "
        "ms per env step, total/outside the Q-network's passes; 'rest': the loop's own time (the final greedy "
        "evaluation is left out); 'outside net' = 1 - (Q-network forward + backward) / total)"
    )
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
