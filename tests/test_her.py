"""Hindsight relabelling, checked property by property on small buffers fed by a collector."""

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage

from torchrl_simmetric.data import make_expert_policy
from torchrl_simmetric.data.her import GoalReplayBuffer
from torchrl_simmetric.envs import Nav2DEnv

ENV = dict(grid_size=8, num_obstacles=4, min_goal_dist=4, max_steps=20)


def collect(num_envs=4, batches=6, steps=10, seed=0, track_traj_ids=True):
    """Collector batches [N, T] from a batched env (several envs writing at once)."""
    torch.manual_seed(seed)
    env = Nav2DEnv(**ENV, batch_size=(num_envs,), seed=seed)
    collector = Collector(
        env,
        make_expert_policy(env, epsilon=0.7),
        frames_per_batch=num_envs * steps,
        total_frames=num_envs * steps * batches,
        auto_register_policy_transforms=False,
        track_traj_ids=track_traj_ids,
    )
    out = [b.clone() for b in collector]
    collector.shutdown()
    return out


def episodes_of(batches):
    """traj id -> its transitions in time order (the reference, built from the raw batches)."""
    episodes = {}
    for batch in batches:
        for env in range(batch.shape[0]):
            for t in range(batch.shape[1]):
                tr = batch[env, t]
                episodes.setdefault(int(tr["collector", "traj_ids"]), []).append(tr)
    return episodes


def fill(strategy, her_ratio=1.0):
    batches = collect()
    rb = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8, strategy=strategy, her_ratio=her_ratio)
    for batch in batches:
        rb.extend_episodes(batch)
    return rb, episodes_of(batches)


def finished(episode):
    return bool(episode[-1]["next", "done"])


def test_only_finished_episodes_are_stored_and_each_is_contiguous():
    rb, episodes = fill("future")
    done_lengths = {k: len(v) for k, v in episodes.items() if finished(v)}
    assert len(rb) == sum(done_lengths.values())
    stored = rb.storage[: len(rb)]
    traj = stored["episode"].long()
    # Each episode occupies one contiguous block of storage, in time order.
    changes = (traj[1:] != traj[:-1]).sum().item() + 1
    assert changes == len(done_lengths) == len(traj.unique())
    for k, length in done_lengths.items():
        idx = (traj == k).nonzero().flatten()
        assert len(idx) == length and (idx.diff() == 1).all()


def test_without_collector_traj_ids_the_buffer_numbers_the_episodes():
    """The DQN loop's collector tracks no traj ids; the same stream must then be stored with
    the same records and the same partition into episodes, numbered 0, 1, 2... in the order
    they were written, and resuming carries the count on."""
    reference = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8)
    own = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8)
    for batch in collect():
        reference.extend_episodes(batch)
    untracked = collect(track_traj_ids=False)
    assert ("collector", "traj_ids") not in untracked[0].keys(True)
    for batch in untracked:
        own.extend_episodes(batch)
    assert len(own) == len(reference) > 0
    a, b = reference.storage[: len(own)], own.storage[: len(own)]
    assert (a.exclude("episode") == b.exclude("episode")).all()
    ids, theirs = b["episode"].long(), a["episode"].long()
    assert torch.equal(ids[1:] != ids[:-1], theirs[1:] != theirs[:-1])  # same episode boundaries
    assert torch.equal(ids.unique_consecutive(), torch.arange(len(theirs.unique())))
    copy = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8)
    copy.load_state_dict(own.state_dict())
    last = collect(batches=2, seed=1, track_traj_ids=False)
    for batch in last:
        copy.extend_episodes(batch)
    assert copy.storage[len(own)]["episode"].item() == ids.max().item() + 1


def test_a_collector_that_refills_one_buffer_is_refused():
    """Running episodes wait as views of their batch: a batch that arrives in the memory of
    the previous one (return_same_td=True) would have overwritten them, so it is refused;
    a clone of it is stored exactly like the original batches."""
    batches = collect()
    reference = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8)
    refilled = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8)
    shared = batches[0].clone()
    for batch in batches:
        reference.extend_episodes(batch)
        shared.update_(batch)
        refilled.extend_episodes(shared.clone())
    assert len(refilled) == len(reference) > 0
    assert (refilled.storage[: len(refilled)] == reference.storage[: len(reference)]).all()
    refilled.extend_episodes(shared)
    with pytest.raises(ValueError, match="return_same_td"):
        refilled.extend_episodes(shared)


@pytest.mark.parametrize("strategy", ["future", "final"])
def test_relabelled_goals_come_from_the_same_episode(strategy):
    rb, episodes = fill(strategy)
    for _ in range(5):
        batch = rb.sample(64)
        for i in range(64):
            episode = episodes[int(batch["episode"][i])]
            cells = [tuple(tr["next", "achieved_goal"].tolist()) for tr in episode]
            # Where the sampled transition sits in its episode.
            here = [
                t
                for t, tr in enumerate(episode)
                if tr["achieved_goal"].tolist() == batch["achieved_goal"][i].tolist()
                and int(tr["action"]) == int(batch["action"][i])
            ]
            goal = tuple(batch["desired_goal"][i].tolist())
            if strategy == "final":
                assert goal == cells[-1]
            else:
                assert any(goal in cells[t:] for t in here), (goal, cells)


def test_reward_terminated_done_and_goal_channel_are_recomputed():
    rb, _ = fill("future")
    batch = rb.sample(256)
    reached = (batch["next", "achieved_goal"] == batch["desired_goal"]).all(-1, keepdim=True)
    assert reached.any(), "future relabelling must produce transitions that reach their goal"
    assert torch.equal(batch["next", "terminated"], reached)
    assert torch.equal(batch["next", "reward"], reached.float() - 1)
    assert torch.equal(batch["next", "done"], reached | batch["next", "truncated"])
    rows = torch.arange(256)
    for key in ("observation", ("next", "observation")):
        goal_channel = batch[key][:, 2]
        assert (goal_channel[rows, batch["desired_goal"][:, 0], batch["desired_goal"][:, 1]] == 1).all()
        assert ((goal_channel > 0).flatten(1).sum(-1) == 1).all()
    agent = batch["next", "achieved_goal"]
    assert (batch["next", "observation"][rows, 1, agent[:, 0], agent[:, 1]] == 1).all()


def test_rows_that_are_not_relabelled_keep_the_env_flags():
    rb, episodes = fill("final", her_ratio=0.5)
    torch.manual_seed(1)
    batch = rb.sample(64)
    kept = batch[32:]  # TorchRL relabels the first int(n * her_ratio) rows
    for i in range(32):
        source = episodes[int(kept["episode"][i])]
        step = next(
            t
            for t in source
            if t["achieved_goal"].tolist() == kept["achieved_goal"][i].tolist()
            and t["action"].item() == kept["action"][i].item()
        )
        assert kept["desired_goal"][i].tolist() == source[0]["desired_goal"].tolist()
        assert kept["next", "terminated"][i].item() == step["next", "terminated"].item()


def test_her_ratio_zero_keeps_the_original_goals():
    rb, episodes = fill("future", her_ratio=0.0)
    batch = rb.sample(128)
    for i in range(128):
        episode = episodes[int(batch["episode"][i])]
        assert batch["desired_goal"][i].tolist() == episode[0]["desired_goal"].tolist()


def test_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="unknown HER strategy 'last'.*'final'"):
        GoalReplayBuffer(LazyTensorStorage(10), grid_size=8, strategy="last")


@pytest.mark.parametrize("capacity", [10_000, 64])  # 64: the ring has wrapped
def test_state_dict_round_trip_restores_episodes_and_cursor(capacity):
    batches = collect()
    rb = GoalReplayBuffer(LazyTensorStorage(capacity), grid_size=8, strategy="final", her_ratio=1.0)
    for batch in batches:
        rb.extend_episodes(batch)
    assert (len(rb) == capacity) == (capacity == 64)
    state = rb.state_dict()
    copy = GoalReplayBuffer(LazyTensorStorage(capacity), grid_size=8, strategy="final", her_ratio=1.0)
    copy.load_state_dict(state)
    assert len(copy) == len(rb)
    assert (copy.storage[: len(rb)] == rb.storage[: len(rb)]).all()
    assert copy._writer._cursor == rb._writer._cursor
    # Both buffers write the next records to the same slots and relabel the same way.
    block = rb.storage[:20].clone()
    rb.extend(block)
    copy.extend(block)
    assert (copy.storage[: len(rb)] == rb.storage[: len(rb)]).all()
    torch.manual_seed(3)
    a = rb.sample(16)
    torch.manual_seed(3)
    b = copy.sample(16)
    assert (a == b).all()


# ---- mode="stored": the released code's one relabelled copy per episode ----------------------


def _records(achieved, next_achieved, goal, truncated_last=True):
    """Hand-written Nav2D records of one episode (the fields the relabelling reads)."""
    n = len(achieved)
    cell = lambda cells: torch.tensor(cells, dtype=torch.int8)  # noqa: E731
    reached = [tuple(c) == tuple(goal) for c in next_achieved]
    truncated = torch.zeros(n, 1, dtype=torch.bool)
    truncated[-1] = truncated_last
    from tensordict import TensorDict

    return TensorDict(
        {
            "episode": torch.zeros(n, dtype=torch.int32),
            "action": torch.zeros(n, dtype=torch.int8),
            "achieved_goal": cell(achieved),
            "desired_goal": cell([goal] * n),
            ("next", "achieved_goal"): cell(next_achieved),
            ("next", "reward"): torch.tensor([[0 if r else -1] for r in reached], dtype=torch.int8),
            ("next", "terminated"): torch.tensor([[r] for r in reached]),
            ("next", "truncated"): truncated,
            ("next", "done"): torch.tensor([[r] for r in reached]) | truncated,
        },
        batch_size=[n],
    )


def test_the_hindsight_copy_of_a_hand_written_episode():
    rb = GoalReplayBuffer(LazyTensorStorage(100), grid_size=8, mode="stored")
    # (0,0) -> (0,1) -> (1,1) -> (1,2) -> (1,1) -> bump: ends on (1,1), first reached after step 2
    achieved = [(0, 0), (0, 1), (1, 1), (1, 2), (1, 1)]
    nxt = [(0, 1), (1, 1), (1, 2), (1, 1), (1, 1)]
    copy = rb.hindsight_copy(_records(achieved, nxt, goal=(7, 7)))
    assert copy.shape == (2,)
    assert copy["desired_goal"].tolist() == [[1, 1], [1, 1]]
    assert copy["next", "reward"].flatten().tolist() == [-1, 0]
    assert copy["next", "terminated"].flatten().tolist() == [False, True]
    assert copy["next", "done"].flatten().tolist() == [False, True]
    assert copy["achieved_goal"].tolist() == [list(c) for c in achieved[:2]]
    # an episode that starts on its final cell adds nothing (it never left, or came back)
    back = rb.hindsight_copy(_records([(3, 3), (3, 4)], [(3, 4), (3, 3)], goal=(7, 7)))
    assert back is None
    # a successful episode's copy is the episode itself, flags and rewards included
    success = _records([(0, 0), (0, 1)], [(0, 1), (0, 2)], goal=(0, 2), truncated_last=False)
    assert (rb.hindsight_copy(success) == success).all()


def test_stored_mode_writes_every_transition_then_one_copy_per_finished_episode():
    batches = collect(num_envs=3, batches=5, steps=8)
    rb = GoalReplayBuffer(LazyTensorStorage(10_000), grid_size=8, mode="stored", her_ratio=0.8)
    written = []
    for batch in batches:
        before = len(rb)
        rb.extend_episodes(batch)
        written.append(len(rb) - before)
    # The reference, from the raw transitions: each finished episode adds its length up to the
    # first arrival at its final cell, or nothing if it starts there.
    episodes = episodes_of(batches)
    copies = 0
    for episode in episodes.values():
        if not finished(episode):
            continue
        final = episode[-1]["next", "achieved_goal"].tolist()
        if episode[0]["achieved_goal"].tolist() == final:
            continue
        copies += next(t for t, tr in enumerate(episode) if tr["next", "achieved_goal"].tolist() == final) + 1
    total = sum(b.numel() for b in batches)
    assert len(rb) == total + copies and copies > 0
    assert written[0] >= batches[0].numel()  # learning may start after the very first batch
    assert rb.her_ratio == 0.0  # no relabelling at sample time
    sample = rb.sample(64)
    # observations show the stored goal: the goal channel is lit exactly at desired_goal
    goal = sample["desired_goal"]
    lit = sample["observation"][torch.arange(64), 2, goal[:, 0], goal[:, 1]]
    assert (lit == 1).all() and ((sample["observation"][:, 2] > 0).flatten(1).sum(-1) == 1).all()
    # rewards agree with the goals they carry, for originals and copies alike
    reached = (sample["next", "achieved_goal"] == goal).all(-1, keepdim=True)
    assert torch.equal(sample["next", "reward"], reached.float() - 1)
    assert torch.equal(sample["next", "terminated"], reached)


def test_unknown_her_mode_and_ratio_are_refused():
    with pytest.raises(ValueError, match="unknown HER mode 'both'"):
        GoalReplayBuffer(LazyTensorStorage(10), grid_size=8, mode="both")
    with pytest.raises(ValueError, match="her_ratio must lie in"):
        GoalReplayBuffer(LazyTensorStorage(10), grid_size=8, her_ratio=1.5)
