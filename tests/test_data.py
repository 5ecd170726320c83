import json
import os
import re
import shutil

import pytest
import torch
from conftest import python_bfs, python_move
from tensordict import MemoryMappedTensor

from torchrl_simmetric.data import CollectionSettings, DatasetError, collect_dataset, load_dataset, make_dataset_env
from torchrl_simmetric.data import dataset as dataset_module

ENV = dict(grid_size=10, num_obstacles=6, min_goal_dist=5, max_steps=30)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "nav2d"
    settings = CollectionSettings(
        env_kwargs=ENV, num_transitions=20_000, epsilon=0.5, num_envs=64, frames_per_batch=2048
    )
    collect_dataset(out, settings, seed=0, progress=False)
    return out


@pytest.mark.slow
def test_folder_records_env_and_collection(small_dataset):
    meta = json.loads((small_dataset / "meta.json").read_text())
    assert meta["num_transitions"] == 20_000
    assert meta["env"]["kwargs"] == {**ENV, "obstacle_diameter": 1, "layout": "random"}
    assert meta["collection"]["epsilon"] == 0.5 and meta["collection"]["seed"] == 0
    env = make_dataset_env(small_dataset, batch_size=(2,), seed=0)
    assert env.grid_size == 10 and env.max_steps == 30
    assert not any(p.name.startswith(".") for p in small_dataset.parent.iterdir())


def test_loaded_buffer_is_memory_mapped_and_decodes_to_paper_tensors(small_dataset):
    rb = load_dataset(small_dataset, batch_size=256)
    assert len(rb) == 20_000
    assert isinstance(rb.storage._storage.get("action"), MemoryMappedTensor)
    batch = rb.sample()
    assert batch["observation"].shape == (256, 3, 10, 10) and batch["observation"].dtype == torch.float32
    assert batch["next", "observation"].shape == (256, 3, 10, 10)
    assert batch["action"].dtype == torch.int64 and batch["next", "reward"].dtype == torch.float32
    for key in ("observation", ("next", "observation")):
        assert (batch[key][:, 2] == -1).all(), "the goal channel is masked"
        assert set(batch[key].unique().tolist()) <= {-1.0, 1.0}
    # The agent channel sits at the stored cells.
    rows = torch.arange(256)
    agent, nxt = batch["achieved_goal"], batch["next", "achieved_goal"]
    assert (batch["observation"][rows, 1, agent[:, 0], agent[:, 1]] == 1).all()
    assert (batch["next", "observation"][rows, 1, nxt[:, 0], nxt[:, 1]] == 1).all()
    assert ((batch["observation"][:, 1] > 0).flatten(1).sum(-1) == 1).all()


def test_transitions_obey_the_dynamics_and_the_expert_mix(small_dataset):
    rb = load_dataset(small_dataset)
    data = rb[torch.arange(3000)]
    optimal = 0
    for i in range(3000):
        obstacles = data["observation"][i, 0].numpy() > 0
        agent = tuple(data["achieved_goal"][i].tolist())
        goal = tuple(data["desired_goal"][i].tolist())
        action = int(data["action"][i])
        nxt = python_move(obstacles, agent, action)
        assert nxt == tuple(data["next", "achieved_goal"][i].tolist())
        reached = nxt == goal
        assert float(data["next", "reward"][i]) == (0.0 if reached else -1.0)
        assert bool(data["next", "terminated"][i]) == reached
        dist = python_bfs(obstacles, goal)
        optimal += int(dist[nxt] == dist[agent] - 1)
    # epsilon = 0.5: half expert steps (always optimal) plus random steps that happen to be
    # optimal (1 to 2 of the 4 directions), so the optimal share lies well inside (0.55, 0.8).
    share = optimal / 3000
    assert 0.55 < share < 0.8, share


def test_episodes_are_consistent(small_dataset):
    rb = load_dataset(small_dataset)
    data = rb[torch.arange(20_000)]
    episode = data["episode"]
    # Within an episode the obstacles and the goal never change, and consecutive stored
    # transitions of one world chain up (next cell of one = cell of the next).
    for e in episode.unique()[:200].tolist():
        idx = torch.nonzero(episode == e).flatten()
        obs = data["observation"][idx, 0]
        assert (obs == obs[0]).all()
        assert (data["desired_goal"][idx] == data["desired_goal"][idx[0]]).all()
        chain = data["next", "achieved_goal"][idx[:-1]] == data["achieved_goal"][idx[1:]]
        assert chain.all()
        # Only the last transition of an episode can be done.
        assert not data["next", "done"][idx[:-1]].any()


def test_bytes_per_transition(small_dataset):
    total = sum(p.stat().st_size for p in small_dataset.rglob("*") if p.is_file())
    assert total / 20_000 < 100


def test_missing_foreign_and_truncated_folders_are_refused(small_dataset, tmp_path):
    with pytest.raises(DatasetError, match="no dataset at .*recipes/collect.py"):
        load_dataset(tmp_path / "nope")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "data.csv").write_text("a,b\n")
    with pytest.raises(DatasetError, match="not a torchrl-simmetric dataset"):
        load_dataset(foreign)
    (foreign / "meta.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(DatasetError, match="lacks format"):
        load_dataset(foreign)
    # Truncate a copy of one memmap file.
    broken = tmp_path / "broken"
    shutil.copytree(small_dataset, broken)
    target = broken / "transitions" / "action.memmap"
    with open(target, "r+b") as f:
        f.truncate(os.path.getsize(target) // 2)
    with pytest.raises(DatasetError, match="truncated|corrupt"):
        load_dataset(broken)
    incomplete = tmp_path / "incomplete"
    shutil.copytree(small_dataset, incomplete)
    shutil.rmtree(incomplete / "episodes")
    with pytest.raises(DatasetError, match="episodes is missing"):
        load_dataset(incomplete)


def test_interrupted_collection_leaves_nothing_loadable(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = dataset_module.Nav2DCodec.transition_record

    def interrupt_on_second_batch(self, frames, episode):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return original(self, frames, episode)

    monkeypatch.setattr(dataset_module.Nav2DCodec, "transition_record", interrupt_on_second_batch)
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        settings = CollectionSettings(env_kwargs=ENV, num_transitions=8192, num_envs=64, frames_per_batch=1024)
        collect_dataset(out, settings, progress=False)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_collection_arguments(tmp_path, small_dataset):
    with pytest.raises(FileExistsError, match="overwrite"):
        collect_dataset(small_dataset, CollectionSettings(env_kwargs=ENV, num_transitions=10), progress=False)
    with pytest.raises(ValueError, match="epsilon must lie in"):
        collect_dataset(
            tmp_path / "x", CollectionSettings(env_kwargs=ENV, num_transitions=10, epsilon=1.5), progress=False
        )
    with pytest.raises(ValueError, match="num_transitions must be a positive integer"):
        collect_dataset(tmp_path / "y", CollectionSettings(env_kwargs=ENV, num_transitions=0), progress=False)
    with pytest.raises(ValueError, match="no dataset codec for env 'cartpole'"):
        collect_dataset(tmp_path / "z", CollectionSettings(env_name="cartpole", num_transitions=10), progress=False)
    assert list(tmp_path.iterdir()) == []


def test_same_seed_same_dataset(tmp_path):
    settings = CollectionSettings(env_kwargs=ENV, num_transitions=3000, num_envs=32, frames_per_batch=512)
    a = load_dataset(collect_dataset(tmp_path / "a", settings, seed=5, progress=False))
    b = load_dataset(collect_dataset(tmp_path / "b", settings, seed=5, progress=False))
    ta, tb = a[torch.arange(3000)], b[torch.arange(3000)]
    assert (ta == tb).all()


def test_round_trip_observations_identical_to_what_the_env_produced(tmp_path):
    """Replay the stored actions in a fresh env with the collection's seed: every stored
    observation must be exactly the env's, with the goal channel masked."""
    num_envs, steps, batches = 16, 8, 4
    settings = CollectionSettings(
        env_kwargs=ENV, num_transitions=num_envs * steps * batches, num_envs=num_envs, frames_per_batch=num_envs * steps
    )
    out = collect_dataset(tmp_path / "rt", settings, seed=3, progress=False)
    data = load_dataset(out)[torch.arange(num_envs * steps * batches)]
    data = data.reshape(batches, num_envs, steps)  # collector batches are [envs, time], flattened
    env = make_dataset_env(out, batch_size=(num_envs,), seed=3)
    td = env.reset()
    for b in range(batches):
        for t in range(steps):
            stored = data[b, :, t]
            td.set("action", stored["action"])
            step, td = env.step_and_maybe_reset(td)
            for key in ("observation", ("next", "observation")):
                produced = step[key].clone()
                assert ((produced[:, 2] > 0).flatten(1).sum(-1) == 1).all()  # the env shows the goal
                produced[:, 2] = -1.0  # the dataset masks it
                assert torch.equal(produced, stored[key]), (b, t, key)
            assert torch.equal(step["next", "reward"], stored["next", "reward"])
            assert torch.equal(step["next", "done"], stored["next", "done"])
            assert torch.equal(step["desired_goal"], stored["desired_goal"])


# ---- overwrite: never delete what this library did not write --------------------------------

TINY = CollectionSettings(env_kwargs=ENV, num_transitions=256, num_envs=16, frames_per_batch=256)


def _snapshot(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_overwrite_refuses_a_folder_of_someone_elses_files(tmp_path):
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("my notes")
    with pytest.raises(FileExistsError, match="did not write .*todo.txt"):
        collect_dataset(notes, TINY, overwrite=True, progress=False)
    assert _snapshot(notes) == {"todo.txt": b"my notes"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes"]  # no partial sibling either


def test_overwrite_refuses_the_working_directory_and_its_ancestors(tmp_path, monkeypatch):
    work = tmp_path / "checkout" / "sub"
    work.mkdir(parents=True)
    (work / "keep.py").write_text("x = 1")
    monkeypatch.chdir(work)
    for out in (".", "..", str(work), str(tmp_path)):
        with pytest.raises(FileExistsError, match="working directory or one of its ancestors"):
            collect_dataset(out, TINY, overwrite=True, progress=False)
    assert (work / "keep.py").read_text() == "x = 1"
    assert sorted(p.name for p in work.iterdir()) == ["keep.py"]


def test_overwrite_refuses_a_file_and_another_kind_of_output(tmp_path):
    from torchrl_simmetric.folders import write_marker

    file = tmp_path / "file"
    file.write_text("not a folder")
    with pytest.raises(FileExistsError, match="is a file"):
        collect_dataset(file, TINY, overwrite=True, progress=False)
    run = tmp_path / "run"
    write_marker(run, "pretrain", format_version=1)
    (run / "summary.json").write_text("{}")
    with pytest.raises(FileExistsError, match="holds a torchrl-simmetric pretrain, not a dataset"):
        collect_dataset(run, TINY, overwrite=True, progress=False)
    assert (run / "summary.json").read_text() == "{}"


def test_overwrite_replaces_our_own_dataset_and_an_empty_folder(tmp_path):
    out = tmp_path / "ds"
    collect_dataset(out, TINY, seed=0, progress=False)
    first = _snapshot(out)
    assert ".torchrl_simmetric.json" in first
    collect_dataset(out, TINY, seed=1, overwrite=True, progress=False)
    second = _snapshot(out)
    assert second["transitions/action.memmap"] != first["transitions/action.memmap"]  # the new seed's data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # nothing left aside
    empty = tmp_path / "empty"
    empty.mkdir()
    load_dataset(collect_dataset(empty, TINY, progress=False))  # an empty folder is free to write, overwrite or not


def test_a_failed_overwrite_leaves_the_old_dataset_intact(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    collect_dataset(out, TINY, seed=0, progress=False)
    before = _snapshot(out)
    original = dataset_module.Nav2DCodec.transition_record

    def fail(self, frames, episode):
        raise RuntimeError("disk full")

    monkeypatch.setattr(dataset_module.Nav2DCodec, "transition_record", fail)
    with pytest.raises(RuntimeError, match="disk full"):
        collect_dataset(out, TINY, seed=1, overwrite=True, progress=False)
    monkeypatch.setattr(dataset_module.Nav2DCodec, "transition_record", original)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    load_dataset(out)


def test_a_replacement_killed_between_its_renames_is_finished_by_the_next_collection(tmp_path):
    out = tmp_path / "ds"
    collect_dataset(out, TINY, seed=0, progress=False)
    before = _snapshot(out)
    # killed after the old folder was moved aside and before the new one was moved in:
    out.rename(tmp_path / ".ds.replaced-12345")
    with pytest.raises(FileExistsError, match="already exists: pass overwrite=True"):
        collect_dataset(out, TINY, seed=1, progress=False)  # the old dataset is back, so it is refused
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    # killed after the new folder was moved in, before the old one was deleted: the old copy goes
    shutil.copytree(out, tmp_path / ".ds.replaced-12346")
    collect_dataset(out, TINY, seed=1, overwrite=True, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    assert _snapshot(out)["transitions/action.memmap"] != before["transitions/action.memmap"]
    # an aside beside a folder this library did not write is kept (it may be the only copy)
    out.rename(tmp_path / ".ds.replaced-12347")
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        collect_dataset(out, TINY, seed=1, overwrite=True, progress=False)
    assert (tmp_path / ".ds.replaced-12347" / ".torchrl_simmetric.json").exists()


def test_a_dataset_without_a_marker_from_an_older_version_may_still_be_replaced(tmp_path):
    out = tmp_path / "ds"
    collect_dataset(out, TINY, progress=False)
    (out / ".torchrl_simmetric.json").unlink()  # as written before folder markers
    collect_dataset(out, TINY, seed=2, overwrite=True, progress=False)
    assert (out / ".torchrl_simmetric.json").exists()


@pytest.mark.parametrize(
    "key, value, phrase",
    [
        ("action", 9, "actions outside [0, 4)"),
        ("achieved_goal", 40, "achieved_goal cells off the 10x10 grid"),
        ("episode", 10**6, "outside the episode table"),
    ],
)
@pytest.mark.parametrize("where", ["start", "end", "middle"])
def test_load_dataset_checks_the_records(tmp_path, small_dataset, key, value, phrase, where):
    broken = tmp_path / "broken"
    shutil.copytree(small_dataset, broken)
    td = load_dataset(broken, check="none").storage._storage  # the memory-mapped records, writable
    n = td.batch_size[0]
    index = {"start": 3, "end": n - 2, "middle": n // 2}[where]
    td[key][index] = value  # written through to the file
    check = "full" if where == "middle" else "sample"
    with pytest.raises(DatasetError, match=re.escape(phrase)):
        load_dataset(broken, check=check)
    load_dataset(broken, check="none")  # unchecked: opens
    load_dataset(small_dataset, check="full")  # the intact dataset passes


@pytest.mark.parametrize("swap", ["within", "past_done"])
def test_load_dataset_refuses_records_out_of_step_order(tmp_path, small_dataset, swap):
    broken = tmp_path / "broken"
    shutil.copytree(small_dataset, broken)
    td = load_dataset(broken, check="none").storage._storage
    episode = td["episode"].long()
    done = td["next", "done"].reshape(-1)
    moves = (td["next", "achieved_goal"] != td["achieved_goal"]).any(-1)
    same = episode[1:] == episode[:-1]
    if swap == "within":  # two records of one episode, both moving the agent, in the wrong order
        i = int(torch.nonzero(same & moves[:-1] & moves[1:] & ~done[:-1])[0])
        phrase = "jumps between records"
    else:  # a done record moved before the record that precedes it
        i = int(torch.nonzero(same & done[1:])[0])
        phrase = "goes on after its done record"
    first, second = td[i].clone(), td[i + 1].clone()
    td[i], td[i + 1] = second, first
    with pytest.raises(DatasetError, match=phrase):
        load_dataset(broken, check="full")
    load_dataset(small_dataset, check="full")
