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
out_dir: /work/main/outputs/r27/repro_cpu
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
num_transitions: 1000000
total_steps: 10000
exploration:
  eps_steps: 4000
collector:
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 500
  episodes: 50
