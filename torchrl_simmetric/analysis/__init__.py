"""Analysis: obstacle attention (Fig. 3), the corridor t-SNE (Fig. 4), attention by direction
of motion in the point mass (Fig. 5), and exact metrics on tabular MDPs (an oracle for the
losses) and the yardstick of phi's fidelity to them."""

from torchrl_simmetric.analysis.attention import attention_by_distance, encode, latent_spread, obstacle_attention
from torchrl_simmetric.analysis.corridor import corridor_distances, corridor_states, exact_corridor_ratio
from torchrl_simmetric.analysis.exact_metric import (
    exact_cross_metric,
    exact_obstacle_attention,
    exact_recursive_metric,
    fidelity_yardstick,
    summarise_yardstick,
)
from torchrl_simmetric.analysis.point_mass import attention_by_motion, egocentric_attention, towards_share

__all__ = [
    "attention_by_distance",
    "attention_by_motion",
    "corridor_distances",
    "corridor_states",
    "egocentric_attention",
    "encode",
    "exact_corridor_ratio",
    "exact_cross_metric",
    "exact_obstacle_attention",
    "exact_recursive_metric",
    "fidelity_yardstick",
    "latent_spread",
    "obstacle_attention",
    "summarise_yardstick",
    "towards_share",
]
