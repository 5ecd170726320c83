# @package _global_
# The default preset: each recipe's defaults (the settings dataclasses', torchrl_simmetric/schema.py).
