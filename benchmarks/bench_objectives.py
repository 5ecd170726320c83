"""Seconds per multi-step (phi) step of each objective variant, on one dataset and one psi,
side by side in one run, through the library's loop (``train_stage``: sampling and decoding
from disk, the loss, backward, Adam, the target update).

    python benchmarks/bench_objectives.py [--grid 20] [--steps 8] [--variants paper successors ...]
        [--json PATH]

The variants are override lists of ``configs/pretrain.yaml`` (see VARIANTS). psi is a fresh
encoder (its weights do not change the cost).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from bench_pretrain import CONFIGS, library_round
from hydra import compose, initialize_config_dir
from record import add_json_option, run_args, write_record

from torchrl_simmetric.config import collect_from_config, pretrain_settings_from_config
from torchrl_simmetric.data import load_dataset, make_dataset_env
from torchrl_simmetric.pretrain import build_encoder, multi_step_data, multi_step_stage, single_step_stage

#: Each phi variant is the paper's objective with the overrides named (Nav2D's default is now
#: objective=fidelity, so they name objective=paper first), or objective=fidelity itself.
VARIANTS = {
    "psi (single step)": None,
    "paper": ["objective=paper"],
    "successors": ["objective=paper", "multi_step.targets=successors"],
    "successors + pairs (all 128)": [
        "objective=paper",
        "multi_step.targets=successors",
        "multi_step.partners.obstacle=10",
        "multi_step.partners.move=10",
    ],
    "fidelity (pairs on 32)": ["objective=fidelity"],
    "coupled walk 4": ["objective=paper", "multi_step.targets=coupled_walk"],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid", type=int, default=20, help="Nav2D grid size")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per variant (after 3 warm-up steps)")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), help="names of VARIANTS to time")
    add_json_option(parser)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.grid} x {args.grid}, batch 128, fp32")
    figures = {"args": run_args(args), "batch_size": 128, "variants": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
            base = compose("pretrain", overrides=[f"env.grid_size={args.grid}", "num_transitions=20000"])
        collect_from_config(base, tmp / "data", overwrite=True, device=torch.device("cpu"))
        base_settings = pretrain_settings_from_config(base)
        env = make_dataset_env(tmp / "data")
        shape = tuple(env.observation_spec["observation"].shape[-3:])
        num_actions = int(env.action_spec.space.n)
        psi = build_encoder(shape, base_settings.encoder)
        for name in args.variants:
            overrides = VARIANTS[name]
            if overrides is None:
                rb = load_dataset(tmp / "data", batch_size=128)
                stage = single_step_stage(base_settings.single_step, psi, num_actions, rb.sample)
            else:
                with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
                    cfg = compose("pretrain", overrides=[f"env.grid_size={args.grid}", *overrides])
                settings = pretrain_settings_from_config(cfg)
                rb = load_dataset(tmp / "data", batch_size=128, **multi_step_data(settings.multi_step))
                phi = build_encoder(shape, settings.encoder)
                stage = multi_step_stage(
                    settings.multi_step, phi, psi.eval().requires_grad_(False), num_actions, rb.sample
                )
            stage.total_steps = 0
            library_round(stage, 3, None, tmp / f"{name}.pt")
            started = time.perf_counter()
            rate = library_round(stage, args.steps, None, tmp / f"{name}.pt")
            timed = time.perf_counter() - started
            print(f"{name:>30}: {1 / rate:6.2f} s/step ({timed:.0f} s timed)", flush=True)
            figures["variants"][name] = {"s_per_step": 1 / rate, "timed_s": timed}
            psi.requires_grad_(True).train()
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
