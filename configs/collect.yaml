# Collect an offline epsilon-greedy expert dataset (paper Sec. 5.2, appendix A.1).
#   python recipes/collect.py env=nav2d num_transitions=1_000_000 epsilon=0.5 out_dir=DIR
defaults:
  - _self_
  - env: nav2d
  - objective: null    # pretraining's phi objective, unused here: empty, so that preset=paper can name it
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

num_transitions: 1_000_000  # paper: 1,000,000 interactions
epsilon: ${env.dataset_epsilon}  # prob. of a uniform random action (paper: 0.5 Nav2D, 0.2 point mass)
num_envs: 1024              # worlds stepped at once by the batched env
frames_per_batch: 32_768    # transitions per collector batch (memory in flight)
seed: 0
device: cpu
out_dir: outputs/collect/${env.name}_${now:%Y-%m-%d_%H-%M-%S}
overwrite: false
progress: true

hydra:
  run:
    dir: .          # recipes write their own run folder (out_dir); Hydra adds none
  output_subdir: null
  job:
    chdir: false
