"""Offline expert datasets: collection with a TorchRL collector, on-disk format, loading.

A dataset folder holds::

    meta.json         format tag, env name and constructor arguments, collection config,
                      sizes; written last, so its presence marks a complete dataset
    .torchrl_simmetric.json  the folder marker (kind "dataset"): ``overwrite`` replaces only
                      folders that carry it (:mod:`torchrl_simmetric.folders`)
    config.yaml       the resolved config of the recipe run that wrote it (recipes only)
    transitions/      a memory-mapped TensorDict, one compact record per transition
    episodes/         a memory-mapped TensorDict, one record per episode (e.g. obstacle map)

It is written into a temporary sibling folder and swapped into place at the end, so an
interrupted collection never leaves a folder that :func:`load_dataset` would accept, and a
replaced dataset stays intact until its successor is complete.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, ReplayBuffer, TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import EGreedyModule
from tqdm.auto import tqdm

from torchrl_simmetric.data.nav2d_codec import Nav2DCodec
from torchrl_simmetric.data.point_mass_codec import PointMassCodec
from torchrl_simmetric.folders import check_replaceable, recover_replaced, replace_folder, write_marker
from torchrl_simmetric.utils import atomic_write_json

__all__ = [
    "RECORD_CHECKS",
    "CollectionSettings",
    "DatasetError",
    "ExpertPolicy",
    "collect_dataset",
    "load_dataset",
    "load_dataset_meta",
    "make_dataset_env",
    "make_expert_policy",
    "CODECS",
]

FORMAT = "torchrl_simmetric.dataset"
VERSION = 1
META_FILE = "meta.json"
MARKER_KIND = "dataset"  # the folder marker's kind (torchrl_simmetric.folders)
#: What a dataset folder holds (besides its marker): overwrite=true refuses a folder with more.
DATASET_ENTRIES = {META_FILE, "config.yaml", "transitions", "episodes"}

#: Env name -> codec class; an env with a codec can be collected and loaded.
CODECS = {"nav2d": Nav2DCodec, "point_mass": PointMassCodec}


class DatasetError(RuntimeError):
    """A dataset folder is missing, incomplete, corrupt or not a dataset."""


class ExpertPolicy(TensorDictModuleBase):
    """Writes ``env.expert_action(td)`` into ``"action"``: the env's shortest-path expert as a
    TensorDict module, for collectors."""

    def __init__(self, env):
        super().__init__()
        self.in_keys = ["observation", "achieved_goal", "desired_goal"]
        self.out_keys = ["action"]
        self._env = [env]  # a list, so that the env is not registered as a submodule

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self._env[0].expert_action(tensordict))
        return tensordict


def make_expert_policy(env, epsilon: float) -> TensorDictSequential:
    """Epsilon-greedy expert (paper Sec. 5.2): with probability ``epsilon`` a uniform random
    action (TorchRL's :class:`~torchrl.modules.EGreedyModule`), else a shortest-path step."""
    if not 0.0 <= float(epsilon) <= 1.0:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon!r}.")
    eps = float(epsilon)
    # On the env's device: otherwise a collector on that device acts with a copy of the policy,
    # whose expert would ask a stale copy of the env.
    greedy = EGreedyModule(env.action_spec, eps_init=eps, eps_end=eps, annealing_num_steps=1, device=env.device)
    return TensorDictSequential(ExpertPolicy(env), greedy)


def _codec(env_name: str, env_kwargs: dict):
    try:
        return CODECS[env_name](env_kwargs)
    except KeyError:
        raise ValueError(f"no dataset codec for env {env_name!r}: choose one of {sorted(CODECS)}.") from None


@dataclass(kw_only=True)
class CollectionSettings:
    """What :func:`collect_dataset` collects (checked there, when it collects).

    Examples:
        >>> CollectionSettings(env_kwargs={"grid_size": 8}, num_transitions=4096).epsilon
        0.5
    """

    env_name: str = "nav2d"  # a key of CODECS: nav2d | point_mass
    env_kwargs: dict = field(default_factory=dict)  # env constructor arguments (grid_size, num_obstacles, ...)
    num_transitions: int = 1_000_000  # paper: 1,000,000 interactions
    epsilon: float = 0.5  # probability of a uniform random action (paper A.1: 0.5 Nav2D, 0.2 point mass)
    num_envs: int = 1024  # worlds stepped at once by the batched env
    frames_per_batch: int = 32_768  # transitions per collector batch (bounds the memory in flight)


def collect_dataset(
    out_dir: str | os.PathLike,
    settings: CollectionSettings | None = None,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    overwrite: bool = False,
    progress: bool = True,
    config: Mapping | None = None,
) -> Path:
    """Collect ``settings.num_transitions`` epsilon-greedy expert transitions into a dataset folder.

    The env runs ``settings.num_envs`` worlds in one batch under a TorchRL
    :class:`~torchrl.collectors.Collector`; each collector batch is encoded compactly
    (see :class:`~torchrl_simmetric.data.nav2d_codec.Nav2DCodec`) and appended to a TorchRL
    replay buffer backed by a :class:`~torchrl.data.LazyMemmapStorage` in the dataset folder.

    Args:
        out_dir: the dataset folder to create.
        settings: what to collect (:class:`CollectionSettings`; its defaults when ``None``).

    Keyword Args:
        seed: seeds the env and torch's global RNG (used by the epsilon-greedy module).
        device: where the env runs.
        overwrite: replace the dataset at ``out_dir`` (only a dataset this library wrote, or an
            empty folder; never the working directory: :mod:`torchrl_simmetric.folders`).
        progress: show a progress bar.
        config: the run config that asked for the data (a recipe's resolved config), recorded
            in ``meta.json`` and as ``config.yaml``; the collection settings when ``None``.

    Returns:
        The dataset folder.
    """
    s = settings if settings is not None else CollectionSettings()
    out_dir = _check_collection(s, Path(out_dir), overwrite)
    env_name, env_kwargs, num_transitions = s.env_name, dict(s.env_kwargs), s.num_transitions
    codec = _codec(env_name, env_kwargs)
    num_envs = min(s.num_envs, num_transitions)
    # A dataset smaller than one collector batch takes one batch of just enough steps (every env
    # contributes, and none is stepped for frames that would be thrown away).
    if num_transitions < s.frames_per_batch:
        steps_per_batch = -(-num_transitions // num_envs)
    else:
        steps_per_batch = max(1, s.frames_per_batch // num_envs)
    frames_per_batch = steps_per_batch * num_envs
    torch.manual_seed(seed)
    env = codec.make_env(batch_size=(num_envs,), device=device, seed=seed)
    policy = make_expert_policy(env, s.epsilon)
    record = {
        "env_name": env_name,
        "num_transitions": num_transitions,
        "epsilon": float(s.epsilon),
        "num_envs": num_envs,
        "frames_per_batch": frames_per_batch,
        "seed": seed,
        "goal_masked": True,
    }
    collection = dict(config) if config is not None else record
    # Serialised before collecting, so that a config YAML cannot hold fails before the work.
    config_yaml = None if config is None else yaml.safe_dump(dict(config), sort_keys=False)

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp_dir, ignore_errors=True)
    tmp_dir.mkdir()
    started = time.perf_counter()
    try:
        keys, episodes = _collect_into(tmp_dir, env, policy, codec, num_transitions, frames_per_batch, device, progress)
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "env": {"name": env_name, "kwargs": {**env.constructor_kwargs}},
            "collection": collection,
            "num_transitions": num_transitions,
            "num_episodes": episodes,
            "bytes_on_disk": _folder_bytes(tmp_dir),
            "collection_seconds": round(time.perf_counter() - started, 3),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "transition_keys": keys,
        }
        if config_yaml is not None:
            (tmp_dir / "config.yaml").write_text(config_yaml)
        write_marker(tmp_dir, MARKER_KIND, format_version=VERSION)
        atomic_write_json(tmp_dir / META_FILE, meta)
        # Checked again: the folder may have changed while the data was collected.
        _check_target(out_dir, overwrite)
        replace_folder(tmp_dir, out_dir)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    return out_dir


def _check_collection(s: CollectionSettings, out_dir: Path, overwrite: bool) -> Path:
    """The sizes and the target folder (the epsilon and the env name: by the policy and the
    codec); returns the resolved folder to write."""
    n = s.num_transitions
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"num_transitions must be a positive integer, got {n!r}.")
    if s.num_envs < 1 or s.frames_per_batch < 1:
        raise ValueError("num_envs and frames_per_batch must be positive.")
    return _check_target(out_dir, overwrite)


def _check_target(out_dir: Path, overwrite: bool) -> Path:
    """``out_dir`` resolved, if a dataset may be written there: it does not exist or is empty,
    or (``overwrite``) holds a dataset of this library's (:func:`~torchrl_simmetric.folders.check_replaceable`).
    A replacement a crash cut short is finished first (:func:`~torchrl_simmetric.folders.recover_replaced`)."""
    recover_replaced(out_dir)
    if out_dir.exists() and not overwrite and not (out_dir.is_dir() and not any(out_dir.iterdir())):
        raise FileExistsError(
            f"{out_dir} already exists: pass overwrite=True (recipe: overwrite=true) to replace the dataset "
            "there, or choose another out_dir."
        )
    return check_replaceable(out_dir, MARKER_KIND, DATASET_ENTRIES)


def _collect_into(tmp_dir: Path, env, policy, codec, num_transitions: int, frames_per_batch: int, device, progress):
    """Run the collector until ``num_transitions`` compact records are in
    ``tmp_dir/transitions`` (a memory-mapped TorchRL storage) and the episode records in
    ``tmp_dir/episodes``; returns (the records' sorted key names, the number of episodes)."""
    transitions = ReplayBuffer(
        storage=LazyMemmapStorage(num_transitions, scratch_dir=tmp_dir / "transitions"),
        batch_size=1,
    )
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        device=device,
        storing_device="cpu",
        auto_register_policy_transforms=False,
        return_same_td=True,  # each batch is encoded before the next one is collected
    )
    episodes = _EpisodeIndex(codec, env.batch_size[0])
    bar = tqdm(total=num_transitions, unit="tr", desc="collecting", disable=not progress, smoothing=0.1)
    written = 0
    try:
        for batch in collector:
            frames = batch.reshape(-1)[: num_transitions - written]
            transitions.extend(codec.transition_record(frames, episodes.add(frames)))
            written += len(frames)
            bar.update(len(frames))
            if written >= num_transitions:
                break
    finally:
        bar.close()
        collector.shutdown()
    torch.cat(episodes.records).memmap_(tmp_dir / "episodes")
    # The memmap files already hold every record (written through the page cache); only their
    # key list is read here, and the storage is released (returned from here) before the rename.
    keys = transitions.storage._storage.keys(include_nested=True, leaves_only=True)
    return sorted("/".join(k) if isinstance(k, tuple) else k for k in keys), episodes.count


class _EpisodeIndex:
    """Maps the collector's trajectory ids to episode indices in order of appearance, keeping
    each new episode's record (``codec.episode_record``) from its first frame."""

    def __init__(self, codec, num_envs: int):
        self.codec = codec
        self.of_traj = torch.full((num_envs * 4,), -1, dtype=torch.int64)
        self.records: list = []
        self.count = 0

    def add(self, frames) -> torch.Tensor:
        """The episode index of each of ``frames`` (registering the episodes seen first here)."""
        traj = frames.get(("collector", "traj_ids"))
        if int(traj.max()) >= len(self.of_traj):
            grown = torch.full((2 * int(traj.max()) + 1,), -1, dtype=torch.int64)
            grown[: len(self.of_traj)] = self.of_traj
            self.of_traj = grown
        ids, first = _first_occurrences(traj)
        new = self.of_traj[ids] < 0
        if bool(new.any()):
            new_ids = ids[new]
            self.of_traj[new_ids] = torch.arange(self.count, self.count + len(new_ids), dtype=torch.int64)
            self.count += len(new_ids)
            self.records.append(self.codec.episode_record(frames[first[new]]))
        return self.of_traj[traj]


def _first_occurrences(ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unique values of ``ids`` and the position of each one's first occurrence."""
    unique, inverse = torch.unique(ids, return_inverse=True)
    positions = torch.arange(len(ids), dtype=torch.int64)
    first = torch.full((len(unique),), len(ids), dtype=torch.int64)
    first.scatter_reduce_(0, inverse, positions, reduce="amin")
    return unique, first


def _folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def load_dataset_meta(path: str | os.PathLike) -> dict[str, Any]:
    """Read and check a dataset folder's ``meta.json``; raises :class:`DatasetError`."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"no dataset at {path}: collect one with `python recipes/collect.py out_dir={path}`.")
    if not path.is_dir():
        raise DatasetError(f"{path} is a file, not a dataset folder: pass the folder collect.py wrote.")
    meta_path = path / META_FILE
    if not meta_path.exists():
        partial = "an interrupted collection or " if path.name.startswith(".") else ""
        raise DatasetError(
            f"{path} has no {META_FILE}: it is {partial}not a torchrl-simmetric dataset (the "
            "file is written last, when a collection completes). Collect it again with "
            "recipes/collect.py."
        )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{meta_path} is not valid JSON ({err}): the folder is corrupt; collect it again.") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DatasetError(f"{path} is not a torchrl-simmetric dataset ({META_FILE} lacks format={FORMAT!r}).")
    if meta.get("version") != VERSION:
        raise DatasetError(
            f"{path} uses dataset format version {meta.get('version')}, this library reads "
            f"version {VERSION}: collect it again with this version."
        )
    return meta


def _check_memmap_files(folder: Path, what: str) -> None:
    """Compare every memmap file's size with the shape and dtype its TensorDict metadata
    records. Done before opening: mapping a short file read-write would silently extend it."""
    for meta_file in folder.rglob("meta.json"):
        try:
            entries = json.loads(meta_file.read_text())
        except json.JSONDecodeError:
            raise DatasetError(f"{meta_file} is corrupt: collect the dataset again.") from None
        for key, entry in entries.items():
            if not isinstance(entry, dict) or "shape" not in entry or "dtype" not in entry:
                continue
            file = meta_file.parent / f"{key}.memmap"
            itemsize = torch.empty((), dtype=getattr(torch, entry["dtype"].split(".")[-1])).element_size()
            needed = itemsize * int(torch.Size(entry["shape"]).numel())
            size = file.stat().st_size if file.exists() else -1
            if size < needed:
                state = "missing" if size < 0 else f"truncated ({size} of {needed} bytes)"
                raise DatasetError(
                    f"{file} is {state}: the {what} of the dataset at {folder.parent} are "
                    "incomplete; collect the dataset again."
                )


def _load_memmap(path: Path, expected_len: int, what: str) -> TensorDict:
    if not path.is_dir():
        raise DatasetError(f"{path} is missing: the dataset is incomplete; collect it again.")
    _check_memmap_files(path, what)
    try:
        td = TensorDict.load_memmap(path)
    except Exception as err:  # corrupt metadata surfaces in many forms
        raise DatasetError(
            f"cannot read the {what} of the dataset at {path.parent} ({type(err).__name__}: "
            f"{err}): the files are corrupt; collect the dataset again."
        ) from None
    if td.batch_size[:1] != torch.Size([expected_len]):
        raise DatasetError(
            f"the {what} at {path} hold {td.batch_size[:1]} records, {META_FILE} says "
            f"{expected_len}: the dataset is inconsistent; collect it again."
        )
    return td


def load_dataset(
    path: str | os.PathLike,
    *,
    batch_size: int | None = None,
    device: str | torch.device | None = None,
    sampler=None,
    successors: bool = False,
    walk_steps: int = 0,
    walk_groups: int = 1,
    partners=(),
    check: str = "sample",
) -> TensorDictReplayBuffer:
    """Open a dataset folder as a TorchRL replay buffer, without reading it into RAM.

    The transitions stay memory-mapped (a :class:`~torchrl.data.TensorStorage` over the
    folder's files); sampling reads only the sampled records and decodes them into the
    paper's tensors: float32 ``"observation"`` / ``("next", "observation")`` ``[B, 3, H, W]``
    with the goal channel at -1, int64 ``"action"``, float32 ``("next", "reward")``,
    ``("next", "done" | "terminated" | "truncated")``, and the int64 cells
    ``"achieved_goal"``, ``"desired_goal"``, ``("next", "achieved_goal")``.

    Args:
        path: a folder written by :func:`collect_dataset` / ``recipes/collect.py``.

    Keyword Args:
        batch_size: default ``rb.sample()`` size.
        device: where sampled batches are decoded (default CPU).
        sampler: a TorchRL sampler (default :class:`~torchrl.data.replay_buffers.RandomSampler`).
        successors: also render ``("successors", "observation")`` ``[B, A, ...]``, the next
            observation of every action (``RecursiveMetricLoss(targets="successors")``).
        walk_steps: also render ``("walk", "observation")`` ``[B, n, ...]``, a coupled random
            walk of ``n`` steps (``targets="coupled_walk"``), by ``walk_groups`` action
            sequences per batch.
        partners: kinds of partner states to draw per sample (Nav2D: ``"obstacle"``,
            ``"obstacle_near"``, ``"move"``: :data:`~torchrl_simmetric.data.nav2d_codec.PARTNER_KINDS`),
            under ``("partners", kind)`` (``RecursiveMetricLoss(partners=...)``).
        check: how much of the records is checked before use (actions in range, Nav2D cells on
            the grid, episode ids inside the episode table, each episode's records in step
            order): ``"sample"``
            (default: the first, a middle and the last 65,536 records, a few ms), ``"full"``
            (every record, in chunks), ``"none"``. A bad record raises :class:`DatasetError`.

    Examples:
        >>> rb = load_dataset("outputs/datasets/nav2d", batch_size=128)  # doctest: +SKIP
        >>> rb.sample()["observation"].shape                            # doctest: +SKIP
        torch.Size([128, 3, 20, 20])
    """
    path = Path(path)
    meta = load_dataset_meta(path)
    codec = _codec(meta["env"]["name"], meta["env"]["kwargs"])
    transitions = _load_memmap(path / "transitions", meta["num_transitions"], "transitions")
    episodes = _load_memmap(path / "episodes", meta["num_episodes"], "episode records")
    if check not in RECORD_CHECKS:
        raise ValueError(f"check must be one of {', '.join(RECORD_CHECKS)}, got {check!r}.")
    if check != "none":
        _check_records(path, transitions, meta["num_episodes"], codec, full=check == "full")
    rb = TensorDictReplayBuffer(
        storage=TensorStorage(transitions),
        sampler=sampler if sampler is not None else RandomSampler(),
        batch_size=batch_size,
        transform=codec.decoder(
            episodes,
            device=device,
            successors=successors,
            walk_steps=walk_steps,
            walk_groups=walk_groups,
            partners=tuple(partners),
        ),
    )
    rb.meta = meta
    return rb


#: ``load_dataset(check=...)`` values.
RECORD_CHECKS = ("sample", "full", "none")
_CHECK_CHUNK = 65_536


def _check_records(path: Path, transitions: TensorDict, num_episodes: int, codec, *, full: bool) -> None:
    """Refuse records a collection cannot have written (see ``load_dataset(check=...)``)."""
    n = transitions.batch_size[0]
    starts = (
        range(0, n, _CHECK_CHUNK) if full else sorted({0, max(0, n // 2 - _CHECK_CHUNK // 2), max(0, n - _CHECK_CHUNK)})
    )
    num_actions = int(codec.env_class.NUM_ACTIONS)
    grid = getattr(codec, "grid_size", None)
    for start in starts:
        td = transitions[start : start + _CHECK_CHUNK]
        where = f"{path}: records {start}-{start + td.batch_size[0] - 1}"
        action = td.get("action").long()
        if bool(((action < 0) | (action >= num_actions)).any()):
            raise DatasetError(
                f"{where} hold actions outside [0, {num_actions}): the dataset is corrupt; collect it again."
            )
        if grid is not None:
            for key in ("achieved_goal", "desired_goal", ("next", "achieved_goal")):
                cells = td.get(key, None)
                if cells is not None and bool(((cells < 0) | (cells >= grid)).any()):
                    raise DatasetError(
                        f"{where} hold {key} cells off the {grid}x{grid} grid: the dataset is corrupt; "
                        "collect it again."
                    )
        episode = td.get("episode").long()
        if bool(((episode < 0) | (episode >= num_episodes)).any()):
            raise DatasetError(f"{where} point outside the episode table (0-{num_episodes - 1}); collect it again.")
        _check_order(where, td, episode)


def _check_order(where: str, td: TensorDict, episode: torch.Tensor) -> None:
    """Records of one episode are stored in step order: an episode's done record is followed by
    another episode, and each record of an episode starts where the one before it ended."""
    same = episode[1:] == episode[:-1]
    done = td.get(("next", "done"), None)
    if done is not None and bool((same & done.reshape(len(episode))[:-1]).any()):
        i = int(torch.nonzero(same & done.reshape(len(episode))[:-1])[0])
        raise DatasetError(
            f"{where}: episode {int(episode[i])} goes on after its done record (record {i} of the chunk): "
            "records are out of order; collect it again."
        )
    start, end = td.get("achieved_goal", None), td.get(("next", "achieved_goal"), None)
    if start is not None and end is not None:
        jump = same & (end[:-1] != start[1:]).reshape(len(same), -1).any(-1)
        if bool(jump.any()):
            i = int(torch.nonzero(jump)[0])
            raise DatasetError(
                f"{where}: episode {int(episode[i])} jumps between records {i} and {i + 1} of the chunk (one "
                "does not start where the one before it ended): records are out of order; collect it again."
            )


def make_dataset_env(path_or_meta: str | os.PathLike | dict, **kwargs):
    """The env a dataset was collected from (same constructor arguments); ``kwargs`` such as
    ``batch_size``, ``device`` or ``seed`` are passed on."""
    meta = path_or_meta if isinstance(path_or_meta, dict) else load_dataset_meta(path_or_meta)
    return _codec(meta["env"]["name"], meta["env"]["kwargs"]).make_env(**kwargs)
