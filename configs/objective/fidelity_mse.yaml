# @package _global_
# An earlier Nav2D default (docs: fidelity), kept by name to repeat the numbers measured with it
# (an earlier cpu-preset Fig. 2 among them); Nav2D only:
# exact successor observations instead of P (eq. 2 without a model), one-obstacle and one-move
# pairs as loss terms of their own (weight 10 each, on 32 samples' partners per batch), a
# 10x faster learner and target, and a phi that starts near 0 (PyTorch's default init: its
# latents vary ~1e-3), so that it grows only the distances the targets ask for.
# Replaced as the default by configs/objective/fidelity.yaml (log pair error, pairs near the agent).
#   python recipes/pretrain.py objective=fidelity_mse
multi_step:
  steps: 600                # deviation: paper 500,000 (preset=paper); docs/fidelity.md
  targets: successors       # deviation: paper latent_model
  lr: 1e-3                  # deviation: paper 1e-4
  tau: 0.05                 # deviation: paper 0.005
  init: torch               # PyTorch's default init (as objective=paper; the paper does not say)
  partners:
    obstacle: 10.0          # deviation: paper none
    obstacle_near: 0.0
    move: 10.0              # deviation: paper none
  partner_rows: 32          # pair terms on 32 of the 128 samples (cheaper steps; docs/fidelity.md)
  partner_loss: null        # the pair terms' error: as distance_loss (mse)
