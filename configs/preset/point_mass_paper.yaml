# @package _global_
# The point mass at the paper's settings (appendix A), for a GPU: 1,000,000 transitions
# (epsilon 0.2), 500,000 steps per encoder with the paper's unnormalised base distance, and
# DQN+HER with one env, batch 32, one update per step.
#   python recipes/reproduce.py preset=point_mass_paper device=cuda
defaults:
  - override /env: point_mass
  - override /objective: paper   # phi as the paper trains it (the point mass's default too)
num_transitions: 1_000_000
num_envs: 256
single_step:
  steps: 500_000
  lr: 2e-4                  # the paper's (the recipe's default: 5e-4)
  stop_accuracy: null       # all steps, as the paper
  head_inputs: pair         # the paper's inverse model reads [z, z'] (the recipe's default: difference)
  forward_coef: 0.0         # the paper's psi loss has no latent forward term (the recipe's default: 0.8)
multi_step:
  steps: 500_000
  base_scale: none
checkpoint_every: 10_000
log_every: 500
total_steps: 500_000      # DQN env steps per run
collector:
  num_envs: 1
  steps_per_batch: 1
eval:
  every: 10_000
  episodes: 100
latent_scale: none          # the paper: the DQN takes the encoder's latents as they are
