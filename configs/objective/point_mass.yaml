# @package _global_
# phi's objective on the point mass when none is named (`objective: ${env}` in configs/pretrain.yaml):
# the paper's (configs/objective/paper.yaml). objective=fidelity's pair terms need Nav2D's
# tabular partners, which the point mass does not have.
defaults:
  - paper
