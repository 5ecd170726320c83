# @package _global_
# The reduced problem preset=cpu was before 0.2.0: a 10x10 Nav2D with five 1 x 1 obstacles (~5 %
# of cells blocked, ~3 % of episodes need a detour) for every stage; the encoders keep the default
# pretraining budget; each DQN run gets 10,000 env steps, so epsilon anneals over its first 4,000.
env:
  grid_size: 10
  num_obstacles: 5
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
