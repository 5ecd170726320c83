# @package _global_
# phi's objective chosen by the fidelity measurements (issue 12; README "Fidelity"), Nav2D only,
# the default there since session 20 (configs/objective/nav2d.yaml): exact successor observations
# instead of P (eq. 2 without a model); one-obstacle pairs (the obstacle at L1 distance d from the
# agent with probability ~ 1/d) and one-move pairs as loss terms of their own with a log error
# (each pair's relative miss counts alike, however small its distance), on 32 samples' partners
# per batch; a 10x faster learner and target; a phi that starts near 0 (PyTorch's default init:
# its latents vary ~1e-3), so that it grows only the distances the targets ask for.
# objective=fidelity_mse is the previous default (mse pairs on uniform cells, weight 10).
#   python recipes/pretrain.py objective=fidelity
multi_step:
  steps: 500                # deviation (session 24; 300 in sessions 21-23): on 20 x 20 with the [z, z' - z] psi,
                            # worst |log2| over 4 runs 1.01 / 0.90 / 0.58 / 0.74 at 300 steps, 0.57 / 0.41 / 0.43 /
                            # 0.87 at 500; the whole run 17 min 24 s on an idle 2-core AMD EPYC (600: 20 min 20 s,
                            # over the 20-minute budget; README "Fidelity"), 14 min 7 s since session 25's
                            # chunked CPU pass (700 steps ~18 min, estimated: README "Past 600 phi steps").
                            # objective=paper: 2,300; paper: 500,000 (preset=paper)
  targets: successors       # deviation: paper latent_model
  lr: 1e-3                  # deviation: paper 1e-4
  tau: 0.05                 # deviation: paper 0.005
  init: torch               # PyTorch's default init (as objective=paper; the paper does not say)
  partners:
    obstacle: 0.0
    obstacle_near: 0.1      # deviation: paper none
    move: 0.1               # deviation: paper none
  partner_rows: 32          # pair terms on 32 of the 128 samples (a step ~3x cheaper than all)
  partner_loss: log         # deviation: paper none (the all-pairs term keeps eq. 3's mse)
