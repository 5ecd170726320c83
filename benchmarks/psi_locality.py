"""psi's locality against its budget: how far psi reaches (far / near) and what the exact metric of
eq. 2 on that psi makes of the corridor (Fig. 4's ratio) after N inverse-dynamics steps.

    python benchmarks/psi_locality.py DATASET [--budgets 250 1000 4000] [--loss library|released]
        [--seed 0] [--states 4] [--out locality.json]

``--loss library``: this library's psi (the [z, z' - z] inverse model, lr 5e-4, Kaiming init,
cross-entropy only). ``--loss released``: the released code's (the [z, z'] inverse model, + 0.8 x
latent forward MSE, PyTorch's default init; lr 2e-4, the paper's). One psi is trained through the
budgets in turn (each continues the last from its checkpoint); after each, the yardstick
(:func:`~torchrl_simmetric.analysis.report.yardstick_report`, psi's side only) gives psi's far /
near (obstacle attention at L1 6-8 over L1 1, in move units) with the exact metric's own, and
the exact metric's Fig. 4 outside / blocking ratio. The paper's Fig. 3 psi attends to the cells
next to the agent: a local psi has far / near near 0.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_simmetric.analysis.report import yardstick_report
from torchrl_simmetric.data import load_dataset, make_dataset_env
from torchrl_simmetric.modules.io import build_encoder
from torchrl_simmetric.pretrain.loop import train_stage
from torchrl_simmetric.pretrain.settings import SingleStepSettings
from torchrl_simmetric.pretrain.stages import single_step_stage
from torchrl_simmetric.utils import atomic_write_json

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
LOSSES = {
    "library": (SingleStepSettings(lr=5e-4, head_inputs="difference", forward_coef=0.0), "kaiming"),
    "released": (SingleStepSettings(lr=2e-4, head_inputs="pair", forward_coef=0.8), "torch"),
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset")
    parser.add_argument("--budgets", type=int, nargs="+", default=[250, 1000, 4000])
    parser.add_argument("--loss", choices=sorted(LOSSES), default="library")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--states", type=int, default=4, help="yardstick states (each a few exact solves)")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    rb = load_dataset(args.dataset, batch_size=args.batch_size)
    env = make_dataset_env(args.dataset)
    shape = tuple(env.observation_spec["observation"].shape[-3:])
    settings, init = LOSSES[args.loss]
    encoder_cfg = OmegaConf.to_container(OmegaConf.load(CONFIGS / "encoder" / "nav2d.yaml"))
    psi = build_encoder(shape, {**encoder_cfg, "init": init})
    rows = []
    print(f"psi ({args.loss} loss) on {args.dataset}: steps | accuracy | psi far/near | exact far/near | exact Fig. 4")
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = Path(tmp) / "single_step.pt"
        for budget in sorted(args.budgets):
            started = time.perf_counter()
            stage = single_step_stage(
                SingleStepSettings(**{**vars(settings), "steps": budget, "stop_accuracy": None}),
                psi,
                int(env.action_spec.space.n),
                rb.sample,
            )
            record = train_stage(
                stage, device=torch.device("cpu"), checkpoint_path=checkpoint, resume=True, progress=False
            )
            psi.eval()
            y = yardstick_report(
                {"single_step": psi, "multi_step": psi}, rb.meta["env"]["kwargs"], num_states=args.states
            )
            psi.train()
            row = {
                "steps": budget,
                "accuracy": record.get("accuracy"),
                "psi_far_near": y["psi_far_near"],
                "exact_far_near": y["exact_far_near"],
                "exact_fig4": y["corridor"]["exact"],
                "psi_rel": y["psi_rel"],
                "exact_rel": y["exact_rel"],
                "seconds": round(time.perf_counter() - started, 1),
            }
            rows.append(row)
            print(
                f"{budget} | {row['accuracy']:.3f} | {row['psi_far_near']:.3f} | {row['exact_far_near']:.3f} | "
                f"{row['exact_fig4']:.3f} ({row['seconds']:.0f} s)",
                flush=True,
            )
    if args.out:
        atomic_write_json(args.out, {"loss": args.loss, "dataset": str(args.dataset), "seed": args.seed, "rows": rows})


if __name__ == "__main__":
    main()
