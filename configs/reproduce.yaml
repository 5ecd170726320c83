# The paper's Fig. 2 comparison end to end: collect, pretrain psi and phi, DQN+HER for each
# init x seed (a Hydra multirun with the joblib launcher), then figure2.png and the tables.
#   python recipes/reproduce.py preset=cpu|paper [out_dir=DIR]
# Every key and its default: REPRODUCE_DEFAULTS in torchrl_simmetric/schema.py (inits, seeds, n_jobs,
# launcher=joblib|submitit_slurm|submitit_local, pretrain_overrides, dqn_overrides, seed);
# print them all with: python recipes/reproduce.py --cfg job
defaults:
  - reproduce_schema
  - _self_
  - env: nav2d
  - objective: null    # pretraining's phi objective, unused here: empty, so that preset=paper can name it
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

out_dir: outputs/reproduce/${env.name}_${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
