# Pretrain the single-step encoder psi, then the multi-step encoder phi (paper Sec. 4, app. A.2).
#   python recipes/pretrain.py [dataset=DATASET_DIR] out_dir=RUN_DIR
# The default: Nav2D 20 x 20, psi 1,000 steps, then objective=fidelity (500 phi steps); its time on
# the reference CPU is on the docs' pretraining page. preset=paper: the paper's settings and budget.
# Every key and its default come from the settings dataclasses (pretrain_schema: torchrl_simmetric/schema.py,
# torchrl_simmetric/pretrain/settings.py, where each says what it means and the paper's value);
# print them all with: python recipes/pretrain.py --cfg job
defaults:
  - pretrain_schema
  - _self_
  - env: nav2d
  - encoder: ${env}     # the architecture: configs/encoder/<env>.yaml
  - objective: ${env}   # phi's objective: nav2d -> fidelity, point_mass -> paper (configs/objective/);
                        # objective=paper | fidelity | fidelity_mse names one (fidelity*: Nav2D only)
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

epsilon: ${env.dataset_epsilon}  # when collecting: the env's offline-data epsilon (paper A.1)
out_dir: outputs/pretrain/${env.name}_${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
