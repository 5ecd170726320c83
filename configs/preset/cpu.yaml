# @package _global_
# A reduced problem for a 2-core CPU: `python recipes/reproduce.py preset=cpu` runs in 1-2 hours
# (see README.md for the measured time). A 10x10 Nav2D with 5 obstacles for every
# stage; the encoders keep the default pretraining budget; each DQN run gets 10,000 env steps,
# so epsilon anneals over its first 4,000 (the paper: 10,000 of >= 100,000).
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
