# @package _global_
# The authors' released code (github.com/kvablack/nav2d-representation) where it differs from this
# library's defaults; sizes and budgets stay those of the other presets, so it combines with them:
# preset=[cpu,released]. Where the paper states a value the released code contradicts, the paper's
# stands (noted "paper stands"). Each line is also an override of its own.
defaults:
  - override /objective: paper   # phi: the latent forward model P (the released code's and the paper's)
env:
  obstacle_diameter: 2      # released: each obstacle a 2 x 2 block (its obstacle_diameter=1)
encoder:
  init: torch               # released: PyTorch's default init (this library: kaiming)
single_step:
  forward_coef: 0.8         # released: + 0.8 x latent forward MSE in psi's loss (the paper: none)
  head_inputs: pair         # released and paper: the inverse model reads [z, z']
  stop_accuracy: null       # released: a fixed budget (40 epochs), no early stop
  lr: 2e-4                  # paper stands (released: 1e-3)
multi_step:
  base_scale: none          # released: C never normalised (this library: C / batch mean)
  # gamma: 0.75, paper stands (released: 0.99, multi_step.gamma=0.99)
# side_by_side: false, paper stands: psi first, then phi (released: side_by_side=true, C from the psi being trained)
latent_scale: none          # released: the DQN takes the encoder's latents as they are
exploration:
  schedule: exponential     # released: 0.2 + 0.7 exp(-t / 10,000) (the paper: linear over 10,000)
  eps_steps: 10_000
buffer:
  her_mode: stored          # released: one relabelled copy of each episode, cut at its first arrival
warmup_steps: 0             # released: learns from the first transition
collector:                  # released: one env, one update per env step
  num_envs: 1
  steps_per_batch: 1
updates_per_step: 1.0
# env steps per run: released 1,000,000 (total_steps=1_000_000); the size presets set their own
