# Collect an offline epsilon-greedy expert dataset (paper Sec. 5.2, appendix A.1).
#   python recipes/collect.py env=nav2d num_transitions=1_000_000 epsilon=0.5 out_dir=DIR
# Every key and its default come from torchrl_simmetric.data.CollectionSettings and collect_dataset
# (collect_schema: torchrl_simmetric/schema.py); print them all with: python recipes/collect.py --cfg job
defaults:
  - collect_schema
  - _self_
  - env: nav2d
  - objective: null    # pretraining's phi objective, unused here: empty, so that preset=paper can name it
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

epsilon: ${env.dataset_epsilon}  # the env's offline-data epsilon (paper A.1: 0.5 Nav2D, 0.2 point mass)
out_dir: outputs/collect/${env.name}_${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: .          # recipes write their own run folder (out_dir); Hydra adds none
  output_subdir: null
  job:
    chdir: false
