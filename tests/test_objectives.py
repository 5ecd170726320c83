import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_simmetric.modules import (
    CoordConvEncoder,
    ForwardModel,
    GaussianForwardModel,
    InverseDynamicsHead,
)
from torchrl_simmetric.objectives import FusedSoftUpdate, InverseDynamicsLoss, RecursiveMetricLoss

B, OBS, D, A = 6, 5, 8, 3


def batch(seed=0, b=B):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(b, OBS, generator=g),
            "action": torch.randint(0, A, (b,), generator=g),
            ("next", "observation"): torch.randn(b, OBS, generator=g),
        },
        [b],
    )


def make_metric_loss(**kwargs):
    torch.manual_seed(0)
    encoder = nn.Linear(OBS, D)
    transition = kwargs.get("transition", "deterministic")
    forward_model = (GaussianForwardModel if transition == "gaussian" else ForwardModel)(D, A, hidden=16)
    if "base_distance" not in kwargs:
        kwargs.setdefault("base_encoder", nn.Linear(OBS, 4))
    return RecursiveMetricLoss(encoder, forward_model, num_actions=A, **kwargs), encoder, forward_model


def naive_target(loss, td, perm=None):
    """Eq. 4 written out pair by pair and action by action."""
    x = td["observation"]
    with torch.no_grad(), loss.target_encoder_network_params.to_module(loss.encoder_network):
        zbar = loss.encoder_network(x)
    if loss.base_encoder is not None:
        psi = loss.base_encoder(x)
        base = lambda i, j, a: (psi[i] - psi[j]).abs().sum()  # noqa: E731
    else:
        c = loss.base_distance(td)
        base = (lambda i, j, a: c[i, j, a]) if c.dim() == 3 else (lambda i, j, a: c[i, j])  # noqa: E731
    pairs = [(i, j) for i in range(len(x)) for j in range(len(x))] if perm is None else list(enumerate(perm.tolist()))
    scale = 1.0
    if loss.base_scale == "batch_mean":
        scale = float(torch.stack([base(i, j, a) for i, j in pairs for a in range(A)]).mean())
    out = {}
    for i, j in pairs:
        per_action = []
        for a in range(A):
            act = torch.tensor([a])
            pi, pj = loss.forward_model(zbar[i : i + 1], act), loss.forward_model(zbar[j : j + 1], act)
            if loss.transition == "deterministic":
                w = (pi - pj).abs().sum()
            else:
                w = torch.sqrt(((pi[0] - pj[0]) ** 2).sum() + ((pi[1] - pj[1]) ** 2).sum())
            per_action.append((1 - loss.gamma) * base(i, j, a) / scale + loss.gamma * w)
        per_action = torch.stack(per_action)
        if loss.action_reduction == "mean":
            out[(i, j)] = per_action.mean()
        elif loss.action_reduction == "max":
            out[(i, j)] = per_action.max()
        else:
            out[(i, j)] = loss.action_reduction(per_action)
    return out


WEIGHTS = torch.tensor([0.5, 0.3, 0.2])


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"action_reduction": "max"},
        {"action_reduction": lambda d: (d * WEIGHTS).sum(-1)},
        {"transition": "gaussian"},
        {"base_scale": "batch_mean"},
        {"gamma": 0.5},
        {"base_distance": lambda td: td["observation"][:, :1].sub(td["observation"][:, :1].T).abs()},
        {"base_distance": lambda td: torch.rand(len(td), len(td), A, generator=torch.Generator().manual_seed(1))},
    ],
)
def test_target_matches_eq4_written_pair_by_pair(options):
    loss, _, _ = make_metric_loss(**options)
    td = batch()
    with torch.no_grad(), loss.target_encoder_network_params.to_module(loss.encoder_network):
        zbar = loss.encoder_network(td["observation"])
    target = loss.target_distance(td, zbar)
    expected = naive_target(loss, td)
    for (i, j), value in expected.items():
        assert torch.allclose(target[i, j], value, atol=1e-5), (i, j)


def test_permutation_pairs_use_b_pairs():
    loss, _, _ = make_metric_loss(pairs="permutation")
    td = batch()
    with torch.no_grad(), loss.target_encoder_network_params.to_module(loss.encoder_network):
        zbar = loss.encoder_network(td["observation"])
    perm = torch.tensor([3, 0, 5, 1, 2, 4])
    target = loss.target_distance(td, zbar, perm)
    assert target.shape == (B,)
    expected = naive_target(loss, td, perm)
    for i, j in enumerate(perm.tolist()):
        assert torch.allclose(target[i], expected[(i, j)], atol=1e-5)
    out = loss(td)
    assert out["loss_metric"].dim() == 0


@pytest.mark.parametrize("distance_loss", ["mse", "smooth_l1"])
def test_metric_loss_is_eq3_over_all_pairs(distance_loss):
    loss, encoder, _ = make_metric_loss(distance_loss=distance_loss)
    td = batch()
    out = loss(td)
    z = encoder(td["observation"])
    latent = (z.unsqueeze(1) - z.unsqueeze(0)).abs().sum(-1)
    with torch.no_grad(), loss.target_encoder_network_params.to_module(loss.encoder_network):
        zbar = loss.encoder_network(td["observation"])
    target = loss.target_distance(td, zbar)
    fn = F.mse_loss if distance_loss == "mse" else F.smooth_l1_loss
    assert torch.allclose(out["loss_metric"], fn(latent, target), atol=1e-5)
    assert set(out.keys()) == {"loss_metric", "loss_forward", "target_distance", "latent_distance"}


@pytest.mark.parametrize("transition", ["deterministic", "gaussian"])
def test_gradients_reach_only_their_networks(transition):
    loss, encoder, forward_model = make_metric_loss(transition=transition)
    out = loss(batch())
    loss.zero_grad()
    out["loss_metric"].backward(retain_graph=True)
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())
    assert all(p.grad is None for p in forward_model.parameters())
    assert all(p.grad is None for p in loss.base_encoder.module.parameters())
    for p in encoder.parameters():
        p.grad = None
    out["loss_forward"].backward()
    assert all(p.grad is None for p in encoder.parameters())
    assert all(p.grad is not None for p in forward_model.parameters())
    assert not any(p is q for p in loss.parameters() for q in loss.base_encoder.module.parameters())


def test_soft_update_is_the_ema_of_algorithm_1():
    loss, encoder, _ = make_metric_loss()
    updater = SoftUpdate(loss, tau=0.1)
    target_before = loss.target_encoder_network_params.clone()
    with torch.no_grad():
        encoder.weight.add_(1.0)
    updater.step()
    online = loss.encoder_network_params["weight"]
    expected = 0.9 * target_before["weight"] + 0.1 * online
    assert torch.allclose(loss.target_encoder_network_params["weight"], expected)


def test_fused_soft_update_matches_torchrl_soft_update():
    """Same targets as TorchRL's SoftUpdate step after step, also after the loss's state dict
    was loaded (which writes the parameters in place, so the cached leaves stay live)."""
    reference, ref_encoder, _ = make_metric_loss()
    fused, fused_encoder, _ = make_metric_loss()
    ref_updater, fused_updater = SoftUpdate(reference, tau=0.1), FusedSoftUpdate(fused, tau=0.1)
    state = {k: v + 0.5 for k, v in fused.state_dict().items()}
    fused.load_state_dict(state)
    reference.load_state_dict(state)
    for step in range(3):
        with torch.no_grad():
            ref_encoder.weight.add_(step + 1.0)
            fused_encoder.weight.add_(step + 1.0)
        ref_updater.step()
        fused_updater.step()
        for name in ("weight", "bias"):
            ref_target = reference.target_encoder_network_params[name]
            assert torch.allclose(fused.target_encoder_network_params[name], ref_target, atol=1e-6)
    # and it really moved: 0.9 * old target + 0.1 * online at every step
    assert not torch.allclose(
        fused.target_encoder_network_params["weight"], state["target_encoder_network_params.weight"]
    )


def test_set_keys_and_bad_options():
    loss, _, _ = make_metric_loss()
    td = batch()
    renamed = TensorDict(
        {"pixels": td["observation"], "act": td["action"], ("next", "pixels"): td["next", "observation"]}, [B]
    )
    loss.set_keys(observation="pixels", action="act", next_observation=("next", "pixels"))
    assert loss.in_keys == ["pixels", "act", ("next", "pixels")]
    assert torch.isfinite(loss(renamed)["loss_metric"])
    for kwargs, match in [
        ({"action_reduction": "median"}, "action_reduction must be one of"),
        ({"pairs": "some"}, "pairs must be one of"),
        ({"distance_loss": "l2"}, "distance_loss must be one of"),
        ({"transition": "stochastic"}, "transition must be one of"),
        ({"base_scale": "std"}, "base_scale must be one of"),
        ({"gamma": 1.0}, "gamma must lie in"),
        ({"gamma": 0.0}, "gamma must lie in"),
    ]:
        with pytest.raises(ValueError, match=match):
            make_metric_loss(**kwargs)
    with pytest.raises(ValueError, match="exactly one of base_encoder"):
        RecursiveMetricLoss(nn.Linear(OBS, D), ForwardModel(D, A), num_actions=A)
    small = dict(latent_dim=D, hidden_channels=(4,), kernel_sizes=(3, 3), pool_after=(1, 1))
    with pytest.raises(ValueError, match=r"base encoder was built for observations of shape \(3, 10, 10\)"):
        RecursiveMetricLoss(
            CoordConvEncoder((3, 8, 8), **small),
            ForwardModel(D, A),
            num_actions=A,
            base_encoder=CoordConvEncoder((3, 10, 10), **small),
        )
    for tau in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="tau must lie in"):
            FusedSoftUpdate(loss, tau=tau)


def test_inverse_dynamics_loss_learns_actions_of_a_toy_mdp():
    # 12 one-hot states on a ring; the action (0: +1, 1: -1, 2: +3) is identifiable from (s, s').
    torch.manual_seed(0)
    n = 12
    s = torch.arange(n).repeat_interleave(3)
    a = torch.arange(3).repeat(n)
    s2 = (s + torch.tensor([1, -1, 3])[a]) % n
    eye = torch.eye(n)
    td = TensorDict({"observation": eye[s], "action": a, ("next", "observation"): eye[s2]}, [len(s)])
    encoder = nn.Sequential(nn.Linear(n, 16), nn.ReLU())
    loss = InverseDynamicsLoss(encoder, InverseDynamicsHead(16, 3, hidden=32))
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    first = loss(td)
    assert not first["accuracy"].requires_grad and first["loss_inverse"].requires_grad
    for _ in range(300):
        out = loss(td)
        opt.zero_grad()
        out["loss_inverse"].backward()
        opt.step()
    assert out["accuracy"] == 1.0 and out["loss_inverse"] < first["loss_inverse"] / 10
    assert first["loss_inverse"].item() == pytest.approx(math.log(3), rel=0.2)


def test_inverse_dynamics_loss_options_and_keys():
    encoder = CoordConvEncoder(
        (3, 8, 8), latent_dim=16, hidden_channels=(8, 8), kernel_sizes=(1, 3, 3), pool_after=(1, 2, 1)
    )
    fwd = ForwardModel(16, 4)
    loss = InverseDynamicsLoss(encoder, InverseDynamicsHead(16, 4), forward_model=fwd)
    td = TensorDict(
        {"obs": torch.randn(5, 3, 8, 8), "a": torch.randint(4, (5,)), ("next", "obs"): torch.randn(5, 3, 8, 8)}, [5]
    )
    loss.set_keys(observation="obs", action="a", next_observation=("next", "obs"))
    out = loss(td)
    assert set(out.keys()) == {"loss_inverse", "loss_forward", "accuracy"}
    (out["loss_inverse"] + out["loss_forward"]).backward()
    assert all(p.grad is not None for p in encoder.parameters())
    td["a"] = torch.zeros(5, 4, dtype=torch.int64)
    with pytest.raises(ValueError, match="one action index per transition"):
        loss(td)


def test_coordconv_encoder_shapes_and_errors():
    enc = CoordConvEncoder((3, 20, 20))
    assert enc(torch.zeros(2, 3, 20, 20)).shape == (2, 128)
    assert enc(torch.zeros(4, 2, 3, 20, 20)).shape == (4, 2, 128)
    assert sum(isinstance(m, nn.Conv2d) for m in enc.modules()) == 6
    # The coordinate channels distinguish positions: a shifted dot gives another latent.
    a = torch.full((1, 3, 20, 20), -1.0)
    b = a.clone()
    a[0, 1, 3, 3] = 1
    b[0, 1, 15, 15] = 1
    assert not torch.allclose(enc(a), enc(b))
    with pytest.raises(ValueError, match="built for observations of shape"):
        enc(torch.zeros(1, 3, 8, 8))
    with pytest.raises(TypeError, match="float32 observations"):
        enc(torch.zeros(1, 3, 20, 20, dtype=torch.float64))
    with pytest.raises(TypeError, match="float32 observations"):
        enc(torch.zeros(1, 3, 20, 20, dtype=torch.int64))
    frames = torch.randint(0, 256, (2, 3, 20, 20), dtype=torch.uint8)  # RGB frames are scaled to [0, 1]
    assert torch.allclose(enc(frames), enc(frames.float() / 255))


def test_difference_head_is_the_pair_head_reparametrised():
    # [z, z' - z] is an invertible linear map of [z, z']: a pair head's first layer
    # [W1, W2] equals a difference head's [W1 + W2, W2] on every input.
    torch.manual_seed(0)
    pair, diff = InverseDynamicsHead(6, 4, hidden=16), InverseDynamicsHead(6, 4, hidden=16, inputs="difference")
    diff.net.load_state_dict(pair.net.state_dict())
    with torch.no_grad():
        w = pair.net[0].weight
        diff.net[0].weight.copy_(torch.cat((w[:, :6] + w[:, 6:], w[:, 6:]), 1))
    z, z_next = torch.randn(5, 6), torch.randn(5, 6)
    torch.testing.assert_close(diff(z, z_next), pair(z, z_next))
    with pytest.raises(ValueError, match="inputs must be one of pair, difference"):
        InverseDynamicsHead(6, 4, inputs="sum")


def test_head_state_dict_records_its_inputs():
    # Same shapes both ways: a pair head's weights must not load silently into a difference head.
    pair, diff = InverseDynamicsHead(6, 4, hidden=16), InverseDynamicsHead(6, 4, hidden=16, inputs="difference")
    with pytest.raises(ValueError, match="single_step.head_inputs=pair"):
        diff.load_state_dict(pair.state_dict())
    again = InverseDynamicsHead(6, 4, hidden=16, inputs="difference")
    again.load_state_dict(diff.state_dict())  # the same parametrisation loads
    torch.testing.assert_close(again.net[0].weight, diff.net[0].weight)
    old = {k: v for k, v in pair.state_dict().items() if not k.endswith("_extra_state")}  # before the record
    with pytest.warns(UserWarning, match="does not record what its MLP reads"):
        InverseDynamicsHead(6, 4, hidden=16).load_state_dict(old)
    # inside a loss module (a stage checkpoint), the check holds at its prefix too
    enc = nn.Linear(3, 6)
    saved = InverseDynamicsLoss(enc, pair).state_dict()
    with pytest.raises(ValueError, match="reads inputs='pair'"):
        InverseDynamicsLoss(nn.Linear(3, 6), InverseDynamicsHead(6, 4, hidden=16, inputs="difference")).load_state_dict(
            saved
        )
