# @package _global_
# phi's objective on Nav2D when none is named (`objective: ${env}` in configs/pretrain.yaml):
# the one chosen by the fidelity measurements (docs/fidelity.md): configs/objective/fidelity.yaml.
defaults:
  - fidelity
