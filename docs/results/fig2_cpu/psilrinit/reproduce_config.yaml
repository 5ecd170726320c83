inits:
- multi_step
- single_step
seeds:
- 0
- 1
- 2
- 3
- 4
n_jobs: 1
launcher: joblib
pretrain_overrides:
- dataset=/work/main/outputs/data_cpu
- single_step.steps=1000
- single_step.stop_accuracy=null
- single_step.forward_coef=0.8
- single_step.lr=2e-4
- encoder.init=torch
- autocast=none
dqn_overrides:
- autocast=none
seed: 0
pretrain_per_seed: false
device: cpu
progress: false
out_dir: outputs/psilrinit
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
