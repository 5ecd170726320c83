# Double DQN + hindsight experience replay (paper Sec. 5.3, appendix A.3).
#   python recipes/dqn_her.py init=none|single_step|multi_step [encoder_path=RUN_DIR] total_steps=N seed=S out_dir=DIR
# Every key and its default come from the settings dataclasses (dqn_her_schema: torchrl_simmetric/schema.py,
# torchrl_simmetric/dqn/settings.py and run.py, where each says what it means and the paper's value);
# print them all with: python recipes/dqn_her.py --cfg job
defaults:
  - dqn_her_schema
  - _self_
  - env: nav2d
  - encoder: ${env}     # the architecture: configs/encoder/<env>.yaml
  - objective: null    # pretraining's phi objective, unused here: empty, so that preset=paper can name it
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

# The recipe's own choices where the Python API's differ:
autocast: auto            # bf16 where the device runs it natively, fp32 elsewhere (the API: fp32 unless asked)
eval:
  every: 5_000            # env steps between greedy evaluations and checkpoints (the API: 1,000, for short runs)
out_dir: outputs/dqn_her/${env.name}_${init}_${seed}_${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
