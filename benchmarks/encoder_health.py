"""How alive a FRESH CoordConvEncoder's latent is, for its two fresh-weight schemes.

For ``init="kaiming"`` (He-normal, zero biases: the default), ``init="torch"`` (PyTorch's
default layer init) and ``kaiming + data`` (the Kaiming encoder after
``CoordConvEncoder.init_from_data_`` on 256 OTHER states of the same env: the rows measure it on
states it did not see), over a few seeds of the weights, on one fixed batch of states of each
kind of observation:

- ``nav2d``: ``Nav2DEnv(batch_size=[256], seed=0).reset()`` (configs/env/nav2d.yaml, whose
  values are the constructor's defaults), encoder configs/encoder/nav2d.yaml;
- ``point_mass``: the project's ``EgocentricPointMassEnv`` with the ``point_mass_cpu`` preset's
  env settings (32 x 32 frames), reset with ``batch_size=[256], seed=0``, encoder
  configs/encoder/point_mass.yaml;
- ``dmc``: DMControl point_mass pixels, 256 states of random rollouts of
  ``examples/dmc_point_mass.py``'s env (its defaults: 64 x 64, 2 frames), with
  configs/encoder/point_mass.yaml and with the example's lighter encoder.

It prints one table: the fraction of latent dims that are constant over the states
(std < 1e-6: dead for every one of them), the median and min over dims of the per-dim std over
states, the min over the other (live) dims, and the latent's mean absolute value (its scale,
against which the stds read); each as the mean over seeds, with the range over seeds after it.

    MUJOCO_GL=egl python benchmarks/encoder_health.py [--seeds 3] [--states 256] [--json PATH]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # the dmc rows render with MuJoCo, headless

import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from record import add_json_option, run_args, write_record  # noqa: E402 (benchmarks/record.py)

from torchrl_simmetric.config import env_kwargs  # noqa: E402
from torchrl_simmetric.envs import EgocentricPointMassEnv, Nav2DEnv  # noqa: E402
from torchrl_simmetric.modules import CoordConvEncoder  # noqa: E402
from torchrl_simmetric.modules.encoder import INITS  # noqa: E402
from torchrl_simmetric.pretrain import build_encoder  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: A latent dim whose std over the states is below this is constant ("dead").
CONSTANT = 1e-6


def compose_cfg(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("pretrain", overrides=overrides)


def load_example():
    """examples/dmc_point_mass.py as a module (its make_env and ENCODER)."""
    spec = importlib.util.spec_from_file_location("dmc_point_mass", ROOT / "examples" / "dmc_point_mass.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def observation_sets(states: int):
    """``[(observation kind, encoder name, observations [2 * states, ...], encoder config), ...]``:
    the first half is measured, the second feeds ``init_from_data_``."""
    sets = []
    nav_cfg = compose_cfg(["env=nav2d"])
    nav = Nav2DEnv(**env_kwargs(nav_cfg.env), batch_size=[2 * states], seed=0).reset()["observation"]
    sets.append(("nav2d", "encoder/nav2d.yaml", nav, OmegaConf.to_container(nav_cfg.encoder)))

    pm_cfg = compose_cfg(["env=point_mass", "preset=point_mass_cpu"])
    pm_encoder = OmegaConf.to_container(pm_cfg.encoder)
    pm = EgocentricPointMassEnv(**env_kwargs(pm_cfg.env), batch_size=[2 * states], seed=0).reset()["observation"]
    sets.append(("point_mass (point_mass_cpu)", "encoder/point_mass.yaml", pm, pm_encoder))

    try:
        example = load_example()
    except ImportError as err:  # no dm_control: the table without its rows
        print(f"(no dmc rows: {err})")
        return sets
    args = example.parse_args([])
    env = example.make_env(args, seed=0)
    torch.manual_seed(0)  # the rollout's random actions
    dmc = env.rollout(2 * states, break_when_any_done=False)["pixels"]  # [2 * states, 6, 64, 64] uint8
    dmc = dmc[torch.randperm(len(dmc))]  # the init's half and the measured half from the whole rollout
    sets.append(("dmc point_mass (example)", "encoder/point_mass.yaml", dmc, pm_encoder))
    light = {**example.ENCODER, "latent_dim": args.latent_dim, "init": "kaiming"}
    sets.append(("dmc point_mass (example)", "example's ENCODER", dmc, light))
    return sets


@torch.no_grad()
def health(encoder: CoordConvEncoder, observations: torch.Tensor, chunk: int = 64) -> tuple[float, ...]:
    """Over ``observations``: (fraction of constant dims, median per-dim std, min per-dim std,
    min per-dim std of the other dims, mean |latent|)."""
    z = torch.cat([encoder(observations[i : i + chunk]) for i in range(0, len(observations), chunk)]).double()
    std = z.std(0)
    live = std[std >= CONSTANT]
    live_min = float(live.min()) if live.numel() else 0.0
    return (
        float((std < CONSTANT).double().mean()),
        float(std.median()),
        float(std.min()),
        live_min,
        float(z.abs().mean()),
    )


def cell(values: list[float], fmt: str) -> str:
    mean = sum(values) / len(values)
    return f"{mean:{fmt}} ({min(values):{fmt}}-{max(values):{fmt}})"


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds of the fresh weights")
    p.add_argument("--states", type=int, default=256, help="states of each kind")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    add_json_option(p)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    rows = []
    for kind, encoder_name, both, cfg in observation_sets(args.states):
        observations, init_batch = both[: args.states], both[args.states :]
        shape = tuple(observations.shape[1:])
        for init in (*INITS, "kaiming + data"):
            stats = []
            for seed in range(args.seeds):
                torch.manual_seed(seed)
                encoder = build_encoder(shape, cfg, init=init.split(" ")[0])
                if init.endswith("data"):
                    encoder.init_from_data_(init_batch)
                stats.append(health(encoder, observations))
            const, median, minimum, live_min, scale = (list(v) for v in zip(*stats))
            rows.append(
                dict(
                    observations=kind,
                    shape=shape,
                    encoder=encoder_name,
                    init=init,
                    constant=const,
                    median_std=median,
                    min_std=minimum,
                    live_min_std=live_min,
                    mean_abs=scale,
                )
            )

    title = (
        f"Fresh CoordConvEncoder latents over {args.states} states, {args.seeds} weight seeds "
        f"(mean over seeds, range in parentheses; constant: std < {CONSTANT:g}):"
    )
    columns = ["observations", "shape", "encoder", "init", "constant dims", "median std", "min std"]
    lines = [
        "| " + " | ".join([*columns, "min std, live dims", "mean abs"]) + " |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['observations']} | {'x'.join(map(str, r['shape']))} | {r['encoder']} | {r['init']} | "
            f"{cell(r['constant'], '.2f')} | {cell(r['median_std'], '.1e')} | {cell(r['min_std'], '.1e')} | "
            f"{cell(r['live_min_std'], '.1e')} | {cell(r['mean_abs'], '.1e')} |"
        )
    print(f"\n{title}\n\n" + "\n".join(lines))
    if args.json:  # the table as printed, and the rows it is made of
        write_record(args.json, {"args": run_args(args), "title": title, "table": "\n".join(lines), "rows": rows})
    return rows


if __name__ == "__main__":
    main()
