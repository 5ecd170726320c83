inits:
- multi_step
- single_step
- none
seeds:
- 0
- 1
n_jobs: 1
launcher: joblib
pretrain_overrides:
- dataset=/work/main/outputs/data_cpu
dqn_overrides: []
seed: 0
device: cpu
out_dir: /work/main/outputs/released
progress: false
env:
  name: nav2d
  dataset_epsilon: 0.5
  grid_size: 10
  num_obstacles: 4
  obstacle_diameter: 2
  min_goal_dist: 5
  max_steps: 30
  layout: random
  distractors: 0
  distractor_noise: 0.0
multi_step:
  targets: latent_model
  lr: 0.0001
  tau: 0.005
  init: torch
  partners:
    obstacle: 0.0
    obstacle_near: 0.0
    move: 0.0
  partner_rows: null
  partner_loss: null
  base_scale: none
num_transitions: 1000000
total_steps: 10000
exploration:
  eps_steps: 10000
  schedule: exponential
collector:
  num_envs: 1
  steps_per_batch: 1
eval:
  every: 500
  episodes: 50
encoder:
  init: torch
single_step:
  forward_coef: 0.8
  head_inputs: pair
  stop_accuracy: null
  lr: 0.0002
latent_scale: none
buffer:
  her_mode: stored
warmup_steps: 0
updates_per_step: 1.0
