"""The paper's Fig. 2 comparison end to end: data, psi and phi, DQN+HER for init in
{multi_step, single_step, none} x seeds, figure2.png, results.md / results.json.

    python recipes/reproduce.py preset=cpu      # a reduced problem for a 2-core CPU
    python recipes/reproduce.py preset=paper device=cuda
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_simmetric.config import reproduce_settings_from_config
from torchrl_simmetric.reproduce import run_reproduce


@hydra.main(config_path="../configs", config_name="reproduce", version_base="1.3")
def main(cfg: DictConfig) -> None:
    preset = HydraConfig.get().runtime.choices.get("preset", "default")
    run_reproduce(reproduce_settings_from_config(cfg, preset))


if __name__ == "__main__":
    main()
