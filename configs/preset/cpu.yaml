# @package _global_
# A reduced problem for a 2-core CPU (recipes/reproduce.py preset=cpu targets about an hour):
# a 10x10 Nav2D with 5 obstacles for every stage. PROVISIONAL: the DQN budget below has not
# yet been timed or checked end to end (see CHANGELOG.md).
env:
  grid_size: 10
  num_obstacles: 5
  min_goal_dist: 5
  max_steps: 30
num_transitions: 1_000_000
epsilon: 0.5
total_steps: 15_000       # DQN env steps per run
collector:                # DQN's collector (recipes/dqn_her.py)
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 1_000
  episodes: 50
