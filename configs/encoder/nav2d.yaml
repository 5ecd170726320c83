# CoordConv encoder for Nav2D's 3 x 20 x 20 images (paper app. A.2: 6 conv layers, latent 128),
# shared by psi, phi and the DQN's Q-network. Chosen with env=nav2d.
latent_dim: 128           # paper: 128 (the released code's encoder gave 96)
hidden_channels: [64, 64, 64, 96, 96]
kernel_sizes: [1, 1, 1, 3, 3, 3]
pool_after: [1, 1, 1, 2, 2, 1]
coordinates: absolute     # paper (CoordConv): absolute | agent_relative (offsets from the agent)
agent_gain: 1.0           # 1: the plain init; > 1 multiplies the fresh first convolution's weights on the agent
                          # channel (psi's plateau at chance, docs/pretraining.md, "psi's plateau"); deviation from the paper
init: kaiming             # deviation: He-normal for ReLU stacks | torch (PyTorch's default: fresh latents ~1e-4)
data_init: false          # true: a fresh psi / DQN encoder (init=none) re-drawn and scaled on 256 states of its
                          # data (CoordConvEncoder.init_from_data_); deviation from the paper, off by default
