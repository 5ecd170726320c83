# @package _global_
# The paper's settings (appendix A): 1,000,000 transitions, epsilon 0.5 on Nav2D.
num_transitions: 1_000_000
epsilon: 0.5
