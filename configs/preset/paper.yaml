# @package _global_
# The paper's settings (appendix A), for a GPU: 1,000,000 transitions (epsilon 0.5 on Nav2D),
# 500,000 steps for each encoder, the paper's unnormalised base distance.
num_transitions: 1_000_000
epsilon: 0.5
single_step:
  steps: 500_000
multi_step:
  steps: 500_000
  base_scale: none
checkpoint_every: 10_000
log_every: 500
