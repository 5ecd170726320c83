# @package _global_
# A reduced problem for a 2-core CPU, with the released code's obstacle geometry: a 10 x 10 Nav2D with
# four 2 x 2 obstacles (~14 % of cells blocked, ~8 % of episodes need a detour; the released 20 x 20
# with fifteen: ~13 %, ~12 %), for every stage. Chosen by the no-pretraining curve: at 10,000 env steps
# it still succeeds in under 80 % of training episodes. Each DQN run gets 10,000 env steps, so epsilon
# anneals over its first 4,000 (the paper: 10,000 of >= 100,000). preset=cpu_1x1: the 1 x 1 obstacles.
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
