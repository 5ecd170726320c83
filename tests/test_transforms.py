"""JointAction: one Categorical action over ActionDiscretizer's per-dim indices."""

import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, MultiCategorical

from torchrl_simmetric.envs import JointAction


def input_spec(action_spec):
    return Composite(full_action_spec=Composite(action=action_spec), full_state_spec=Composite())


def test_joint_index_is_the_mixed_radix_number_of_the_per_dim_indices():
    joint = JointAction()
    spec = joint.transform_input_spec(input_spec(MultiCategorical([3, 4, 2])))
    assert isinstance(spec["full_action_spec", "action"], Categorical)
    assert spec["full_action_spec", "action"].n == 24
    # Enumerate the per-dim indices in order, last dim fastest: their position is the joint index.
    expected = torch.tensor(list(itertools.product(range(3), range(4), range(2))))
    out = joint.inv(TensorDict(action=torch.arange(24), batch_size=[24]))["action"]
    assert torch.equal(out, expected)


def test_anything_but_a_multicategorical_action_is_refused():
    with pytest.raises(TypeError, match="needs a MultiCategorical action"):
        JointAction().transform_input_spec(input_spec(Bounded(-1.0, 1.0, shape=(2,))))
