"""Analysis: exact metrics on tabular MDPs (an oracle for the losses)."""
from torchrl_simmetric.analysis.exact_metric import exact_recursive_metric

__all__ = ["exact_recursive_metric"]
