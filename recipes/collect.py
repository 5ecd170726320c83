"""Collect an offline epsilon-greedy expert dataset into a TorchRL replay buffer on disk.

    python recipes/collect.py env=nav2d num_transitions=1_000_000 epsilon=0.5 out_dir=DIR

Load it back with ``torchrl_simmetric.data.load_dataset(DIR)``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from torchrl_simmetric.config import collect_from_config
from torchrl_simmetric.data import load_dataset_meta


@hydra.main(config_path="../configs", config_name="collect", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out_dir = collect_from_config(cfg, cfg.out_dir, overwrite=bool(cfg.overwrite))
    meta = load_dataset_meta(out_dir)
    print(
        f"wrote {meta['num_transitions']:,} transitions ({meta['num_episodes']:,} episodes, "
        f"{meta['bytes_on_disk'] / meta['num_transitions']:.1f} bytes each) in "
        f"{meta['collection_seconds']:.1f} s to {out_dir}"
    )


if __name__ == "__main__":
    main()
