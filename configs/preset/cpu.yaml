# @package _global_
# A reduced problem for a 2-core CPU with the released code's obstacle geometry (10 x 10, four 2 x 2
# obstacles) for every stage, and 10,000 DQN env steps a run; why these sizes: docs/envs.md.
# preset=cpu_1x1: the 1 x 1 obstacles.
env:
  grid_size: 10
  num_obstacles: 4
  obstacle_diameter: 2
  min_goal_dist: 5
  max_steps: 30
num_transitions: 1_000_000
total_steps: 10_000       # DQN env steps per run
exploration:
  eps_steps: 4_000
collector:                # DQN's collector (recipes/dqn_her.py)
  num_envs: 4
  steps_per_batch: 4
eval:
  every: 500
  episodes: 50
