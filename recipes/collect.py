"""Collect an offline epsilon-greedy expert dataset into a TorchRL replay buffer on disk.

    python recipes/collect.py env=nav2d num_transitions=1_000_000 epsilon=0.5 out_dir=DIR

Load it back with ``torchrl_simmetric.data.load_dataset(DIR)``.
"""
from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_simmetric.config import env_kwargs, resolve_device, to_yaml
from torchrl_simmetric.data import collect_dataset, load_dataset_meta


@hydra.main(config_path="../configs", config_name="collect", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out_dir = collect_dataset(
        cfg.out_dir,
        env_name=cfg.env.name,
        env_kwargs=env_kwargs(cfg.env),
        num_transitions=int(cfg.num_transitions),
        epsilon=float(cfg.epsilon),
        num_envs=int(cfg.num_envs),
        frames_per_batch=int(cfg.frames_per_batch),
        seed=int(cfg.seed),
        device=resolve_device(cfg.device),
        overwrite=bool(cfg.overwrite),
        progress=bool(cfg.progress),
        extra_files={"config.yaml": to_yaml(cfg)},
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    meta = load_dataset_meta(out_dir)
    print(
        f"wrote {meta['num_transitions']:,} transitions ({meta['num_episodes']:,} episodes, "
        f"{meta['bytes_on_disk'] / meta['num_transitions']:.1f} bytes each) in "
        f"{meta['collection_seconds']:.1f} s to {out_dir}"
    )


if __name__ == "__main__":
    main()
