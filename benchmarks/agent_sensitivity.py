"""How much of a Nav2D encoder's latent is the agent: a study of DQN inits.

For each pretraining run given (its encoders: psi, phi and, where trained, the autoencoder) and a
fresh encoder of the DQN's ``init=none`` (seed 0, the run's env), on 256 reset states of the run's
env (seed 5, goal channel shown, as the DQN sees them):

- ``move``: the mean l1 change of the latent when the agent takes one step (states where it
  moved; the distractors held where they were), over the mean l1 change between two random
  states. Near 0: the latent hardly tells where the agent is, which a Q-network must read;
- ``goal``: the same for masking the goal channel (the pretraining's view) instead of a move;
- ``constant_dims``: the share of latent dims that do not vary over the states.

    python benchmarks/agent_sensitivity.py RUN_DIR [RUN_DIR ...] [--names NAME ...] [--out FILE.json]

``--out`` writes the figures as JSON (per run, named by ``--names`` or its folder, per encoder),
for the docs' inline numbers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

import torchrl_simmetric.config  # noqa: F401 (registers the recipes' schema for compose)
from torchrl_simmetric import load_encoder
from torchrl_simmetric.dqn import DQNSettings
from torchrl_simmetric.dqn.run import DQNRun, make_encoder
from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.utils import atomic_write_json

ENCODERS = ("single_step", "multi_step", "autoencoder")


def _changes(encoder: torch.nn.Module, env_kwargs: dict, states: int = 256) -> dict[str, float]:
    env = Nav2DEnv(**env_kwargs, batch_size=(states,), seed=5)
    td = env.reset()
    obs = td["observation"]
    td["action"] = torch.randint(4, (states,), generator=torch.Generator().manual_seed(0))
    after = env.step(td)["next", "observation"]
    moved = (obs[:, 1] != after[:, 1]).flatten(1).any(1)
    before, after = obs[moved], after[moved].clone()
    if obs.shape[1] == 4:
        after[:, 3] = before[:, 3]  # only the agent moves
    masked = obs.clone()
    masked[:, 2] = -1.0
    with torch.no_grad():
        z, z_moved, z_masked, z_before = encoder(obs), encoder(after), encoder(masked), encoder(before)
    spread = float((z - z.roll(1, 0)).abs().sum(-1).mean())
    return {
        "move": float((z_moved - z_before).abs().sum(-1).mean()) / spread,
        "goal": float((z_masked - z).abs().sum(-1).mean()) / spread,
        "constant_dims": float((z.std(0) < 1e-6).float().mean()),
    }


def measure(run_dir: Path) -> dict[str, dict[str, float]]:
    summary = json.loads((run_dir / "summary.json").read_text())
    env_kwargs = summary["env"]["kwargs"]
    encoder_group = summary["config"]["encoder"]
    fresh, _ = make_encoder(
        DQNSettings(env_kwargs=env_kwargs, total_steps=1, seed=0), DQNRun(init="none", encoder=encoder_group)
    )
    rows = {"fresh": _changes(fresh, env_kwargs)}  # init=none, seed 0
    for kind in ENCODERS:
        if (run_dir / f"{kind}_encoder.pt").exists():
            rows[kind] = _changes(load_encoder(run_dir, kind), env_kwargs)
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--names", nargs="+", help="a name per run for the JSON (default: the folder's)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    names = args.names or [run.name for run in args.runs]
    if len(names) != len(args.runs):
        parser.error(f"--names takes one name per run: {len(args.runs)} runs, {len(names)} names")
    torch.manual_seed(0)
    results = {}
    print("| run | encoder | move / random pair | goal masked / random pair | constant dims |")
    print("|---|---|---|---|---|")
    for run, name in zip(args.runs, names):
        results[name] = rows = measure(run)
        for kind, row in rows.items():
            print(f"| {run} | {kind} | {row['move']:.3f} | {row['goal']:.3f} | {row['constant_dims']:.3f} |")
    if args.out:
        atomic_write_json(args.out, results)


if __name__ == "__main__":
    main()
