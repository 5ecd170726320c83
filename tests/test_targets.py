"""The target modes of RecursiveMetricLoss (successors, same_action, coupled_walk), the extra
pair terms, and the Nav2D data that feeds them, against independent expectations."""

import itertools

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_simmetric.analysis import exact_recursive_metric
from torchrl_simmetric.data.nav2d_codec import Nav2DDecoder
from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.envs.grid import move
from torchrl_simmetric.objectives import RecursiveMetricLoss

S, A = 8, 3  # a small deterministic tabular MDP


def tabular(seed=0, num_states=S, num_actions=A):
    g = torch.Generator().manual_seed(seed)
    T = torch.randint(0, num_states, (num_states, num_actions), generator=g)
    psi = nn.Linear(num_states, 6, bias=False)
    with torch.no_grad():
        psi.weight.copy_(torch.rand(6, num_states, generator=g))
    psi.requires_grad_(False)
    return T, psi


def tabular_batch(T, walk_actions=None):
    """Every (state, action) once, one-hot, with successors and (optionally) a coupled walk."""
    num_states, num_actions = T.shape
    eye = torch.eye(num_states)
    s = torch.arange(num_states).repeat_interleave(num_actions)
    a = torch.arange(num_actions).repeat(num_states)
    td = TensorDict(
        {
            "observation": eye[s],
            "action": a,
            ("next", "observation"): eye[T[s, a]],
            ("successors", "observation"): eye[T[s]],
        },
        [len(s)],
    )
    if walk_actions is not None:
        td["walk", "observation"] = walk_frames(T, s, walk_actions)
    return td


def walk_frames(T, states, walk_actions):
    """One-hot states along the walk of ``walk_actions`` from each of ``states``: ``[N, n, S]``."""
    eye = torch.eye(T.shape[0])
    cur, frames = states, []
    for w in walk_actions.tolist():
        cur = T[cur, w]
        frames.append(eye[cur])
    return torch.stack(frames, 1)


def train(targets, steps, *, walk_steps=3, seed=0, lr=3e-3, tau=0.05, **kwargs):
    """Train phi (linear on one-hot states) with ``targets``; (learned, exact) distances."""
    T, psi = tabular(seed)
    torch.manual_seed(seed)
    eye = torch.eye(S)
    C = torch.cdist(psi(eye), psi(eye), p=1)
    exact = exact_recursive_metric(T, C, gamma=0.75).float()
    phi = nn.Linear(S, 32, bias=False)
    loss = RecursiveMetricLoss(phi, None, base_encoder=psi, num_actions=A, gamma=0.75, targets=targets, **kwargs)
    updater = SoftUpdate(loss, tau=tau)
    opt = torch.optim.Adam(loss.parameters(), lr=lr)
    for _ in range(steps):
        walk = torch.randint(A, (walk_steps,)) if targets == "coupled_walk" else None
        out = loss(tabular_batch(T, walk))
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
        updater.step()
    learned = torch.cdist(phi(eye), phi(eye), p=1).detach()
    iu = torch.triu_indices(S, S, 1)
    return learned[iu[0], iu[1]], exact[iu[0], iu[1]]


@pytest.mark.slow
@pytest.mark.parametrize("targets", ["successors", "same_action", "coupled_walk"])
def test_each_target_mode_learns_the_exact_metric(targets):
    # coupled_walk: a one-step walk here; longer walks sample noisier targets (a 2-step walk
    # reached Pearson 0.946-0.981 over two seeds at this budget, the 1-step 0.977)
    learned, exact = train(targets, steps=700, walk_steps=1)
    pearson = torch.corrcoef(torch.stack([learned, exact]))[0, 1]
    relative_error = (learned - exact).abs().mean() / exact.mean()
    assert pearson >= 0.95, pearson
    assert relative_error <= 0.1, relative_error


def test_coupled_walk_identity_on_a_small_mdp():
    """d(x, y) = (1 - gamma) sum_t gamma^t E[C(x_t, y_t)], x_t and y_t driven by the same
    uniformly random actions: every action sequence of length H enumerated."""
    T, psi = tabular(seed=1, num_states=5, num_actions=2)
    eye = torch.eye(5)
    C = torch.cdist(psi(eye), psi(eye), p=1).double()
    gamma, horizon = 0.6, 14
    exact = exact_recursive_metric(T, C, gamma=gamma)
    seqs = torch.tensor(list(itertools.product(range(2), repeat=horizon)))  # [2^H, H]: every sequence
    cur = torch.arange(5).expand(len(seqs), 5)  # [2^H, 5]: every state, moved by each sequence
    total = C.clone() * len(seqs)  # t = 0
    for t in range(1, horizon + 1):
        cur = T[cur, seqs[:, t - 1 : t]]
        total += gamma**t * C[cur.unsqueeze(2), cur.unsqueeze(1)].sum(0)
    walk = (1 - gamma) * total / len(seqs)
    # truncated after H steps: the rest weighs at most gamma^(H+1) max C
    assert torch.allclose(walk, exact, atol=gamma ** (horizon + 1) * float(C.max()) + 1e-9)
    assert not torch.allclose(walk, (1 - gamma) * C)  # the future terms matter here


def test_coupled_walk_target_is_the_n_step_sum():
    T, psi = tabular(seed=2)
    phi = nn.Linear(S, 4, bias=False)
    loss = RecursiveMetricLoss(phi, None, base_encoder=psi, num_actions=A, gamma=0.75, targets="coupled_walk")
    walk = torch.tensor([2, 0])
    td = tabular_batch(T, walk)
    target = loss.target_distance(td)
    x, steps = td["observation"], td["walk", "observation"]
    g = 0.75
    expected = (1 - g) * torch.cdist(psi(x), psi(x), p=1)
    expected += (1 - g) * g * torch.cdist(psi(steps[:, 0]), psi(steps[:, 0]), p=1)
    expected += g**2 * torch.cdist(phi(steps[:, 1]), phi(steps[:, 1]), p=1)  # target phi = phi at start
    assert torch.allclose(target, expected, atol=1e-5)


def test_successor_targets_are_eq2_written_out():
    T, psi = tabular(seed=3)
    phi = nn.Linear(S, 4, bias=False)
    loss = RecursiveMetricLoss(
        phi, None, base_encoder=psi, num_actions=A, gamma=0.5, targets="successors", action_reduction="max"
    )
    td = tabular_batch(T)
    target = loss.target_distance(td)
    x, succ = td["observation"], td["successors", "observation"]
    for i, j in [(0, 5), (3, 3), (7, 20)]:
        per_action = [
            0.5 * (psi(x[i]) - psi(x[j])).abs().sum() + 0.5 * (phi(succ[i, a]) - phi(succ[j, a])).abs().sum()
            for a in range(A)
        ]
        assert torch.allclose(target[i, j], torch.stack(per_action).max(), atol=1e-5)


def test_same_action_mask_keeps_only_pairs_with_equal_actions():
    T, psi = tabular(seed=4)
    phi = nn.Linear(S, 4, bias=False)
    loss = RecursiveMetricLoss(phi, None, base_encoder=psi, num_actions=A, gamma=0.75, targets="same_action")
    td = tabular_batch(T)
    out = loss(td)
    x, nxt, a = td["observation"], td["next", "observation"], td["action"]
    errors = []
    for i in range(len(x)):
        for j in range(len(x)):
            if a[i] == a[j]:
                t = 0.25 * (psi(x[i]) - psi(x[j])).abs().sum() + 0.75 * (phi(nxt[i]) - phi(nxt[j])).abs().sum()
                errors.append(((phi(x[i]) - phi(x[j])).abs().sum() - t) ** 2)
    assert len(errors) == len(x) ** 2 // A
    assert torch.allclose(out["loss_metric"], torch.stack(errors).mean(), atol=1e-5)
    assert "loss_forward" not in out.keys()


@pytest.mark.parametrize("rows", [None, 5])
@pytest.mark.parametrize("targets", ["latent_model", "successors", "coupled_walk"])
def test_partner_pairs_keep_their_exact_targets(targets, rows):
    """loss_<name>_pairs trains each (x_i, partner_i) towards the target eq. 2 gives that pair,
    with the batch's C divisor (over all samples, also when only the first ``partner_rows``
    samples' partners are trained); and its gradient reaches phi only."""
    from torchrl_simmetric.modules import ForwardModel

    T, psi = tabular(seed=5)
    torch.manual_seed(0)
    phi = nn.Linear(S, 4, bias=False)
    model = ForwardModel(4, A, hidden=8) if targets == "latent_model" else None
    loss = RecursiveMetricLoss(
        phi,
        model,
        base_encoder=psi,
        num_actions=A,
        gamma=0.75,
        targets=targets,
        base_scale="batch_mean",
        partners={"near": 3.0},
        partner_rows=rows,
    )
    walk = torch.tensor([1, 2, 0])
    td = tabular_batch(T, walk)
    partner_states = (torch.arange(len(td)) * 5 + 1) % S
    td["partners", "near"] = _states_batch(T, partner_states, td, walk)
    out = loss(td)
    x, p = td["observation"], td["partners", "near", "observation"]
    c_all = torch.cdist(psi(x), psi(x), p=1)
    scale = c_all.mean()
    c = (psi(x) - psi(p)).abs().sum(-1) / scale
    if targets == "successors":
        sx, sp = td["successors", "observation"], td["partners", "near", "successors", "observation"]
        w = torch.stack([(phi(sx[:, a]) - phi(sp[:, a])).abs().sum(-1) for a in range(A)], -1)
        expected = (0.25 * c.unsqueeze(-1) + 0.75 * w).mean(-1)
    elif targets == "latent_model":
        w = torch.stack(
            [
                (model(phi(x), torch.full((len(x),), a)) - model(phi(p), torch.full((len(x),), a))).abs().sum(-1)
                for a in range(A)
            ],
            -1,
        )
        expected = (0.25 * c.unsqueeze(-1) + 0.75 * w).mean(-1)
    else:
        wx, wp = td["walk", "observation"], td["partners", "near", "walk", "observation"]
        expected = 0.25 * c
        for t in (1, 2):
            expected = expected + 0.25 * 0.75**t * (psi(wx[:, t - 1]) - psi(wp[:, t - 1])).abs().sum(-1) / scale
        expected = expected + 0.75**3 * (phi(wx[:, 2]) - phi(wp[:, 2])).abs().sum(-1)
    latent = (phi(x) - phi(p)).abs().sum(-1)
    if rows is not None:
        assert rows < len(x)
        expected, latent = expected[:rows], latent[:rows]
    assert torch.allclose(out["near_target_distance"], expected.mean(), atol=1e-5)
    assert torch.allclose(out["loss_near_pairs"], 3.0 * (latent - expected).pow(2).mean(), atol=1e-5)
    loss.zero_grad()
    out["loss_near_pairs"].backward()
    assert phi.weight.grad is not None and phi.weight.grad.abs().sum() > 0
    if model is not None:
        assert all(q.grad is None for q in model.parameters())


def test_partner_loss_gives_the_pair_terms_their_own_error():
    """partner_loss="log": the pair term is weight * mean (log(l + e) - log(t + e))^2 with e =
    relative_floor * its mean target, while the all-pairs term keeps distance_loss (mse)."""
    T, psi = tabular(seed=5)
    torch.manual_seed(0)
    phi = nn.Linear(S, 4, bias=False)
    common = dict(base_encoder=psi, num_actions=A, gamma=0.75, targets="successors", base_scale="batch_mean")
    common.update(partners={"near": 2.0}, relative_floor=0.01)
    td = tabular_batch(T, torch.tensor([1, 2, 0]))
    td["partners", "near"] = _states_batch(T, (torch.arange(len(td)) * 5 + 1) % S, td, torch.tensor([1, 2, 0]))
    plain = RecursiveMetricLoss(phi, None, **common)(td)
    out = RecursiveMetricLoss(phi, None, partner_loss="log", **common)(td)
    assert torch.allclose(out["loss_metric"], plain["loss_metric"])  # the all-pairs term: still mse
    t = out["near_target_distance"]  # the pair targets are the same; only their error changes
    assert torch.allclose(t, plain["near_target_distance"])
    x, p = td["observation"], td["partners", "near", "observation"]
    latent = (phi(x) - phi(p)).abs().sum(-1)
    # The pair targets by hand (eq. 2 with successors, as in the test above), then both errors.
    sx, sp = td["successors", "observation"], td["partners", "near", "successors", "observation"]
    c = (psi(x) - psi(p)).abs().sum(-1) / torch.cdist(psi(x), psi(x), p=1).mean()
    w = torch.stack([(phi(sx[:, a]) - phi(sp[:, a])).abs().sum(-1) for a in range(A)], -1)
    target = (0.25 * c.unsqueeze(-1) + 0.75 * w).mean(-1)
    floor = 0.01 * target.mean()
    expected = 2.0 * (torch.log(latent + floor) - torch.log(target + floor)).pow(2).mean()
    assert torch.allclose(out["loss_near_pairs"], expected, atol=1e-6)
    assert torch.allclose(plain["loss_near_pairs"], 2.0 * (latent - target).pow(2).mean(), atol=1e-6)
    assert not torch.allclose(out["loss_near_pairs"], plain["loss_near_pairs"])


def _states_batch(T, states, like, walk):
    """A batch laid out like ``like`` (same actions) for the given states."""
    eye = torch.eye(T.shape[0])
    a = like["action"]
    td = TensorDict(
        {
            "observation": eye[states],
            ("next", "observation"): eye[T[states, a]],
            ("successors", "observation"): eye[T[states]],
        },
        [len(states)],
    )
    td["walk", "observation"] = walk_frames(T, states, walk)
    return td


def test_bad_target_options_and_missing_keys_are_refused():
    T, psi = tabular()
    phi = nn.Linear(S, 4)
    from torchrl_simmetric.modules import ForwardModel

    for kwargs, match in [
        ({"targets": "model"}, "targets must be one of"),
        ({"targets": "latent_model", "forward_model": None}, "needs a forward_model"),
        ({"targets": "successors", "forward_model": ForwardModel(4, A)}, "uses no forward model"),
        ({"targets": "coupled_walk", "action_reduction": "max"}, "action_reduction='mean' only"),
        ({"targets": "successors", "transition": "gaussian"}, "use targets='latent_model'"),
        ({"targets": "successors", "partners": {"a b": 1.0}}, "partners must map names"),
        ({"targets": "successors", "partners": {"a": 1.0}, "partner_rows": 0}, "partner_rows must be"),
        ({"targets": "successors", "distance_loss": "huber"}, "distance_loss must be one of"),
        ({"targets": "successors", "partner_loss": "l2"}, "partner_loss must be one of"),
    ]:
        model = kwargs.pop("forward_model", None)
        with pytest.raises(ValueError, match=match):
            RecursiveMetricLoss(phi, model, base_encoder=psi, num_actions=A, **kwargs)
    loss = RecursiveMetricLoss(phi, None, base_encoder=psi, num_actions=A, targets="successors")
    td = tabular_batch(T)
    del td["successors"]
    with pytest.raises(KeyError, match=r"successors.*set_keys\(successors="):
        loss(td)
    td = tabular_batch(T)
    td["successors", "observation"] = td["successors", "observation"][:, :2]
    with pytest.raises(ValueError, match="must be \\[B, num_actions"):
        loss(td)
    loss = RecursiveMetricLoss(
        phi, None, base_encoder=psi, num_actions=A, targets="successors", partners={"obstacle": 1.0}
    )
    with pytest.raises(KeyError, match="partners.*obstacle"):
        loss(tabular_batch(T))


@pytest.mark.parametrize("distance_loss", ["relative", "log"])
def test_relative_and_log_errors_vanish_exactly_at_the_target(distance_loss):
    T, psi = tabular(seed=6)
    phi = nn.Linear(S, 4, bias=False)
    loss = RecursiveMetricLoss(
        phi,
        None,
        base_encoder=psi,
        num_actions=A,
        targets="successors",
        distance_loss=distance_loss,
        relative_floor=1e-3,
    )
    latent = torch.tensor([[0.0, 1.0], [2.0, 0.0]])
    assert float(loss._error(latent, latent.clone())) == 0.0
    t = torch.tensor([[0.0, 1.0], [0.01, 0.0]])
    small_miss, big_miss = t.clone(), t.clone()
    small_miss[1, 0] = 0.02  # 2x on a small distance
    big_miss[0, 1] = 1.01  # 1 % on a large one
    # both weigh the small distance's 2x miss far above a 1 % miss of a large one
    assert float(loss._error(small_miss, t)) > 100 * float(loss._error(big_miss, t))


def _records(td, action):
    """Compact dataset records (as the Nav2D codec stores them) of the env states ``td``."""
    n = len(action)
    obstacles = td["observation"][:, 0] > 0
    return TensorDict(
        {
            "episode": torch.arange(n),
            "obstacles": obstacles,
            "achieved_goal": td["achieved_goal"],
            "desired_goal": td["desired_goal"],
            "action": action,
            ("next", "achieved_goal"): move(obstacles, td["achieved_goal"], action),
            ("next", "reward"): torch.zeros(n, 1),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )


def _nav2d_states(n=48, seed=3):
    env = Nav2DEnv(batch_size=(n,), seed=seed, grid_size=6, num_obstacles=6, min_goal_dist=3)
    return env, env.reset()


def test_nav2d_successors_equal_the_env_step_for_every_action():
    n = 48
    _, td = _nav2d_states(n)
    records = _records(td, torch.zeros(n, dtype=torch.int64))
    batch = Nav2DDecoder(None, show_goal=True, successors=True)(records)
    succ = batch["successors", "observation"]
    blocked = 0
    for a in range(4):
        env, state = _nav2d_states(n)  # the same worlds, stepped with action a
        state["action"] = torch.full((n,), a)
        stepped = env.step(state)["next", "observation"]
        assert torch.equal(succ[:, a], stepped), a
        blocked += int((stepped == state["observation"]).flatten(1).all(-1).sum())
    assert blocked > 0  # some agents stand next to a wall or an obstacle


def test_nav2d_partners_and_walk():
    n = 64
    _, td = _nav2d_states(n, seed=5)
    obstacles = td["observation"][:, 0] > 0
    action = torch.randint(4, (n,), generator=torch.Generator().manual_seed(0))
    records = _records(td, action)
    torch.manual_seed(0)
    batch = Nav2DDecoder(None, successors=True, walk_steps=3, partners=("obstacle", "move"))(records)
    obs = batch["observation"]
    near = batch["partners", "obstacle", "observation"]
    # one more obstacle, on a free cell that is not the agent's; the agent channel unchanged
    assert torch.equal(((near[:, 0] > 0) & ~(obs[:, 0] > 0)).flatten(1).sum(-1), torch.ones(n, dtype=torch.int64))
    assert torch.equal(near[:, 1:], obs[:, 1:])
    moved = batch["partners", "move", "observation"]
    agent = td["achieved_goal"]
    cell = (moved[:, 1] > 0).flatten(1).float().argmax(-1)
    moved_cell = torch.stack((cell // 6, cell % 6), -1)
    assert torch.equal((moved_cell - agent).abs().sum(-1), torch.ones(n, dtype=torch.int64))  # one cell away
    assert torch.equal(moved[:, 0], obs[:, 0])
    # the walk: one action sequence for the whole batch, applied to each state and its partners
    acts = batch["walk", "action"]
    assert (acts == acts[:1]).all()
    cur = agent
    for t, a in enumerate(acts[0].tolist()):
        cur = move(obstacles, cur, torch.full((n,), a))
        assert torch.equal(
            (batch["walk", "observation"][:, t, 1] > 0).flatten(1).float().argmax(-1), cur[:, 0] * 6 + cur[:, 1]
        )
    # partner successors / next follow the partner's own map
    p_obst = near[:, 0] > 0
    assert torch.equal(
        batch["partners", "obstacle", "next", "observation"][:, 1] > 0,
        torch.nn.functional.one_hot(move(p_obst, agent, action)[:, 0] * 6 + move(p_obst, agent, action)[:, 1], 36)
        .bool()
        .reshape(n, 6, 6),
    )


def test_nav2d_obstacle_near_partner_draws_distance_d_with_probability_one_over_d():
    """obstacle_near: one more obstacle on a free cell (not the agent's), at L1 distance d from
    the agent with probability proportional to 1 / d over the distances that have a free cell,
    every free cell at that distance equally likely: checked against counts of 20,000 draws."""
    _, td = _nav2d_states(1, seed=3)
    n = 20_000
    obstacles = (td["observation"][:, 0] > 0).expand(n, 6, 6)
    agent = td["achieved_goal"].expand(n, 2)
    records = _records(td.expand(n).clone(), torch.zeros(n, dtype=torch.int64))
    torch.manual_seed(1)
    near = Nav2DDecoder(None, partners=("obstacle_near",))(records)["partners", "obstacle_near", "observation"]
    added = (near[:, 0] > 0) & ~obstacles
    assert torch.equal(added.flatten(1).sum(-1), torch.ones(n, dtype=torch.int64))  # exactly one, on a free cell
    cell = added.flatten(1).float().argmax(-1)
    dist = (torch.stack((cell // 6, cell % 6), -1) - agent).abs().sum(-1)
    # the expectation, from the map: free cells per distance (the agent's own cell is not free)
    r, c = torch.meshgrid(torch.arange(6), torch.arange(6), indexing="ij")
    cell_dist = ((r - agent[0, 0]).abs() + (c - agent[0, 1]).abs()).flatten()
    free = ~obstacles[0].flatten()
    free[agent[0, 0] * 6 + agent[0, 1]] = False
    ds = sorted({int(d) for d in cell_dist[free]})
    expected = torch.tensor([1.0 / d for d in ds])
    expected /= expected.sum()
    observed = torch.tensor([float((dist == d).float().mean()) for d in ds])
    assert torch.allclose(observed, expected, atol=0.015), (observed, expected)
    for d in ds:  # within one distance, every free cell about equally often
        cells = (cell_dist == d) & free
        counts = torch.bincount(cell[dist == d], minlength=36)[cells].float()
        assert counts.min() > 0.75 * counts.mean()


def test_coupled_walk_trains_only_pairs_that_share_a_sequence():
    """With ("walk", "action") in the batch, a batch may hold several walks: pairs walked by
    different sequences are left out of loss_metric (their target would not be eq. 2's)."""
    T, psi = tabular(seed=7)
    phi = nn.Linear(S, 4, bias=False)
    loss = RecursiveMetricLoss(phi, None, base_encoder=psi, num_actions=A, gamma=0.75, targets="coupled_walk")
    seqs = torch.tensor([[0, 2], [1, 1]])
    a, b = tabular_batch(T, seqs[0]), tabular_batch(T, seqs[1])
    td = torch.cat([a, b])
    td["walk", "action"] = seqs.repeat_interleave(len(a), 0)
    out = loss(td)
    x, steps = td["observation"], td["walk", "observation"]
    g = 0.75
    errors = []
    for i in range(len(td)):
        for j in range(len(td)):
            if i // len(a) != j // len(a):
                continue
            t = (1 - g) * (psi(x[i]) - psi(x[j])).abs().sum() + (1 - g) * g * (
                psi(steps[i, 0]) - psi(steps[j, 0])
            ).abs().sum()
            t = t + g**2 * (phi(steps[i, 1]) - phi(steps[j, 1])).abs().sum()
            errors.append(((phi(x[i]) - phi(x[j])).abs().sum() - t) ** 2)
    assert torch.allclose(out["loss_metric"], torch.stack(errors).mean(), atol=1e-5)
    # one shared sequence: every pair counts (the plain mean)
    td["walk", "action"] = seqs[:1].expand(len(td), 2)
    assert not torch.allclose(loss(td)["loss_metric"], out["loss_metric"])


def test_nav2d_walk_groups():
    n = 12
    _, td = _nav2d_states(n, seed=9)
    records = _records(td, torch.zeros(n, dtype=torch.int64))
    torch.manual_seed(1)
    batch = Nav2DDecoder(None, walk_steps=5, walk_groups=3, partners=("move",))(records)
    acts = batch["walk", "action"]
    assert torch.equal(acts, acts[torch.arange(n) % 3])  # sample i walks sequence i mod 3
    assert len({tuple(r) for r in acts.tolist()}) == 3
    assert torch.equal(batch["partners", "move", "walk", "action"], acts)
    with pytest.raises(ValueError, match="walk_groups must be >= 1"):
        Nav2DDecoder(None, walk_steps=2, walk_groups=0)


# ---------------------------------------------------------------- estimator objects


def _estimator_cases():
    from torchrl_simmetric.modules import ForwardModel, GaussianForwardModel
    from torchrl_simmetric.objectives import (
        CoupledWalkTargets,
        LatentModelTargets,
        SameActionTargets,
        SuccessorTargets,
    )

    return [
        ("latent_model", {"forward_model": ForwardModel(4, A)}, lambda m: LatentModelTargets(m)),
        (
            "latent_model",
            {"forward_model": GaussianForwardModel(4, A), "transition": "gaussian"},
            lambda m: LatentModelTargets(m, transition="gaussian"),
        ),
        ("successors", {}, lambda m: SuccessorTargets()),
        ("same_action", {}, lambda m: SameActionTargets()),
        ("coupled_walk", {}, lambda m: CoupledWalkTargets(steps=3)),
    ]


@pytest.mark.parametrize("case", range(5))
def test_an_estimator_object_gives_the_same_loss_as_its_shorthand(case):
    shorthand, kwargs, build = _estimator_cases()[case]
    T, psi = tabular()
    td = tabular_batch(T, walk_actions=torch.tensor([0, 2, 1]))
    results = []
    for use_object in (False, True):
        torch.manual_seed(3)
        phi = nn.Linear(S, 4)
        model = kwargs.get("forward_model")
        model = None if model is None else type(model)(4, A)
        if use_object:
            loss = RecursiveMetricLoss(phi, targets=build(model), base_encoder=psi, num_actions=A)
        else:
            loss = RecursiveMetricLoss(
                phi, model, targets=shorthand, transition=kwargs.get("transition", "deterministic"),
                base_encoder=psi, num_actions=A,
            )  # fmt: skip
        assert loss.targets == shorthand and (loss.forward_model is model)
        results.append((loss(td), loss.in_keys, loss.out_keys))
    (a, keys_a, out_a), (b, keys_b, out_b) = results
    assert keys_a == keys_b and out_a == out_b and sorted(a.keys()) == sorted(b.keys())
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key


def test_a_user_estimator_needs_no_edit_of_the_loss():
    """An estimator written here, outside the library, that switches the future term off:
    d_hat = (1 - gamma) C, checked against C computed by hand."""
    from torchrl_simmetric.objectives import TargetEstimator
    from torchrl_simmetric.objectives.estimators import Future

    class NoFuture(TargetEstimator):
        name = "no_future"

        def inputs(self, loss, tensordict, obs, first, root):
            return [], []

        def future(self, loss, tensordict, obs, zbar, psi, first):
            return Future(base=psi[0]), None

        def target(self, loss, base, x, y, perm, scale):
            return (1.0 - loss.gamma) * base

    T, psi = tabular()
    td = tabular_batch(T)
    loss = RecursiveMetricLoss(nn.Linear(S, 4), targets=NoFuture(), base_encoder=psi, num_actions=A, gamma=0.6)
    z = psi(td["observation"])
    expected = 0.4 * (z.unsqueeze(1) - z.unsqueeze(0)).abs().sum(-1)
    assert torch.allclose(loss.target_distance(td), expected, atol=1e-6)
    out = loss(td)
    assert loss.targets == "no_future" and "loss_forward" not in out.keys()
    assert loss.in_keys == ["observation", "action", ("next", "observation")]


def test_estimator_combinations_that_make_no_sense_are_refused():
    from torchrl_simmetric.modules import ForwardModel
    from torchrl_simmetric.objectives import CoupledWalkTargets, LatentModelTargets, SuccessorTargets

    T, psi = tabular()
    phi = nn.Linear(S, 4)
    with pytest.raises(ValueError, match="needs a forward_model"):
        LatentModelTargets(None)
    with pytest.raises(ValueError, match="transition must be one of"):
        LatentModelTargets(ForwardModel(4, A), transition="poisson")
    with pytest.raises(ValueError, match="steps must be a positive int"):
        CoupledWalkTargets(steps=0)
    with pytest.raises(ValueError, match=r"pass the forward model and transition to\s+LatentModelTargets"):
        RecursiveMetricLoss(phi, ForwardModel(4, A), targets=SuccessorTargets(), base_encoder=psi, num_actions=A)
    with pytest.raises(ValueError, match="action_reduction='mean' only"):
        RecursiveMetricLoss(phi, targets=CoupledWalkTargets(), base_encoder=psi, num_actions=A, action_reduction="max")
    with pytest.raises(ValueError, match="pass base_encoder instead"):
        RecursiveMetricLoss(
            phi, targets=CoupledWalkTargets(), base_distance=lambda td: torch.zeros(2, 2), num_actions=A
        )
    with pytest.raises(ValueError, match="or a TargetEstimator"):
        RecursiveMetricLoss(phi, targets=object(), base_encoder=psi, num_actions=A)
    loss = RecursiveMetricLoss(phi, targets=CoupledWalkTargets(steps=4), base_encoder=psi, num_actions=A)
    with pytest.raises(ValueError, match=r"walks of 3 steps.*CoupledWalkTargets\(steps=4\)"):
        loss(tabular_batch(T, walk_actions=torch.tensor([0, 1, 2])))


def test_the_old_soft_update_module_name_warns_and_still_works():
    import importlib
    import sys

    sys.modules.pop("torchrl_simmetric.objectives.target", None)
    with pytest.warns(DeprecationWarning, match="objectives.soft_update"):
        old = importlib.import_module("torchrl_simmetric.objectives.target")
    from torchrl_simmetric.objectives import FusedSoftUpdate

    assert old.FusedSoftUpdate is FusedSoftUpdate
