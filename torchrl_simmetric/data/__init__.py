"""Offline expert datasets held in TorchRL replay buffers on disk."""

from torchrl_simmetric.data.dataset import (
    CODECS,
    CollectionSettings,
    DatasetError,
    ExpertPolicy,
    collect_dataset,
    load_dataset,
    load_dataset_meta,
    make_dataset_env,
    make_expert_policy,
)
from torchrl_simmetric.data.her import HER_STRATEGIES, GoalReplayBuffer, goal_reached, sparse_goal_reward
from torchrl_simmetric.data.nav2d_codec import Nav2DCodec, Nav2DDecoder
from torchrl_simmetric.data.point_mass_codec import PointMassCodec, PointMassDecoder

__all__ = [
    "CODECS",
    "CollectionSettings",
    "DatasetError",
    "ExpertPolicy",
    "GoalReplayBuffer",
    "HER_STRATEGIES",
    "Nav2DCodec",
    "Nav2DDecoder",
    "PointMassCodec",
    "PointMassDecoder",
    "collect_dataset",
    "goal_reached",
    "load_dataset",
    "load_dataset_meta",
    "make_dataset_env",
    "make_expert_policy",
    "sparse_goal_reward",
]
