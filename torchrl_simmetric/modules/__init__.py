"""Networks: the CoordConv encoder and the heads trained on its latents."""

from torchrl_simmetric.modules.encoder import CoordConvEncoder, coordinate_channels
from torchrl_simmetric.modules.heads import ForwardModel, GaussianForwardModel, InverseDynamicsHead, PixelDecoder, mlp
from torchrl_simmetric.modules.mlp_encoder import MLPEncoder

__all__ = [
    "CoordConvEncoder",
    "ForwardModel",
    "GaussianForwardModel",
    "InverseDynamicsHead",
    "MLPEncoder",
    "PixelDecoder",
    "coordinate_channels",
    "mlp",
]
