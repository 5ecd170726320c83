# EgocentricPointMassEnv constructor arguments (paper Sec. 5.1; the released code where the
# paper is silent: 8 acceleration actions, frame skip 5, 120 steps, goal radius 0.5, 2 stacked
# frames). The arena size and obstacle count are not given by the paper: ours.
name: point_mass
dataset_epsilon: 0.2    # of the offline datasets (paper A.1); not a constructor argument
grid_size: 10
num_obstacles: 10
min_goal_dist: 5
max_steps: 120
layout: random
image_size: 64          # the released code rendered 80x80
view_size: 6.0          # cells across the egocentric window
frame_stack: 2
frame_skip: 5
goal_radius: 0.5
