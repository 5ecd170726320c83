"""Analysis: obstacle attention (Fig. 3), the corridor t-SNE (Fig. 4), attention by direction
of motion in the point mass (Fig. 5), and exact metrics on tabular MDPs (an oracle for the
losses) and the yardstick of phi's fidelity to them, at the end of a run and as phi trains
(``probe``)."""

from torchrl_simmetric.analysis.attention import (
    attention_by_distance,
    distractor_attention,
    encode,
    latent_spread,
    obstacle_attention,
)
from torchrl_simmetric.analysis.corridor import corridor_distances, corridor_states, exact_corridor_ratio
from torchrl_simmetric.analysis.exact_metric import (
    YardstickReference,
    exact_cross_metric,
    exact_obstacle_attention,
    exact_recursive_metric,
    fidelity_yardstick,
    summarise_yardstick,
    yardstick_of,
    yardstick_reference,
)
from torchrl_simmetric.analysis.invariance import (
    invariance_ratio,
    invariance_score,
    invariance_states,
    metric_invariance,
)
from torchrl_simmetric.analysis.point_mass import attention_by_motion, egocentric_attention, towards_share
from torchrl_simmetric.analysis.probe import YardstickProbe, cached_reference, yardstick_hooks

__all__ = [
    "invariance_ratio",
    "invariance_score",
    "invariance_states",
    "metric_invariance",
    "YardstickProbe",
    "YardstickReference",
    "attention_by_distance",
    "attention_by_motion",
    "cached_reference",
    "corridor_distances",
    "corridor_states",
    "distractor_attention",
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
    "yardstick_hooks",
    "yardstick_of",
    "yardstick_reference",
]
