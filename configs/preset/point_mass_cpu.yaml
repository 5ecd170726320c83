# @package _global_
# The point mass, reduced for a 2-core CPU: a 5x5 arena with 2 obstacles, 32-pixel frames,
# 10 physics sub-steps per env step (the released code: 5) so that an episode is short (the
# expert needs ~10 steps), 300,000 transitions (epsilon 0.2), the default pretraining budget
# and 6,000 DQN steps per run. The paper needs ~200,000 DQN steps on the full task; on this
# budget the comparison is a smoke-level look, docs/point_mass.md says what it showed.
#   python recipes/reproduce.py preset=point_mass_cpu
defaults:
  - override /env: point_mass
env:
  grid_size: 5
  num_obstacles: 2
  min_goal_dist: 2
  max_steps: 30
  image_size: 32
  view_size: 5.0
  frame_skip: 10
num_transitions: 300_000
single_step:
  steps: 1_800            # paper: 500,000; the point mass keeps the psi budget of 0.2.0 (docs/point_mass.md)
num_envs: 256
frames_per_batch: 16_384
total_steps: 6_000        # DQN env steps per run
exploration:
  eps_steps: 3_000
collector:
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 1_000
  episodes: 50
