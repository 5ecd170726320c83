"""The paper's Fig. 2 comparison end to end: data, psi and phi, DQN+HER for init in
{multi_step, single_step, none} x seeds, figure2.png, results.md / results.json.

    python recipes/reproduce.py preset=cpu      # a reduced problem for a 2-core CPU
    python recipes/reproduce.py preset=paper device=cuda
    python recipes/reproduce.py 'preset=[cpu,released]'   # the released code's choices, CPU-sized
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_simmetric.config import reproduce_settings_from_config
from torchrl_simmetric.reproduce import run_reproduce


def preset_choice() -> str:
    """The preset as given, passed on to every stage: a name, or a list such as
    ``[cpu,released]`` (Hydra records no single choice for a list)."""
    hydra_cfg = HydraConfig.get()
    for override in hydra_cfg.overrides.task:
        key, _, value = override.partition("=")
        if key.lstrip("+~") == "preset":
            return value.replace(" ", "")
    return hydra_cfg.runtime.choices.get("preset") or "default"


@hydra.main(config_path="../configs", config_name="reproduce", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_reproduce(reproduce_settings_from_config(cfg, preset_choice()))


if __name__ == "__main__":
    main()
