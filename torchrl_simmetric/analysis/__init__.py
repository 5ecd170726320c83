"""Analysis: obstacle attention (Fig. 3), the corridor t-SNE (Fig. 4), and exact metrics on
tabular MDPs (an oracle for the losses)."""
from torchrl_simmetric.analysis.attention import attention_by_distance, encode, obstacle_attention
from torchrl_simmetric.analysis.corridor import corridor_distances, corridor_states
from torchrl_simmetric.analysis.exact_metric import exact_recursive_metric

__all__ = [
    "attention_by_distance",
    "corridor_distances",
    "corridor_states",
    "encode",
    "exact_recursive_metric",
    "obstacle_attention",
]
