# @package _global_
# The point mass, reduced for a 2-core CPU: an 8x8 arena with 6 obstacles, 48-pixel frames,
# 300,000 transitions (epsilon 0.2), the default pretraining budget (measured: 14 min here) and
# 10,000 DQN steps per run (PROVISIONAL: the DQN stage has not been run end to end yet, see
# CHANGELOG.md).
#   python recipes/reproduce.py preset=point_mass_cpu
defaults:
  - override /env: point_mass
env:
  grid_size: 8
  num_obstacles: 6
  min_goal_dist: 4
  max_steps: 80
  image_size: 48
  view_size: 5.0
num_transitions: 300_000
num_envs: 256
frames_per_batch: 16_384
total_steps: 10_000       # DQN env steps per run
exploration:
  eps_steps: 4_000
collector:
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 500
  episodes: 50
