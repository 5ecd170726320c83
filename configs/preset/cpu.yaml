# @package _global_
# A reduced problem for a 2-core CPU. Collection is cheap, so the dataset stays paper-sized.
num_transitions: 1_000_000
epsilon: 0.5
