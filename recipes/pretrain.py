"""Pretrain the single-step encoder psi (inverse dynamics) and the multi-step encoder phi
(recursive state similarity metric), then analyse what they attend to.

    python recipes/pretrain.py [dataset=DATASET_DIR] out_dir=RUN_DIR [preset=paper] [resume=true]

Load the encoders with ``torchrl_simmetric.load_encoder(RUN_DIR, "single_step" | "multi_step")``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from torchrl_simmetric.pretrain import run_pretraining


@hydra.main(config_path="../configs", config_name="pretrain", version_base="1.3")
def main(cfg: DictConfig) -> None:
    # Steps, each in torchrl_simmetric.pretrain.run_pretraining:
    # 1. data (a dataset folder, or one collected first), 2. psi by inverse dynamics,
    # 3. phi by the recursive metric on frozen psi, 4. attention + corridor analysis, 5. summary.
    summary = run_pretraining(cfg)
    ss, ms = summary["single_step"], summary["multi_step"]
    print(
        f"single-step: accuracy {ss.get('accuracy', float('nan')):.3f} after {ss['steps']} steps; "
        f"multi-step: loss_metric {ms.get('loss_metric', float('nan')):.4g} after {ms['steps']} steps; "
        f"{summary['wall_s']:.0f} s"
    )
    print(f"wrote encoders, logs, figures and summary.json to {cfg.out_dir}")


if __name__ == "__main__":
    main()
