# @package _global_
# phi's objective chosen by the fidelity measurements (docs: fidelity), Nav2D only, the default
# there (configs/objective/nav2d.yaml): exact successor observations
# instead of P (eq. 2 without a model); one-obstacle pairs (the obstacle at L1 distance d from the
# agent with probability ~ 1/d) and one-move pairs as loss terms of their own with a log error
# (each pair's relative miss counts alike, however small its distance), on 32 samples' partners
# per batch; a 10x faster learner and target; a phi that starts near 0 (PyTorch's default init:
# its latents vary ~1e-3), so that it grows only the distances the targets ask for.
# objective=fidelity_mse is the previous default (mse pairs on uniform cells, weight 10).
#   python recipes/pretrain.py objective=fidelity
multi_step:
  steps: 500                # deviation: paper 500,000 (preset=paper); objective=paper: 2,300 (docs: fidelity)
  targets: successors       # deviation: paper latent_model
  lr: 1e-3                  # deviation: paper 1e-4
  tau: 0.05                 # deviation: paper 0.005
  init: torch               # PyTorch's default init (as objective=paper; the paper does not say)
  partners:
    obstacle: 0.0
    obstacle_near: 0.1      # deviation: paper none
    move: 0.1               # deviation: paper none
  partner_rows: 32          # pair terms on 32 of the 128 samples (cheaper steps; docs/fidelity.md)
  partner_loss: log         # deviation: paper none (the all-pairs term keeps eq. 3's mse)
