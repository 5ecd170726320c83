# Pretrain the single-step encoder psi, then the multi-step encoder phi (paper Sec. 4, app. A.2).
#   python recipes/pretrain.py [dataset=DATASET_DIR] out_dir=RUN_DIR
# The default: Nav2D 20 x 20, psi until 97 % accurate, then objective=fidelity (500 phi steps); its time on
# the reference CPU is on the docs' pretraining page.
# preset=paper: the paper's settings and budget (phi by objective=paper).
defaults:
  - _self_
  - env: nav2d
  - encoder: ${env}     # the architecture: configs/encoder/<env>.yaml
  - objective: ${env}   # phi's objective: nav2d -> fidelity, point_mass -> paper (configs/objective/);
                        # objective=paper | fidelity | fidelity_mse names one (fidelity*: Nav2D only;
                        # fidelity_mse: an earlier Nav2D default)
  - preset: default
  - override hydra/job_logging: stdout  # console only: no <recipe>.log file in the working directory

dataset: null               # a folder from recipes/collect.py; null: collect one into out_dir/dataset
# Used only when collecting (same names as recipes/collect.py):
num_transitions: 1_000_000
epsilon: ${env.dataset_epsilon}
num_envs: 1024
frames_per_batch: 32_768


batch_size: 128             # paper: 128
side_by_side: false         # paper: psi first, then phi on the frozen psi | true: both trained together for
                            # multi_step.steps, C from the psi being trained (the released code)
single_step:                # psi + inverse model ID, eq. 5
  steps: 1_800              # a cap (stop_accuracy ends the stage); paper: 500_000 (preset=paper)
  lr: 5e-4                  # deviation: paper 2e-4 (preset=paper); docs/pretraining.md
  forward_coef: 0.0         # released code: 0.8 (adds a latent forward MSE); paper: none
  head_inputs: difference   # the inverse model reads [z, z' - z]; deviation: paper pair, [z, z'] (preset=paper); docs/pretraining.md
  stop_accuracy: 0.97       # end psi's stage at this accuracy; deviation: paper null, all steps (preset=paper)
  from_run: null            # a finished run folder: reuse its psi (and its dataset when dataset=null)
                            # and train only phi, e.g. to compare multi-step variants on one psi
multi_step:                 # phi + forward model P, eqs. 2-4 and Algorithm 1
  steps: 2_300              # paper: 500_000 (preset=paper); objective=fidelity (the Nav2D default) sets 500
  lr: 1e-4                  # paper: 1e-4
  tau: 0.005                # paper: 0.005 (SoftUpdate)
  gamma: 0.75               # paper: 0.75
  action_reduction: mean    # paper: mean; max = bisimulation-style
  pairs: all                # paper: all B x B pairs; permutation = DBC-style
  distance_loss: mse        # paper eq. 3: mse; released code: smooth_l1; relative | log (docs/fidelity.md)
  transition: deterministic # or gaussian (closed-form W2; latent_model only)
  targets: latent_model     # paper: latent_model (forward model P, eq. 4) | successors (the true next
                            # observation of every action, no model) | same_action (pairs with equal
                            # stored actions) | coupled_walk (n-step sample along a shared random walk)
  walk_steps: 4             # coupled_walk: steps of the walk (the bootstrapped tail weighs gamma^n)
  walk_groups: 1            # coupled_walk: random action sequences per batch (pairs within one only)
  init: torch               # torch: a new encoder with PyTorch's default init (the paper does not say; as before) |
                            # latents ~1e-3, phi starts near 0 | fresh: encoder.init | psi: psi's weights scaled to
                            # mean distance 1 | small: a new encoder scaled to mean distance 0.01
  reset_model_every: null   # latent_model: re-initialise P every N steps (null: never, the paper)
  partners:                 # extra pair terms, each with its weight (0: off, the paper), e.g.
    obstacle: 0.0           # multi_step.partners.obstacle=10: the state vs. the same state with one
    obstacle_near: 0.0      # more obstacle (on a random free cell; obstacle_near: at L1 distance d from
    move: 0.0               # the agent w.p. ~ 1/d); move: vs. the agent one cell away (Nav2D)
  partner_rows: null        # train the pair terms on the first N samples' partners only (null: all; cheaper steps)
  partner_loss: null        # the pair terms' error (null: distance_loss): mse | smooth_l1 | relative | log
  relative_floor: 1e-3      # distance_loss=relative|log: floor e, in units of the mean target
  base_scale: batch_mean    # C divided by its batch mean; deviation: paper none (preset=paper); docs/fidelity.md
autoencoder:                # the reconstruction baseline (pixel MSE), a third encoder (paper: none); docs/distractors.md
  steps: 0                  # 0: none
  lr: 1e-3
autocast: auto              # auto: bf16 where the device runs it natively, else fp32 | bf16 | none; docs/benchmarks.md
log_every: 50               # steps between log lines (0: at the end of a stage only)
checkpoint_every: 250       # steps between checkpoints (0: at the end of a stage only)
logger: csv                 # csv | tensorboard | none
analysis:
  enabled: true
  num_states: 48            # states for the attention maps (each costs H*W encoder passes)
  tsne_states: 600          # corridor states for the t-SNE
  exact_states: 4           # Nav2D: the yardstick of phi's fidelity to the exact metric of eq. 2 (0: skip),
  exact_cells_per_distance: 2  # cells per L1 distance 1-8 in each of those states (each encodes H*W states)
  yardstick_every: 100      # Nav2D: the same yardstick every this many phi steps, against one exact solve
                            # (yardstick_steps.json / .png; 0: off); each costs a few hundred encodes
  invariance_states: 256    # env.distractors > 0: states of the invariance score (docs/distractors.md)
  invariance_walks: 16      # coupled walks per state of the exact metric's invariance on psi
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
