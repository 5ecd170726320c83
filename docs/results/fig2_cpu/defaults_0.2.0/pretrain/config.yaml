dataset: null
num_transitions: 1000000
epsilon: 0.5
num_envs: 1024
frames_per_batch: 32768
batch_size: 128
single_step:
  steps: 1800
  lr: 0.0005
  forward_coef: 0.0
  head_inputs: difference
  stop_accuracy: 0.97
  from_run: null
multi_step:
  steps: 500
  lr: 0.001
  tau: 0.05
  gamma: 0.75
  action_reduction: mean
  pairs: all
  distance_loss: mse
  transition: deterministic
  targets: successors
  walk_steps: 4
  walk_groups: 1
  init: torch
  reset_model_every: null
  partners:
    obstacle: 0.0
    obstacle_near: 0.1
    move: 0.1
  partner_rows: 32
  partner_loss: log
  relative_floor: 0.001
  base_scale: batch_mean
autocast: auto
log_every: 50
checkpoint_every: 250
logger: csv
analysis:
  enabled: true
  num_states: 48
  tsne_states: 600
  exact_states: 4
  exact_cells_per_distance: 2
  yardstick_every: 100
seed: 0
device: cpu
out_dir: /work/main/outputs/r27/repro_cpu/pretrain
resume: false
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
encoder:
  latent_dim: 128
  hidden_channels:
  - 64
  - 64
  - 64
  - 96
  - 96
  kernel_sizes:
  - 1
  - 1
  - 1
  - 3
  - 3
  - 3
  pool_after:
  - 1
  - 1
  - 1
  - 2
  - 2
  - 1
  coordinates: absolute
  agent_gain: 1.0
  init: kaiming
  data_init: false
total_steps: 10000
exploration:
  eps_steps: 4000
collector:
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 500
  episodes: 50
