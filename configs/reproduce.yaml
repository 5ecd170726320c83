# The paper's Fig. 2 comparison end to end: collect, pretrain psi and phi, DQN+HER for each
# init x seed (a Hydra multirun with the joblib launcher), then figure2.png and the tables.
#   python recipes/reproduce.py preset=cpu|paper [out_dir=DIR]
defaults:
  - _self_
  - env: nav2d
  - objective: null    # pretraining's phi objective, unused here: empty, so that preset=paper can name it
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

inits: [multi_step, single_step, none]
seeds: [0, 1, 2, 3, 4]        # paper: 5 seeds
n_jobs: 2                     # parallel DQN runs on this machine (joblib launcher)
launcher: joblib              # the DQN multirun's Hydra launcher: joblib, or submitit_slurm on a cluster
                              # (pip install -e ".[cluster]"; its options through dqn_overrides, e.g.
                              # 'dqn_overrides=["hydra.launcher.partition=gpu","hydra.launcher.gpus_per_node=1"]');
                              # submitit_local: the same path with the jobs as local processes
pretrain_overrides: []        # extra overrides for recipes/pretrain.py
dqn_overrides: []             # extra overrides for recipes/dqn_her.py
seed: 0                       # of the pretraining run
device: cpu
out_dir: outputs/reproduce/${env.name}_${now:%Y-%m-%d_%H-%M-%S}
progress: true

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
