# CoordConv encoder for the point mass's stacked 64 x 64 RGB frames (paper app. A.2: 7 conv
# layers, latent 196). Chosen with env=point_mass. About 31 M multiply-adds per frame pair.
latent_dim: 196           # paper: 196
hidden_channels: [32, 32, 64, 64, 96, 96]
kernel_sizes: [3, 3, 3, 3, 3, 3, 3]
pool_after: [2, 2, 2, 2, 1, 1, 1]
init: kaiming             # deviation: He-normal for ReLU stacks | torch (PyTorch's default: fresh latents ~1e-4)
data_init: false          # true: a fresh psi / DQN encoder (init=none) re-drawn and scaled on 256 states of its
                          # data (CoordConvEncoder.init_from_data_); deviation from the paper, off by default
