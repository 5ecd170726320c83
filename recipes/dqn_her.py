"""Double DQN + hindsight experience replay on Nav2D or the point mass, the Q-network's encoder initialised from
a pretraining run (multi-step phi, single-step psi) or at random.

    python recipes/dqn_her.py init=multi_step encoder_path=RUN_DIR total_steps=100_000 seed=0 out_dir=DIR

Writes DIR/summary.json (env_steps, final_success_rate, eval_success_rate, wall_s, ...).
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from torchrl_simmetric.config import run_dqn_her_from_config


@hydra.main(config_path="../configs", config_name="dqn_her", version_base="1.3")
def main(cfg: DictConfig) -> None:
    # The config becomes DQNSettings + DQNRun in torchrl_simmetric.config; then, in
    # torchrl_simmetric.dqn.run_dqn_her: 1. build the encoder and the parts (each checks its
    # inputs), 2. collector + epsilon-greedy QValueActor + HER buffer + DQNLoss + SoftUpdate loop,
    # 3. summary.json.
    summary = run_dqn_her_from_config(cfg)
    print(
        f"{summary['env_steps']:,} env steps: success over the last 100 episodes "
        f"{summary['final_success_rate']:.3f}, greedy evaluation {summary['eval_success_rate']:.3f}, "
        f"{summary['wall_s']:.0f} s"
    )
    print(f"wrote summary.json, history.json, logs and config.yaml to {cfg.out_dir}")


if __name__ == "__main__":
    main()
