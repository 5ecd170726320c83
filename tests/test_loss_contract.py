"""InverseDynamicsLoss and RecursiveMetricLoss in any TorchRL pipeline: every action encoding
TorchRL produces, any leading batch dims, and TorchRL's loss
conventions (out_keys, KeyErrors that say which set_keys fixes them, functional networks,
target updaters, no value estimator, a base encoder that is used and never changed)."""

import re

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torchrl.data import Binary, Bounded, Categorical, Composite, MultiCategorical, MultiOneHot, OneHot
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.modules import CoordConvEncoder, ForwardModel, InverseDynamicsHead
from torchrl_simmetric.objectives import FusedSoftUpdate, InverseDynamicsLoss, RecursiveMetricLoss

OBS, D, A = 5, 6, 3


def transitions(n, *, num_actions=A, seed=0, walk_steps=2):
    """A flat batch [n] with everything any target mode reads, and one partner set."""
    g = torch.Generator().manual_seed(seed)

    def states(*shape):
        return torch.randn(*shape, OBS, generator=g)

    td = TensorDict(
        {
            "observation": states(n),
            "action": torch.randint(num_actions, (n,), generator=g),
            ("next", "observation"): states(n),
            ("successors", "observation"): states(n, num_actions),
            ("walk", "observation"): states(n, walk_steps),
            # two action sequences in the batch: only pairs that share one are trained
            ("walk", "action"): torch.randint(2, (n, 1), generator=g).expand(n, walk_steps).clone(),
        },
        [n],
    )
    td["partners", "near"] = TensorDict(
        {
            "observation": states(n),
            ("next", "observation"): states(n),
            ("successors", "observation"): states(n, num_actions),
            ("walk", "observation"): states(n, walk_steps),
        },
        [n],
    )
    return td


def inverse_loss(num_actions=A, forward=False, **kwargs):
    torch.manual_seed(0)
    encoder, head = nn.Linear(OBS, D), InverseDynamicsHead(D, num_actions, hidden=8)
    model = ForwardModel(D, num_actions, hidden=8) if forward else None
    return InverseDynamicsLoss(encoder, head, forward_model=model, **kwargs), encoder, head, model


def metric_loss(targets="latent_model", num_actions=A, **kwargs):
    """num_actions=None: the loss reads it from action_spec (the models get A)."""
    torch.manual_seed(0)
    phi, psi = nn.Linear(OBS, D), nn.Linear(OBS, 4)
    model = ForwardModel(D, num_actions or A, hidden=8) if targets == "latent_model" else None
    kwargs["num_actions"] = num_actions
    return RecursiveMetricLoss(phi, model, base_encoder=psi, targets=targets, **kwargs), phi, psi


def assert_same_outputs(a, b):
    assert set(a.keys()) == set(b.keys())
    for key in a.keys():
        assert torch.allclose(a[key], b[key], atol=1e-6, rtol=1e-5), key


def encodings(action, num_actions=A):
    """The same actions as TorchRL writes them: index [*B], [*B, 1], one-hot int64 / bool / float."""
    one_hot = F.one_hot(action, num_actions)
    return {
        "index": action,
        "index [*B, 1]": action.unsqueeze(-1),
        "one-hot int64": one_hot,
        "one-hot bool": one_hot.bool(),
        "one-hot float": one_hot.float(),
    }


# ---------------------------------------------------------------------------------- actions
def test_inverse_dynamics_takes_every_action_encoding_and_matches_an_independent_cross_entropy():
    loss, encoder, head, _ = inverse_loss()
    td = transitions(8)
    x, x_next, a = td["observation"], td["next", "observation"], td["action"]
    logits = head(encoder(x), encoder(x_next))
    expected = -(logits.log_softmax(-1)[torch.arange(8), a]).mean()  # eq. 5 written out
    for name, action in encodings(a).items():
        out = loss(td.clone().set("action", action))
        assert torch.allclose(out["loss_inverse"], expected, atol=1e-6), name
        assert out["accuracy"] == (logits.argmax(-1) == a).float().mean(), name
    for spec, action in [
        (Categorical(A), a),
        (Categorical(A, shape=(1,)), a.unsqueeze(-1)),
        (OneHot(A), F.one_hot(a, A).bool()),
        (Composite(action=OneHot(A)), F.one_hot(a, A)),
        (MultiCategorical([A]), a.unsqueeze(-1)),  # one sub-action: one discrete action
        (MultiOneHot([A]), F.one_hot(a, A)),
    ]:
        with_spec = InverseDynamicsLoss(encoder, head, action_spec=spec)
        assert torch.allclose(with_spec(td.clone().set("action", action))["loss_inverse"], expected, atol=1e-6), spec


@pytest.mark.parametrize("targets", ["latent_model", "same_action"])
def test_metric_loss_gives_the_same_loss_for_every_action_encoding(targets):
    loss, _, _ = metric_loss(targets)
    td = transitions(8)
    reference = loss(td)
    for action in encodings(td["action"]).values():
        assert_same_outputs(loss(td.clone().set("action", action)), reference)
    spec_only, _, _ = metric_loss(targets, num_actions=None, action_spec=OneHot(A))
    assert spec_only.num_actions == A
    assert_same_outputs(spec_only(td.clone().set("action", F.one_hot(td["action"], A).bool())), reference)


def test_refused_actions_name_the_key_what_came_and_the_fix():
    loss, _, _, _ = inverse_loss()
    metric, _, _ = metric_loss()
    td = transitions(6)
    a = td["action"]
    cases = [
        # float indices are not truncated any more
        (a.float(), [r"float32 actions of shape \[6\]", r"action\.long\(\)", "ActionDiscretizer"]),
        # continuous actions that happen to have A columns
        (torch.rand(6, A), [r"float32 actions of shape \[6, 3\]", "not one-hot", "ActionDiscretizer", "joint action"]),
        # MultiCategorical-like indices of A sub-actions
        (torch.randint(2, (6, A)) * 2, ["int64 actions of shape", "not one-hot", "MultiCategorical", "joint action"]),
        # wrong width, wrong leading dims
        (F.one_hot(a, A + 1), [r"the loss has 3 actions"]),
        (
            torch.randint(2, (6, 2)),
            [r"int64 actions of shape \[6, 2\]", "the loss has 3 actions", "MultiCategorical", "joint action"],
        ),
        (a.reshape(6, 1, 1), ["one action index per transition"]),
    ]
    unbatched = td.clone()
    unbatched.batch_size = []  # a tensordict without batch dims: dim 0 of the observations
    cases.append((a[:5], [r"shape \[5\] but the batch's leading dims are \[6\]"]))
    for action, patterns in cases:
        for module in (loss, metric):
            with pytest.raises(ValueError) as info:
                module((unbatched if len(action) == 5 else td).clone().set("action", action))
            for pattern in ["'action'", *patterns]:
                assert re.search(pattern, str(info.value)), (pattern, str(info.value))
    # a renamed key is the one named
    loss.set_keys(action="act")
    with pytest.raises(ValueError, match="'act' holds float32"):
        loss(td.clone().set("act", a.float()))


def test_refused_action_specs_say_what_to_do():
    for spec, patterns in [
        (MultiCategorical([3, 2]), ["MultiCategorical of 2 sub-actions", "joint action", "ActionDiscretizer"]),
        (MultiOneHot([3, 2]), ["MultiOneHot of 2 sub-actions", "joint action", "ActionDiscretizer"]),
        (Binary(4), ["Binary", "joint action"]),
        (Composite(a=OneHot(3), b=OneHot(2)), ["no 'action'", "full_action_spec"]),
    ]:
        for build in (lambda s: inverse_loss(action_spec=s), lambda s: metric_loss(num_actions=None, action_spec=s)):
            with pytest.raises(ValueError) as info:
                build(spec)
            for pattern in patterns:
                assert pattern in str(info.value), (pattern, str(info.value))
    with pytest.raises(TypeError, match="Categorical or OneHot spec.*got Bounded"):
        inverse_loss(action_spec=Bounded(-1, 1, shape=(2,)))
    with pytest.raises(ValueError, match="num_actions=3 but action_spec has 4 actions"):
        metric_loss(action_spec=OneHot(4))
    with pytest.raises(ValueError, match="num_actions is required"):
        metric_loss(num_actions=None)
    loss, _, _, _ = inverse_loss(action_spec=Categorical(4))
    with pytest.raises(ValueError, match="action_spec has 4 actions but the inverse model gives 3 logits"):
        loss(transitions(4))
    # the spec decides: one-hot data under a Categorical spec is refused, not guessed
    loss, _, _, _ = inverse_loss(action_spec=Categorical(A))
    td = transitions(4)
    with pytest.raises(ValueError, match="action_spec is categorical"):
        loss(td.set("action", F.one_hot(td["action"], A)))


# ---------------------------------------------------------------------------------- batch dims
def test_inverse_dynamics_on_a_9_by_9_batch_of_9_actions_is_the_flat_loss():
    """cross_entropy on [9, 9, 9] logits would take dim 1 as the class dim: a wrong loss
    with no error. The loss flattens the batch dims first."""
    loss, encoder, head, _ = inverse_loss(num_actions=9, forward=True)
    flat = transitions(81, num_actions=9)
    grid = flat.reshape(9, 9)
    x, x_next, a = flat["observation"], flat["next", "observation"], flat["action"]
    logits = head(encoder(x), encoder(x_next))
    expected = -(logits.log_softmax(-1)[torch.arange(81), a]).mean()
    out = loss(grid)
    assert torch.allclose(out["loss_inverse"], expected, atol=1e-6)
    assert_same_outputs(out, loss(flat))
    wrong = F.cross_entropy(logits.reshape(9, 9, 9), a.reshape(9, 9))  # what the unflattened call computed
    assert not torch.allclose(wrong, expected, atol=1e-3)
    for action in encodings(grid["action"], 9).values():
        assert_same_outputs(loss(grid.clone().set("action", action)), out)


@pytest.mark.parametrize(
    "targets,kwargs",
    [
        ("latent_model", {}),
        ("latent_model", {"partners": {"near": 2.0}, "base_scale": "batch_mean"}),
        ("successors", {"partners": {"near": 1.0}}),
        ("same_action", {}),
        ("coupled_walk", {"partners": {"near": 0.5}}),
    ],
)
def test_metric_loss_on_t_by_b_batches_is_the_flat_loss(targets, kwargs):
    """Pairs over all T * B samples, sub-tensordicts (successors [T, B, A, ...], walks
    [T, B, n, ...] and their actions, partners) flattened the same way."""
    loss, _, _ = metric_loss(targets, **kwargs)
    flat = transitions(12)
    reference = loss(flat)
    assert_same_outputs(loss(flat.reshape(3, 4)), reference)
    assert torch.allclose(loss.target_distance(flat.reshape(3, 4)), loss.target_distance(flat))
    if targets == "latent_model":
        grid = transitions(81, num_actions=9)
        nine, _, _ = metric_loss(targets, num_actions=9, **kwargs)
        assert_same_outputs(nine(grid.reshape(9, 9)), nine(grid))
        one_hot = grid.reshape(9, 9).set("action", F.one_hot(grid["action"].reshape(9, 9), 9).bool())
        assert_same_outputs(nine(one_hot), nine(grid))


def test_random_pairings_follow_the_flat_order():
    loss, _, _ = metric_loss("successors", pairs="permutation")
    flat = transitions(12)
    torch.manual_seed(3)
    reference = loss(flat)
    torch.manual_seed(3)
    assert_same_outputs(loss(flat.reshape(2, 6)), reference)


def test_batches_from_torchrl_envs():
    """A GymEnv rollout (one-hot int64 actions, the OneHot spec) and a batched Nav2D
    rollout ([envs, T], Categorical): the losses take them as they come."""
    gym = pytest.importorskip("torchrl.envs").GymEnv("CartPole-v1")
    gym.set_seed(0)
    rollout = gym.rollout(10)
    assert rollout["action"].shape == (10, 2)
    torch.manual_seed(0)
    encoder, head = nn.Linear(4, D), InverseDynamicsHead(D, 2, hidden=8)
    inferred = InverseDynamicsLoss(encoder, head)(rollout)["loss_inverse"]
    with_spec = InverseDynamicsLoss(encoder, head, action_spec=gym.action_spec)(rollout)["loss_inverse"]
    index = InverseDynamicsLoss(encoder, head)(rollout.clone().set("action", rollout["action"].argmax(-1)))
    assert torch.allclose(inferred, with_spec) and torch.allclose(inferred, index["loss_inverse"])

    env = Nav2DEnv(grid_size=6, num_obstacles=2, min_goal_dist=3, batch_size=(3,), seed=0)
    rollout = env.rollout(4, break_when_any_done=False)
    assert rollout.batch_size == (3, 4)
    torch.manual_seed(0)
    phi, psi = nn.Sequential(nn.Flatten(), nn.Linear(108, D)), nn.Sequential(nn.Flatten(), nn.Linear(108, 4))
    metric = RecursiveMetricLoss(phi, ForwardModel(D, 4, hidden=8), base_encoder=psi, action_spec=env.action_spec)
    assert_same_outputs(metric(rollout), metric(rollout.reshape(-1)))
    inverse = InverseDynamicsLoss(phi, InverseDynamicsHead(D, 4, hidden=8), action_spec=env.action_spec)
    assert_same_outputs(inverse(rollout), inverse(rollout.reshape(-1)))


# ---------------------------------------------------------------------------------- conventions
@pytest.mark.parametrize(
    "build",
    [
        lambda: inverse_loss()[0],
        lambda: inverse_loss(forward=True)[0],
        lambda: metric_loss("latent_model")[0],
        lambda: metric_loss("successors", partners={"near": 1.0})[0],
        lambda: metric_loss("coupled_walk")[0],
    ],
)
def test_out_keys_list_what_forward_writes(build):
    loss = build()
    out = loss(transitions(6))
    assert sorted(out.keys()) == sorted(loss.out_keys)
    assert all(not out[k].requires_grad for k in loss.out_keys if not k.startswith("loss_"))
    loss.select_out_keys(loss.out_keys[0])
    assert list(loss(transitions(6)).keys()) == [loss.out_keys[0]]


def _missing(loss, td, key):
    with pytest.raises(KeyError) as info:
        loss(td.exclude(key))
    return str(info.value)


def test_missing_keys_name_the_key_and_the_set_keys_that_fixes_it():
    td = transitions(6)
    inverse, _, _, _ = inverse_loss()
    for key, field in [
        ("observation", "observation"),
        ("action", "action"),
        (("next", "observation"), "next_observation"),
    ]:
        message = _missing(inverse, td, key)
        assert repr(key) in message and f"set_keys({field}=" in message, message
    inverse.set_keys(observation="pixels")
    message = _missing(inverse, td.rename_key_("observation", "pixels"), "pixels")
    assert "'pixels'" in message and "set_keys(observation=" in message

    td = transitions(6)
    for targets, key, field in [
        ("latent_model", "observation", "observation"),
        ("latent_model", "action", "action"),
        ("latent_model", ("next", "observation"), "next_observation"),
        ("same_action", ("next", "observation"), "next_observation"),
        ("successors", ("successors", "observation"), "successors"),
        ("coupled_walk", ("walk", "observation"), "walk"),
        ("successors", ("partners", "near", "observation"), "observation"),
        ("successors", ("partners", "near", "successors", "observation"), "successors"),
    ]:
        loss, _, _ = metric_loss(targets, partners={"near": 1.0})
        message = _missing(loss, td, key)
        assert repr(key) in message and f"set_keys({field}=" in message, (targets, message)
    # the successors and walk modes read no action
    loss, _, _ = metric_loss("successors")
    assert torch.isfinite(loss(td.exclude("action"))["loss_metric"])


def test_inverse_dynamics_networks_are_functional():
    loss, encoder, head, model = inverse_loss(forward=True)
    # the very parameters of the modules passed in, in the order of the old plain-submodule
    # layout (so optimiser checkpoints still line up)
    expected = [*encoder.parameters(), *head.parameters(), *model.parameters()]
    assert len(list(loss.parameters())) == len(expected)
    assert all(p is q for p, q in zip(loss.parameters(), expected))
    assert loss.encoder_network_params["weight"] is encoder.weight
    x = torch.randn(4, OBS)
    stateful = loss.get_stateful_net("encoder_network")
    assert stateful is not encoder and torch.equal(stateful(x), encoder(x))
    assert loss.get_stateful_net("inverse_model") is not head
    other = nn.Linear(OBS, D)
    loss.from_stateful_net("encoder_network", other)
    assert torch.equal(loss.encoder_network_params["weight"], other.weight)
    # a training step moves the encoder passed in (pretrain saves psi from it)
    before = encoder.weight.detach().clone()
    opt = torch.optim.SGD(loss.parameters(), lr=0.1)
    loss(transitions(6))["loss_inverse"].backward()
    opt.step()
    assert not torch.equal(encoder.weight, before)


def test_inverse_dynamics_state_dicts_old_and_new_load():
    small = dict(latent_dim=D, hidden_channels=(4,), kernel_sizes=(3, 3), pool_after=(1, 1))
    torch.manual_seed(0)
    encoder = CoordConvEncoder((3, 6, 6), **small)
    head, model = InverseDynamicsHead(D, A, hidden=8), ForwardModel(D, A, hidden=8)
    loss = InverseDynamicsLoss(encoder, head, forward_model=model)
    td = TensorDict(
        {
            "observation": torch.randn(4, 3, 6, 6),
            "action": torch.randint(A, (4,)),
            ("next", "observation"): torch.randn(4, 3, 6, 6),
        },
        [4],
    )
    # a checkpoint written before the networks were functional: plain-submodule keys, and no
    # non-persistent buffers (CoordConv's coordinate channels)
    legacy = {
        f"{name}.{k}": v + 0.5
        for name, module in [("encoder", encoder), ("inverse_model", head), ("forward_model", model)]
        for k, v in module.state_dict().items()
        if torch.is_tensor(v)  # nor the head's record of its inputs
    }
    torch.manual_seed(1)
    fresh_encoder = CoordConvEncoder((3, 6, 6), **small)
    fresh = InverseDynamicsLoss(
        fresh_encoder, InverseDynamicsHead(D, A, hidden=8), forward_model=ForwardModel(D, A, hidden=8)
    )
    with pytest.warns(UserWarning, match="does not record what its MLP reads"):
        fresh.load_state_dict(legacy)  # strict
    for k, v in encoder.state_dict().items():
        assert torch.equal(fresh_encoder.state_dict()[k], v + 0.5), k
    assert torch.equal(fresh_encoder.coords, encoder.coords)
    # and the new layout round-trips
    fresh.load_state_dict(loss.state_dict())
    assert_same_outputs(fresh(td), loss(td))
    with pytest.raises(RuntimeError, match="Missing key"):
        fresh.load_state_dict({k: v for k, v in loss.state_dict().items() if "inverse_model" not in k})


def test_inverse_dynamics_state_dicts_from_before_the_extra_state_load_with_any_inverse_model():
    # a loss checkpoint written before the loss kept its inverse model's record has no
    # "_extra_state": with an inverse model that records nothing, it still loads strictly
    class Concat(nn.Module):
        def __init__(self):
            super().__init__()
            self.linear = nn.Linear(2 * D, A)

        def forward(self, z, z_next):
            return self.linear(torch.cat((z, z_next), -1))

    saved = InverseDynamicsLoss(nn.Linear(4, D), Concat()).state_dict()
    old = {k: v + 1.0 for k, v in saved.items() if k != "_extra_state"}
    fresh = InverseDynamicsLoss(nn.Linear(4, D), Concat())
    fresh.load_state_dict(old)  # strict
    torch.testing.assert_close(
        fresh.inverse_model_params["linear", "weight"].data, old["inverse_model_params.linear.weight"]
    )


def test_base_encoder_is_used_never_changed():
    torch.manual_seed(0)
    phi, model = nn.Linear(OBS, D), ForwardModel(D, A, hidden=8)
    psi = nn.Sequential(nn.Linear(OBS, 4), nn.Linear(4, 4))
    psi[1].requires_grad_(False)  # the caller's mix of flags
    flags = [p.requires_grad for p in psi.parameters()]
    psi.train()
    weights = [p.detach().clone() for p in psi.parameters()]
    loss = RecursiveMetricLoss(phi, model, base_encoder=psi, num_actions=A)
    assert not any(p is q for p in loss.parameters() for q in psi.parameters())
    assert not any(k.startswith("base_encoder") for k in loss.state_dict())
    opt = torch.optim.Adam(loss.parameters(), lr=0.1)
    out = loss(transitions(6))
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    opt.step()
    loss.eval()
    loss.train()
    assert [p.requires_grad for p in psi.parameters()] == flags and psi.training
    assert all(p.grad is None for p in psi.parameters())
    assert all(torch.equal(p, w) for p, w in zip(psi.parameters(), weights))
    assert loss.base_encoder.module is psi
    # read live: psi trained after the loss was built is the psi C uses
    x = transitions(6)["observation"]
    with torch.no_grad():
        psi[0].weight.add_(1.0)
    assert torch.equal(loss.base_encoder(x), psi(x).detach())
    # loss.to() moves it with the other networks
    loss.double()
    assert psi[0].weight.dtype == torch.float64
    assert torch.isfinite(
        loss(transitions(6).apply(lambda t: t.double() if t.is_floating_point() else t))["loss_metric"]
    )


def test_whether_base_encoder_weights_are_saved_is_the_callers_choice():
    loss, _, psi = metric_loss(save_base_encoder=True)
    state = loss.state_dict()
    assert torch.equal(state["base_encoder.weight"], psi.weight) and "base_encoder.bias" in state
    other, _, other_psi = metric_loss(save_base_encoder=True)
    with torch.no_grad():
        other_psi.weight.zero_()
    other.load_state_dict(state)  # restores psi, on request
    assert torch.equal(other_psi.weight, psi.weight)
    with pytest.raises(RuntimeError, match="Missing key.*base_encoder.weight"):
        other.load_state_dict({k: v for k, v in state.items() if not k.startswith("base_encoder")})
    # by default psi is not part of the state: checkpoints that held it (older ones) load, and
    # leave psi alone
    default, _, default_psi = metric_loss()
    with torch.no_grad():
        default_psi.weight.zero_()
    default.load_state_dict(state)
    assert default_psi.weight.abs().sum() == 0
    assert set(default.state_dict()) == {k for k in state if not k.startswith("base_encoder")}


@pytest.mark.parametrize("updater_class", [SoftUpdate, FusedSoftUpdate])
def test_target_updaters_drive_the_target_encoder(updater_class):
    loss, phi, psi = metric_loss()
    psi_before = psi.weight.detach().clone()
    updater = updater_class(loss, tau=0.25)
    target_before = loss.target_encoder_network_params["weight"].clone()
    with torch.no_grad():
        phi.weight.add_(1.0)
    updater.step()
    expected = 0.75 * target_before + 0.25 * phi.weight
    assert torch.allclose(loss.target_encoder_network_params["weight"], expected)
    assert torch.equal(psi.weight, psi_before)
    assert torch.isfinite(loss(transitions(6).reshape(2, 3))["loss_metric"])


@pytest.mark.parametrize("build", [lambda: inverse_loss()[0], lambda: metric_loss()[0]])
def test_no_value_estimator(build):
    loss = build()
    for call in (
        lambda: loss.make_value_estimator(),
        lambda: loss.make_value_estimator(ValueEstimators.TD0),
        lambda: loss.value_estimator,
    ):
        with pytest.raises(NotImplementedError, match=f"{type(loss).__name__} has no value estimator"):
            call()
