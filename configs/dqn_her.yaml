# Double DQN + hindsight experience replay (paper Sec. 5.3, appendix A.3).
#   python recipes/dqn_her.py init=none|single_step|multi_step [encoder_path=RUN_DIR] total_steps=N seed=S out_dir=DIR
defaults:
  - _self_
  - env: nav2d
  - encoder: ${env}     # the architecture: configs/encoder/<env>.yaml
  - objective: null    # pretraining's phi objective, unused here: empty, so that preset=paper can name it
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

init: none                # none | single_step (psi) | multi_step (phi): the Q-network's encoder
encoder_path: null        # out_dir of recipes/pretrain.py (needed unless init=none)
finetune: true            # whether the encoder trains with the Q head
latent_scale: pretrained  # pretrained encoders' latents scaled to std 1 | unit: every encoder's | none; deviation: paper none (preset=paper); docs/dqn_her.md

total_steps: 100_000      # env steps
collector:
  num_envs: 1             # worlds stepped at once (1 reproduces the paper)
  steps_per_batch: 1      # collector steps per batch (frames per batch = num_envs x this)
updates_per_step: 1.0     # gradient updates per env step
batch_size: 32            # paper: 32
autocast: auto            # the encoder's precision (the Q head stays fp32). auto: bf16 where the
                          # device runs it natively (CUDA with bf16, a CPU with amx_bf16/avx512_bf16),
                          # fp32 elsewhere (emulated bf16 is slower); bf16 | none force it
lr: 1e-4                  # paper: 1e-4
gamma: 0.99               # paper: 0.99
tau: 0.005                # paper: 0.005 (SoftUpdate)
exploration:              # paper: epsilon 0.9 -> 0.2 linearly over the first 10,000 steps
  eps_init: 0.9
  eps_end: 0.2
  eps_steps: 10_000       # linear: steps to reach eps_end; exponential: the decay's scale
  schedule: linear        # paper: linear | exponential: eps_end + (eps_init - eps_end) exp(-t / eps_steps) (released code)
buffer:
  capacity: 1_000_000
  strategy: final         # final (the paper's code) | future | episode | random
  her_ratio: 0.8           # share of each minibatch relabelled (her_mode=sample)
  her_mode: sample        # sample: relabel at sample time | stored: one relabelled copy of each episode,
                          # goal = its final cell, cut at the first arrival (the released code)
warmup_steps: 256         # transitions stored before the first update (0: from the first one stored;
                          # the released code, with buffer.her_mode=stored, learns from the first transition)
eval:
  every: 5_000            # env steps between greedy evaluations and checkpoints (0: at the end only, no resume point)
  episodes: 50            # fixed, seeded evaluation episodes
logger: csv               # csv | tensorboard | none
resume: false             # true: continue the run in out_dir from its checkpoint.pt
seed: 0
device: cpu
out_dir: outputs/dqn_her/${env.name}_${init}_${seed}_${now:%Y-%m-%d_%H-%M-%S}
progress: true

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
