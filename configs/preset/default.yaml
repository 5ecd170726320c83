# @package _global_
# The default preset: the values written in each recipe's own config.
