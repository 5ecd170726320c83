# Pretrain the single-step encoder psi, then the multi-step encoder phi (paper Sec. 4, app. A.2).
#   python recipes/pretrain.py [dataset=DATASET_DIR] out_dir=RUN_DIR
# The default runs on a 2-core CPU in under 15 minutes; preset=paper is the paper's budget.
defaults:
  - _self_
  - env: nav2d
  - encoder: ${env}     # the architecture: configs/encoder/<env>.yaml
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

dataset: null               # a folder from recipes/collect.py; null: collect one into out_dir/dataset
# Used only when collecting (same names as recipes/collect.py):
num_transitions: 1_000_000
epsilon: ${env.dataset_epsilon}
num_envs: 1024
frames_per_batch: 32_768


batch_size: 128             # paper: 128
single_step:                # psi + inverse model ID, eq. 5
  steps: 1_800              # paper: 500_000 (preset=paper); accuracy jumps from 0.25 to
                            # ~0.98 after a plateau of ~1,100 steps at this lr
  lr: 2e-4                  # paper: 2e-4
  forward_coef: 0.0         # released code: 0.8 (adds a latent forward MSE); paper: none
multi_step:                 # phi + forward model P, eqs. 2-4 and Algorithm 1
  steps: 2_300              # paper: 500_000 (preset=paper)
  lr: 1e-4                  # paper: 1e-4
  tau: 0.005                # paper: 0.005 (SoftUpdate)
  gamma: 0.75               # paper: 0.75
  action_reduction: mean    # paper: mean; max = bisimulation-style
  pairs: all                # paper: all B x B pairs; permutation = DBC-style
  distance_loss: mse        # paper eq. 3: mse; released code: smooth_l1
  transition: deterministic # or gaussian (closed-form W2)
  base_scale: batch_mean    # deviation: paper uses none; C / batch mean keeps the target's
                            # scale near 1, without which phi learns no picture in a CPU
                            # budget (see README)
autocast: bf16              # none | bf16: bf16 is several times faster on this CPU
log_every: 50
checkpoint_every: 250
logger: csv                 # csv | tensorboard | none
analysis:
  enabled: true
  num_states: 48            # states for the attention maps (each costs H*W encoder passes)
  tsne_states: 600          # corridor states for the t-SNE
seed: 0
device: cpu
out_dir: outputs/pretrain/${env.name}_${now:%Y-%m-%d_%H-%M-%S}
resume: false
progress: true

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
