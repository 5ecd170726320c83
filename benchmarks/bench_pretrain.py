"""Pretraining throughput: both stages through the library's loop beside the bare passes of
the same networks, fp32 and bf16 autocast side by side in one run.

    python benchmarks/bench_pretrain.py [--steps 10] [--env nav2d|point_mass] [--transitions 20000]
        [--json PATH]

"library" is ``torchrl_simmetric.pretrain.loop.train_stage`` running the recipe's stage (built by
``single_step_stage`` / ``multi_step_stage`` from ``configs/pretrain.yaml``): sampling and
decoding a batch of 128 from the memory-mapped dataset on disk, the TorchRL loss module,
backward, Adam, the target update (multi-step), the device-side loss bookkeeping and one log
line per window. "bare" is only the networks' forward and backward passes on a batch already
in memory: for psi the encoder on x and x' and the inverse model; for phi the target encoder
on x and x', psi on x, the forward model for every action, phi on x, the forward model on the
taken actions, and the backward of the two squared errors. The overhead is
``1 - bare / library`` (target: below 25 %).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from record import add_json_option, run_args, write_record

from torchrl_simmetric.config import collect_from_config, pretrain_settings_from_config
from torchrl_simmetric.data import load_dataset, make_dataset_env
from torchrl_simmetric.precision import autocast_context, resolve_autocast
from torchrl_simmetric.pretrain import build_encoder, multi_step_stage, single_step_stage
from torchrl_simmetric.pretrain.loop import train_stage

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def library_round(stage, steps: int, autocast: str | None, path: Path) -> float:
    """Steps/s of ``train_stage`` over ``steps`` more steps of ``stage`` (the loop's own
    ``steps_per_s`` of the window; the checkpoint it resumes from is loaded before the
    window starts and written after it ends)."""
    stage.total_steps += steps
    out = train_stage(
        stage,
        device=torch.device("cpu"),
        checkpoint_path=path,
        log_every=steps,
        checkpoint_every=steps,
        autocast=autocast,
        progress=False,
        resume=path.exists(),
    )
    return out["steps_per_s"]


def bare_round(fn, steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return steps / (time.perf_counter() - start)


def compare(stage, bare, steps: int, rounds: int, autocast: str | None, path: Path) -> tuple[float, float]:
    """Median steps/s of the library and of the bare passes over ``rounds`` alternating rounds
    (after one warm-up round of each), so that drifts of the machine's speed hit both alike."""
    stage.total_steps = 0
    library_round(stage, steps, autocast, path)
    bare_round(bare, steps)
    rates = [(library_round(stage, steps, autocast, path), bare_round(bare, steps)) for _ in range(rounds)]
    return statistics.median(r[0] for r in rates), statistics.median(r[1] for r in rates)


def bare_single_step(stage, batch, autocast: str | None):
    loss = stage.loss_module
    obs, nxt, action = batch["observation"], batch["next", "observation"], batch["action"]
    params = list(loss.parameters())

    def step():
        for p in params:
            p.grad = None
        with autocast_context(obs.device, autocast):
            z, z_next = loss.encoder_network(torch.cat((obs, nxt), 0)).chunk(2, 0)
            logits = loss.inverse_model(z, z_next)
        F.cross_entropy(logits.float(), action).backward()

    return step


def bare_multi_step(stage, batch, autocast: str | None, gamma: float):
    loss = stage.loss_module
    phi, psi, model = loss.encoder_network, loss.base_encoder, loss.forward_model
    target_phi = copy.deepcopy(phi).requires_grad_(False)
    obs, nxt, action = batch["observation"], batch["next", "observation"], batch["action"]
    n, num_actions = obs.shape[0], loss.num_actions
    every_action = torch.arange(num_actions).repeat_interleave(n)
    params = list(phi.parameters()) + list(model.parameters())

    def step():
        for p in params:
            p.grad = None
        with autocast_context(obs.device, autocast):
            with torch.no_grad():
                z_t, z_t_next = target_phi(torch.cat((obs, nxt), 0)).chunk(2, 0)
                base_latent = psi(obs).float()
                base = torch.cdist(base_latent, base_latent, p=1)
                pred_all = model(z_t.repeat(num_actions, 1), every_action).reshape(num_actions, n, -1).float()
                target = (1 - gamma) * base / base.mean() + gamma * torch.cdist(pred_all, pred_all, p=1).mean(0)
            z = phi(obs).float()
            pred = model(z_t, action)
        (F.mse_loss(torch.cdist(z, z, p=1), target) + F.mse_loss(pred.float(), z_t_next.float())).backward()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10, help="steps per round")
    parser.add_argument("--rounds", type=int, default=5, help="alternating timed rounds (after one warm-up round)")
    parser.add_argument("--env", default="nav2d", choices=["nav2d", "point_mass"])
    parser.add_argument("--transitions", type=int, default=20_000, help="size of the dataset collected for the run")
    add_json_option(parser)
    args = parser.parse_args()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(
            "pretrain",
            # the paper's Algorithm 1 (with the forward model P), whatever the env's default objective
            overrides=[f"env={args.env}", "objective=paper", f"num_transitions={args.transitions}", "progress=false"],
        )
    settings = pretrain_settings_from_config(cfg)
    used, reason = resolve_autocast("auto", torch.device("cpu"))
    print(f"autocast=auto (the recipe's default) would use {used} on this machine: {reason}")
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, env {args.env}, batch {settings.batch_size}, "
        f"median of {args.rounds} alternating rounds of {args.steps} steps"
    )
    figures = {
        "args": run_args(args),
        "autocast_auto": used,
        "batch_size": int(settings.batch_size),
        "stages": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        collect_from_config(cfg, tmp / "data", overwrite=True, device=torch.device("cpu"))
        rb = load_dataset(tmp / "data", batch_size=settings.batch_size)
        env = make_dataset_env(tmp / "data")
        shape = tuple(env.observation_spec["observation"].shape[-3:])
        num_actions = int(env.action_spec.space.n)
        batch = rb.sample()
        print(f"{'stage':>11} {'autocast':>8} {'library':>14} {'bare passes':>16} {'overhead':>9}")
        for autocast in (None, "bf16"):
            torch.manual_seed(0)
            psi = build_encoder(shape, settings.encoder)
            for name in ("single_step", "multi_step"):
                if name == "single_step":
                    stage = single_step_stage(settings.single_step, psi, num_actions, rb.sample)
                    bare = bare_single_step(stage, batch, autocast)
                else:
                    psi.eval().requires_grad_(False)
                    phi = build_encoder(shape, settings.encoder)
                    stage = multi_step_stage(settings.multi_step, phi, psi, num_actions, rb.sample)
                    bare = bare_multi_step(stage, batch, autocast, settings.multi_step.gamma)
                rate, bare_rate = compare(stage, bare, args.steps, args.rounds, autocast, tmp / f"{name}_{autocast}.pt")
                print(
                    f"{name:>11} {autocast or 'fp32':>8} {rate:>8.2f} steps/s {bare_rate:>10.2f} steps/s "
                    f"{100 * (1 - rate / bare_rate):>8.1f}%",
                    flush=True,
                )
                figures["stages"].setdefault(name, {})[autocast or "fp32"] = {
                    "library_steps_per_s": rate,
                    "bare_steps_per_s": bare_rate,
                    "overhead_pct": 100 * (1 - rate / bare_rate),
                }
    print("(overhead = 1 - library steps/s / bare steps/s; target < 25 %)")
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
