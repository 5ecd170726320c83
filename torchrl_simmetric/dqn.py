"""Double DQN + hindsight experience replay from TorchRL parts (paper Sec. 5.3, appendix A.3).

The training loop (with atomic checkpoints and resume), the greedy evaluation, and
``run_dqn_her`` behind ``recipes/dqn_her.py``.
"""

from __future__ import annotations

import os
import time
from collections import deque
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage
from torchrl.envs import EnvBase
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss
from torchrl.record.loggers import get_logger

from torchrl_simmetric.config import env_kwargs as kwargs_of
from torchrl_simmetric.config import open_run_dir, resolve_device
from torchrl_simmetric.data.dataset import CODECS
from torchrl_simmetric.data.her import HER_STRATEGIES, GoalReplayBuffer
from torchrl_simmetric.modules import mlp
from torchrl_simmetric.modules.io import ENCODER_KINDS, build_encoder, latent_spread, load_encoder
from torchrl_simmetric.objectives import FusedSoftUpdate
from torchrl_simmetric.training import autocast_context, resolve_autocast
from torchrl_simmetric.utils import atomic_save, atomic_write_json, atomic_write_text

__all__ = ["QNetwork", "make_q_actor", "greedy_success_rate", "rescale_latent", "run_dqn_her", "train_dqn_her"]


class QNetwork(nn.Module):
    """``observation -> Q values [*B, num_actions]``: an encoder and a head with one hidden
    layer of 256 ReLU units (the released code's DQN head).

    The head's input size is ``latent_dim``, by default the encoder's ``latent_dim``
    attribute. With several inputs (``make_q_actor(..., in_keys=[...])``) the encoder is called
    on all of them, in that order.

    ``autocast="bf16"`` runs the encoder (nearly all of the compute) under bf16 autocast; the
    head stays in float32 so that close action values are still told apart. ``"auto"``
    chooses bf16 or float32 for the device of the observations
    (:func:`~torchrl_simmetric.training.resolve_autocast`, once per device type).
    """

    def __init__(
        self,
        encoder: nn.Module,
        num_actions: int,
        hidden: int = 256,
        autocast: str | None = None,
        *,
        latent_dim: int | None = None,
    ):
        super().__init__()
        resolve_autocast(autocast, "cpu")  # an unknown name fails here
        self.encoder = encoder
        self.head = mlp(encoder.latent_dim if latent_dim is None else int(latent_dim), num_actions, hidden)
        self.autocast = autocast
        self._resolved: dict[str, str] = {}  # "auto" resolved per device type

    def _autocast_for(self, device: torch.device) -> str | None:
        if self.autocast != "auto":
            return self.autocast
        if device.type not in self._resolved:
            self._resolved[device.type] = resolve_autocast("auto", device)[0]
        return self._resolved[device.type]

    def forward(self, observation: torch.Tensor, *others: torch.Tensor) -> torch.Tensor:
        with autocast_context(observation.device, self._autocast_for(observation.device)):
            latent = self.encoder(observation, *others)
        return self.head(latent.float())


def make_q_actor(
    env: EnvBase, encoder: nn.Module, hidden: int = 256, autocast: str | None = None, *, in_keys=None
) -> QValueActor:
    """A TorchRL :class:`~torchrl.modules.QValueActor` (greedy action, action values) on
    ``encoder``, for any TorchRL env with one discrete action.

    The number of actions and the action encoding come from the env's action spec
    (``env.action_spec_unbatched``): a ``Categorical`` spec gives int64 index actions (this
    project's envs), a ``OneHot`` spec one-hot actions (a ``GymEnv``'s default), so the actor's
    ``spec`` is the env's and its actions can be stepped as they are. The action is written
    under ``env.action_key``.

    Args:
        env: a TorchRL env (``EnvBase``) with a ``Categorical`` or ``OneHot`` action spec.
        encoder: ``observation [*B, ...] -> latent [*B, D]``; ``D`` is its ``latent_dim``
            attribute, or, without one, found by calling it once on the zero observation of
            ``env.observation_spec``.
        hidden: width of the Q head's hidden layer.
        autocast: the encoder's precision (see :class:`QNetwork`).

    Keyword Args:
        in_keys: the observation entries the encoder reads (default ``["observation"]``);
            with several, the encoder is called on all of them, in that order.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl_simmetric.modules import MLPEncoder
        >>> env = GymEnv("CartPole-v1")
        >>> actor = make_q_actor(env, MLPEncoder(4))
        >>> bool(env.action_spec.is_in(actor(env.reset())["action"]))  # one-hot, as a GymEnv's spec
        True
    """
    from torchrl.data import Binary, Categorical, MultiCategorical, MultiOneHot, OneHot

    in_keys = ["observation"] if in_keys is None else list(in_keys)
    if not in_keys:
        raise ValueError("in_keys must name at least one observation entry, e.g. ['observation'].")
    spec = env.action_spec_unbatched
    if isinstance(spec, (MultiCategorical, MultiOneHot, Binary)) or not isinstance(spec, (Categorical, OneHot)):
        raise ValueError(
            f"make_q_actor needs an env with one discrete action (a Categorical or OneHot action spec), got a "
            f"{type(spec).__name__} of shape {list(spec.shape)}: discretise a continuous action with "
            "torchrl.envs.transforms.ActionDiscretizer, or combine several sub-actions into one joint action."
        )
    latent_dim = getattr(encoder, "latent_dim", None)
    if latent_dim is None:  # probe the encoder once on the spec's zero observation
        observation_spec = env.observation_spec_unbatched
        missing = [key for key in in_keys if key not in observation_spec.keys(True)]
        if missing:
            raise KeyError(f"the env's observation spec has no {missing}: pass in_keys= its observation entries.")
        training = encoder.training
        encoder.eval()
        with torch.no_grad():
            latent_dim = int(encoder(*(observation_spec[key].zero().unsqueeze(0) for key in in_keys)).shape[-1])
        encoder.train(training)
    return QValueActor(
        QNetwork(encoder, int(spec.space.n), hidden, autocast=autocast, latent_dim=latent_dim),
        in_keys=in_keys,
        spec=spec,
        action_key=env.action_key,
    )


@torch.no_grad()
def rescale_latent(encoder: nn.Module, observation: torch.Tensor, target_std: float = 1.0) -> float:
    """Scale a CoordConv encoder's output by one positive factor so that its latents vary
    across ``observation`` (a batch) with a mean per-dimension standard deviation of
    ``target_std``; returns the factor.

    The encoder's ``scale_output_`` multiplies its last layer's weight and bias by the factor
    (for the CoordConv encoder ReLU and max pooling commute with a positive scale), so the
    latent is exactly ``factor * encoder(x)``: distances
    between latents keep their ratios (a metric encoder stays the same metric, up to scale),
    only their size changes. A pretrained encoder whose latents barely vary (phi trained with
    ``base_scale=batch_mean`` has mean pairwise distances ~0.5 summed over 196 dimensions)
    otherwise hands the fresh Q head inputs that look constant.
    """
    if not hasattr(encoder, "scale_output_"):
        raise ValueError(
            "rescale_latent needs an encoder with an exact scale_output_ (CoordConvEncoder, MLPEncoder), got "
            f"{type(encoder).__name__}."
        )
    spread = latent_spread(encoder, observation)
    if not spread > 0:
        raise ValueError("the encoder's latents do not vary over these observations: nothing to rescale.")
    factor = float(target_std) / spread
    encoder.scale_output_(factor)
    return factor


@torch.no_grad()
def greedy_success_rate(actor: QValueActor, env: EnvBase, seed: int) -> float:
    """Share of the env's worlds whose first episode, played greedily, reaches the goal.
    The env is reseeded, so the same worlds are evaluated every time."""
    env.set_seed(seed)
    td = env.reset()
    finished = torch.zeros(env.batch_size, dtype=torch.bool, device=env.device)
    success = torch.zeros_like(finished)
    for _ in range(env.max_steps):
        td = env.step(actor(td))["next"]
        terminated = td.get("terminated").squeeze(-1)
        success |= terminated & ~finished
        finished |= td.get("done").squeeze(-1)
        if bool(finished.all()):
            break
    return float(success.float().mean())


#: Minibatches drawn from the buffer per call (see ``next_minibatch`` in :func:`train_dqn_her`).
DRAW_AHEAD = 16


class _Stopwatch:
    """Accumulates seconds per name into ``timings``; does nothing when it is None. A name
    timed inside another (the network's forward inside ``loss``) is also added to
    ``"<outer>/<name>"``."""

    def __init__(self, timings: dict | None):
        self.timings, self._t0, self._open = timings, {}, []

    def start(self, name: str) -> None:
        if self.timings is not None:
            self._t0[name] = time.perf_counter()
            self._open.append(name)

    def stop(self, name: str) -> None:
        if self.timings is not None:
            seconds = time.perf_counter() - self._t0.pop(name)
            self._open.remove(name)
            self.timings[name] = self.timings.get(name, 0.0) + seconds
            if self._open:
                inner = f"{self._open[-1]}/{name}"
                self.timings[inner] = self.timings.get(inner, 0.0) + seconds

    @contextmanager
    def __call__(self, name: str):
        self.start(name)
        try:
            yield
        finally:
            self.stop(name)


def train_dqn_her(
    encoder: nn.Module,
    *,
    env_kwargs: dict,
    env_name: str = "nav2d",
    total_steps: int,
    num_envs: int = 1,
    steps_per_batch: int = 1,
    updates_per_step: float = 1.0,
    batch_size: int = 32,
    lr: float = 1e-4,
    gamma: float = 0.99,
    tau: float = 0.005,
    eps_init: float = 0.9,
    eps_end: float = 0.2,
    eps_steps: int = 10_000,
    capacity: int = 1_000_000,
    strategy: str = "final",
    her_ratio: float = 0.8,
    warmup_steps: int = 256,
    eval_every: int = 1000,
    eval_episodes: int = 50,
    seed: int = 0,
    device: str | torch.device = "cpu",
    log=None,
    autocast: str | None = None,
    timings: dict | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    resume: bool = False,
) -> dict:
    """Train double DQN with HER on Nav2D or the point mass (``env_name``); returns the training
    history and final figures.

    With ``checkpoint_path``, the whole learning state (Q-network and its target, optimiser,
    epsilon, the replay buffer's episodes, counters, history, RNG) is saved atomically at every
    evaluation and at the end. ``resume=True`` loads it and continues to ``total_steps``: the
    networks, buffer and schedule pick up where they were; the envs start fresh episodes (the
    episodes running at the checkpoint are dropped, and the env stream is reseeded from the
    step count), so a resumed run is a faithful continuation, not a bit-identical replay.

    ``autocast`` is the Q-network's encoder precision: "auto" (bf16 where ``device`` runs it
    natively, float32 elsewhere: :func:`~torchrl_simmetric.training.resolve_autocast`), "bf16",
    or "none" / None (float32).

    With a ``timings`` dict, seconds are accumulated into it per part of the loop (for
    ``benchmarks/bench_dqn.py``): ``collect`` (env steps + acting), ``buffer_write``,
    ``sample`` (relabelling + rendering), ``loss`` (DQNLoss forward), ``backward``,
    ``optimizer``, ``target_update``, ``evaluation``, ``bookkeeping`` (episode statistics),
    ``total``, and ``network_forward``: the Q-network's forward passes wherever they run,
    also split by the part they ran in (``"collect/network_forward"``,
    ``"loss/network_forward"``, ``"evaluation/network_forward"``). ``timings["warmup"]`` holds the same
    figures as they stood when the first update was due (after the warm-up steps, which
    only collect), plus ``env_steps``.
    """
    device = torch.device(device)
    autocast = resolve_autocast(autocast, device)[0]  # "auto": bf16 only where the device runs it natively
    torch.manual_seed(seed)
    checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
    state = None
    if resume and checkpoint_path is not None and checkpoint_path.exists():
        # On the CPU: the RNG states must stay CPU tensors; load_state_dict moves the rest.
        state = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
    start = 0 if state is None else int(state["steps"])
    # A resumed run draws new episodes: reseed the env stream from the step count.
    env_seed = seed if start == 0 else seed + 1_000_000 + start
    codec = CODECS[env_name](env_kwargs)
    env = codec.make_env(batch_size=(num_envs,), seed=env_seed, device=device)
    eval_env = codec.make_env(batch_size=(eval_episodes,), seed=seed + 10_000, device=device)
    actor = make_q_actor(env, encoder, autocast=autocast).to(device)
    # On the env's device: a policy with a buffer elsewhere makes the collector act with a copy
    # of it, whose epsilon the schedule below would never reach.
    exploration = EGreedyModule(
        env.action_spec, eps_init=eps_init, eps_end=eps_end, annealing_num_steps=eps_steps, device=device
    )
    policy = TensorDictSequential(actor, exploration)
    rb = GoalReplayBuffer(
        LazyTensorStorage(capacity),
        env_name=env_name,
        env_kwargs=env.constructor_kwargs,
        strategy=strategy,
        her_ratio=her_ratio,
        device=device,
    )
    loss = DQNLoss(
        actor, loss_function="smooth_l1", delay_value=True, double_dqn=True, action_space=env.action_spec_unbatched
    )
    loss.make_value_estimator(gamma=gamma)
    updater = FusedSoftUpdate(loss, tau=tau)  # TorchRL's SoftUpdate in one fused kernel call
    # Fused Adam: one pass over all parameters instead of a Python loop per tensor.
    optim = torch.optim.Adam(loss.parameters(), lr=lr, fused=True)

    recent = deque(maxlen=100)  # success of the last 100 training episodes
    returns = deque(maxlen=100)
    history = []
    steps, updates_due, last_eval, elapsed = 0, 0.0, 0, 0.0
    last_loss = float("nan")
    if state is not None:
        actor.load_state_dict(state["actor"])
        loss.load_state_dict(state["loss"])
        exploration.load_state_dict(state["exploration"])
        optim.load_state_dict(state["optimizer"])
        rb.load_state_dict(state["buffer"])
        recent.extend(state["recent"])
        returns.extend(state["returns"])
        history = list(state["history"])
        steps, updates_due, last_eval = state["steps"], state["updates_due"], state["last_eval"]
        elapsed, last_loss = state["wall_s"], state["last_loss"]
        torch.set_rng_state(state["torch_rng"])
        if state.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])

    def save_checkpoint():
        if checkpoint_path is None:
            return
        atomic_save(
            {
                "steps": steps,
                "updates_due": updates_due,
                "last_eval": last_eval,
                "last_loss": last_loss,
                "wall_s": elapsed + time.perf_counter() - started,
                "recent": list(recent),
                "returns": list(returns),
                "history": history,
                "actor": actor.state_dict(),
                "loss": loss.state_dict(),
                "exploration": exploration.state_dict(),
                "optimizer": optim.state_dict(),
                "buffer": rb.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            },
            checkpoint_path,
        )

    collector = Collector(
        env,
        policy,
        frames_per_batch=num_envs * steps_per_batch,
        total_frames=max(total_steps - steps, 1),
        device=device,
        auto_register_policy_transforms=False,
        # The buffer numbers the episodes itself; tracking ids costs ~0.3 ms per batch of 1 env.
        track_traj_ids=False,
    )

    clock = _Stopwatch(timings)
    if timings is not None:
        qnet = actor.module[0].module  # the QNetwork inside QValueActor's TensorDictModule
        qnet.register_forward_pre_hook(lambda *_: clock.start("network_forward"))
        qnet.register_forward_hook(lambda *_: clock.stop("network_forward"))

    # Minibatches are drawn several at a time (one buffer call pays the relabelling and
    # rendering once) and kept until the buffer changes. The buffer only changes when an episode
    # ends and is written whole, so a minibatch drawn ahead is distributed exactly like one drawn
    # at its update; the ones left when an episode is written are dropped.
    drawn_ahead: list = []

    def next_minibatch():
        if not drawn_ahead:
            with clock("sample"):
                drawn = rb.sample(DRAW_AHEAD * batch_size)
                # Shuffled: TorchRL relabels the leading her_ratio share of the rows.
                drawn = drawn[torch.randperm(drawn.shape[0], device=drawn.device)]
            drawn_ahead.extend(drawn.split(batch_size))
        return drawn_ahead.pop()

    def update(batch):
        with clock("loss"):
            out = loss(batch)
        optim.zero_grad(set_to_none=True)
        with clock("backward"):
            out["loss"].backward()
        with clock("optimizer"):
            optim.step()
        with clock("target_update"):
            updater.step()
        return out["loss"].detach()

    running_return = torch.zeros(num_envs)
    started = time.perf_counter()
    batches = iter(collector if steps < total_steps else ())
    while True:
        with clock("collect"):
            batch = next(batches, None)
        if batch is None:
            break
        frames = batch.numel()
        steps += frames
        exploration.step(frames)
        with clock("buffer_write"):
            if rb.extend_episodes(batch):
                drawn_ahead.clear()
        with clock("bookkeeping"):
            done = batch.get(("next", "done")).reshape(num_envs, -1).cpu()
            reward = batch.get(("next", "reward")).reshape(num_envs, -1).cpu()
            if not bool(done.any()):  # the common case: only the returns of running episodes grow
                running_return += reward.sum(1)
            else:
                recent.extend(batch.get(("next", "terminated")).reshape(num_envs, -1)[done.to(device)].tolist())
                for t in range(done.shape[1]):
                    running_return += reward[:, t]
                    returns.extend(running_return[done[:, t]].tolist())
                    running_return[done[:, t]] = 0.0
        if len(rb) >= warmup_steps:
            if timings is not None and "warmup" not in timings:
                # What the steps without updates cost, so that a benchmark can leave them out.
                timings["warmup"] = {**timings, "total": time.perf_counter() - started, "env_steps": steps}
            updates_due += frames * updates_per_step
            while updates_due >= 1:
                last_loss = update(next_minibatch())
                updates_due -= 1
        if steps - last_eval >= eval_every or steps >= total_steps:
            last_eval = steps
            last_loss = float(last_loss)
            with clock("evaluation"):
                eval_success = greedy_success_rate(actor, eval_env, seed + 10_000)
            row = {
                "env_steps": steps,
                "success_rate": sum(recent) / max(len(recent), 1),
                "episode_return": sum(returns) / max(len(returns), 1),
                "eval_success_rate": eval_success,
                "loss": last_loss,
                "epsilon": float(exploration.eps),
                "wall_s": elapsed + time.perf_counter() - started,
            }
            history.append(row)
            save_checkpoint()
            if log is not None:
                log(row)
    collector.shutdown()
    if timings is not None:
        timings["total"] = time.perf_counter() - started
    return {
        "env_steps": steps,
        "final_success_rate": sum(recent) / max(len(recent), 1),
        "eval_success_rate": history[-1]["eval_success_rate"] if history else float("nan"),
        "best_eval_success_rate": max((h["eval_success_rate"] for h in history), default=float("nan")),
        "wall_s": elapsed + time.perf_counter() - started,
        "history": history,
    }


def run_dqn_her(cfg) -> dict:
    """The whole of ``recipes/dqn_her.py``: check the inputs, build the Q-network's encoder
    (random, or psi / phi from a pretraining run), train, log, write ``summary.json``."""
    import json

    # 1. Inputs, checked before any work.
    if cfg.init not in ("none", *ENCODER_KINDS):
        raise ValueError(f"init must be none, single_step or multi_step, got {cfg.init!r}.")
    if cfg.init != "none" and not cfg.encoder_path:
        raise ValueError(
            f"init={cfg.init} needs encoder_path=RUN_DIR, the out_dir of a `python recipes/pretrain.py` run."
        )
    if cfg.latent_scale not in (None, "none", "unit"):
        raise ValueError(f"latent_scale must be none or unit, got {cfg.latent_scale!r}.")
    if cfg.buffer.strategy not in HER_STRATEGIES:
        raise ValueError(f"unknown HER strategy {cfg.buffer.strategy!r}: choose one of {list(HER_STRATEGIES)}.")
    if cfg.env.name not in CODECS:
        raise ValueError(f"unknown env {cfg.env.name!r}: choose env= one of {sorted(CODECS)}.")
    device = resolve_device(cfg.device)
    autocast, autocast_reason = resolve_autocast(cfg.autocast, device)  # an unknown name fails here
    print(f"autocast={cfg.autocast} -> {autocast} ({autocast_reason})", flush=True)
    env_kwargs = kwargs_of(cfg.env)
    codec = CODECS[cfg.env.name](env_kwargs)
    probe = codec.make_env(seed=0)
    observation_shape = tuple(probe.observation_spec["observation"].shape[-3:])
    if cfg.init == "none":
        encoder = build_encoder(observation_shape, cfg.encoder)
    else:
        encoder = load_encoder(cfg.encoder_path, cfg.init)
        if tuple(encoder.observation_shape) != observation_shape:
            raise ValueError(
                f"the {cfg.init} encoder at {cfg.encoder_path} was trained on observations of shape "
                f"{tuple(encoder.observation_shape)} (env {encoder.env}), but this env gives "
                f"{observation_shape}: pretrain on this env, or set env.* to match the encoder."
            )
        encoder.train()
    latent_factor = None
    if cfg.latent_scale == "unit":
        worlds = codec.make_env(batch_size=(256,), seed=int(cfg.seed) + 20_000)
        latent_factor = rescale_latent(encoder, worlds.reset()["observation"])
    if not cfg.finetune:
        encoder.requires_grad_(False)

    run_dir = open_run_dir(cfg)
    logger = (
        None
        if cfg.logger in (None, "none", "")
        else get_logger(cfg.logger, logger_name=str(run_dir / "logs"), experiment_name="dqn_her")
    )

    def log(row):
        if logger is not None:
            for key, value in row.items():
                if key != "env_steps":
                    logger.log_scalar(key, value, step=row["env_steps"])
        if cfg.progress:
            print(", ".join(f"{k} {v:.4g}" for k, v in row.items()), flush=True)

    # 2. Train.
    out = train_dqn_her(
        encoder,
        env_kwargs=env_kwargs,
        env_name=cfg.env.name,
        total_steps=int(cfg.total_steps),
        num_envs=int(cfg.collector.num_envs),
        steps_per_batch=int(cfg.collector.steps_per_batch),
        updates_per_step=float(cfg.updates_per_step),
        batch_size=int(cfg.batch_size),
        autocast=autocast,
        lr=float(cfg.lr),
        gamma=float(cfg.gamma),
        tau=float(cfg.tau),
        eps_init=float(cfg.exploration.eps_init),
        eps_end=float(cfg.exploration.eps_end),
        eps_steps=int(cfg.exploration.eps_steps),
        capacity=int(cfg.buffer.capacity),
        strategy=cfg.buffer.strategy,
        her_ratio=float(cfg.buffer.her_ratio),
        warmup_steps=int(cfg.warmup_steps),
        eval_every=int(cfg.eval.every),
        eval_episodes=int(cfg.eval.episodes),
        seed=int(cfg.seed),
        device=device,
        log=log,
        checkpoint_path=run_dir / "checkpoint.pt",
        resume=bool(cfg.resume),
    )
    # 3. Summary.
    summary = {k: v for k, v in out.items() if k != "history"}
    summary.update(
        init=cfg.init,
        encoder_path=cfg.encoder_path,
        finetune=bool(cfg.finetune),
        seed=int(cfg.seed),
        latent_factor=latent_factor,
    )
    summary["autocast"] = {"requested": cfg.autocast, "used": autocast, "reason": autocast_reason}
    summary["config"] = OmegaConf.to_container(cfg, resolve=True)
    atomic_write_json(run_dir / "summary.json", summary)
    atomic_write_text(run_dir / "history.json", json.dumps(out["history"], indent=2))
    return summary
