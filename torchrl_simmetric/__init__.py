"""torchrl-simmetric: controllability representations with recursive state similarity metrics."""

from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.gym import register_gymnasium_envs
from torchrl_simmetric.modules.io import load_encoder
from torchrl_simmetric.version import __version__

register_gymnasium_envs()

__all__ = ["Nav2DEnv", "__version__", "load_encoder"]
