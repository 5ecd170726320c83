# Nav2DEnv constructor arguments (paper Sec. 5.1; authors' released code where the paper is silent).
name: nav2d
dataset_epsilon: 0.5    # of the offline datasets (paper A.1); not a constructor argument
grid_size: 20
num_obstacles: 15
obstacle_diameter: 1   # a d x d square; the released code's diameter=1 paints 2x2 (use 2 for that)
min_goal_dist: 10
max_steps: 50
layout: random         # or: corridor (paper Fig. 4), or any registered layout
distractors: 0         # moving objects the agent cannot affect, in a fourth channel (paper: none); docs/distractors.md
distractor_noise: 0.0  # per-cell, per-step probability that the distractor channel is on (paper: none)
