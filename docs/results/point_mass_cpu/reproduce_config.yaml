inits:
- multi_step
- single_step
- none
seeds:
- 0
- 1
- 2
- 3
- 4
n_jobs: 2
launcher: joblib
pretrain_overrides: []
dqn_overrides: []
seed: 0
device: cpu
progress: false
out_dir: /work/main/outputs/pm03
env:
  name: point_mass
  dataset_epsilon: 0.2
  grid_size: 5
  num_obstacles: 2
  min_goal_dist: 2
  max_steps: 30
  layout: random
  image_size: 32
  view_size: 5.0
  frame_stack: 2
  frame_skip: 10
  goal_radius: 0.5
num_transitions: 300000
single_step:
  steps: 1800
num_envs: 256
frames_per_batch: 16384
total_steps: 6000
exploration:
  eps_steps: 3000
collector:
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 1000
  episodes: 50
