# @package _global_
# A reduced problem for a 2-core CPU: the recipes' own defaults are sized for it.
num_transitions: 1_000_000
epsilon: 0.5
