"""Double DQN + hindsight experience replay from TorchRL parts (paper Sec. 5.3, appendix A.3).

Shaped like TorchRL's ``sota-implementations/dqn``: small factories (:func:`make_env`,
:func:`make_exploration`, :func:`make_loss`, :func:`make_optimizer`, :func:`make_collector`,
:func:`make_update`) build the parts (:func:`make_dqn`), and :func:`train_loop` runs them in one
``for batch in collector:`` loop of commented blocks (collect, update, evaluate, checkpoint).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss

from torchrl_simmetric.checkpoint import load_checkpoint, save_checkpoint
from torchrl_simmetric.data.dataset import CODECS
from torchrl_simmetric.data.her import GoalReplayBuffer
from torchrl_simmetric.dqn.buffer import EpisodeReplay, make_buffer
from torchrl_simmetric.dqn.clock import NO_CLOCK
from torchrl_simmetric.dqn.evaluate import TrainingEpisodes, greedy_success_rate
from torchrl_simmetric.dqn.exploration import make_egreedy
from torchrl_simmetric.dqn.model import make_q_actor
from torchrl_simmetric.dqn.settings import DQNSettings
from torchrl_simmetric.objectives import FusedSoftUpdate

__all__ = [
    "DQNParts",
    "make_collector",
    "make_dqn",
    "make_env",
    "make_exploration",
    "make_loss",
    "make_optimizer",
    "make_update",
    "train_dqn_her",
    "train_loop",
]

#: The evaluation worlds are seeded ``seed + EVAL_SEED_OFFSET``, the same at every evaluation.
EVAL_SEED_OFFSET = 10_000
#: A resumed run reseeds its envs ``seed + RESUME_SEED_OFFSET + steps``: it draws new episodes.
RESUME_SEED_OFFSET = 1_000_000


# ---------------------------------------------------------------------------- factories
def make_env(settings: DQNSettings, *, seed: int, num_envs: int | None = None, device=None) -> EnvBase:
    """The env ``settings.env_name`` with ``settings.env_kwargs``: ``num_envs`` worlds (None:
    unbatched), seeded ``seed``."""
    if settings.env_name not in CODECS:
        raise ValueError(f"unknown env {settings.env_name!r}: choose env= one of {sorted(CODECS)}.")
    kwargs = {"seed": seed}
    if num_envs is not None:
        kwargs["batch_size"] = (num_envs,)
    if device is not None:
        kwargs["device"] = device
    return CODECS[settings.env_name](settings.env_kwargs).make_env(**kwargs)


def make_exploration(env: EnvBase, settings: DQNSettings) -> EGreedyModule:
    """Epsilon-greedy from ``eps_init`` towards ``eps_end``: linearly over ``eps_steps`` (the
    paper), or ``eps_schedule="exponential"``, with ``eps_steps`` as the decay's scale (the
    released code)."""
    # On the env's device: a policy with a buffer elsewhere makes the collector act with a copy
    # of it, whose epsilon the schedule would never reach.
    return make_egreedy(
        env.action_spec,
        eps_init=settings.eps_init,
        eps_end=settings.eps_end,
        eps_steps=settings.eps_steps,
        schedule=settings.eps_schedule,
        device=settings.device,
    )


def make_loss(actor: QValueActor, env: EnvBase, settings: DQNSettings) -> DQNLoss:
    """Double DQN: smooth L1 between Q(s, a) and r + gamma Q_target(s', argmax_a' Q(s', a'))."""
    loss = DQNLoss(
        actor, loss_function="smooth_l1", delay_value=True, double_dqn=True, action_space=env.action_spec_unbatched
    )
    loss.make_value_estimator(gamma=settings.gamma)
    return loss


def make_optimizer(loss: DQNLoss, settings: DQNSettings) -> torch.optim.Optimizer:
    # Fused Adam: one pass over all parameters instead of a Python loop per tensor.
    return torch.optim.Adam(loss.parameters(), lr=settings.lr, fused=True)


def make_collector(env: EnvBase, policy: nn.Module, settings: DQNSettings, *, frames: int) -> Collector:
    """``frames`` more env steps, ``num_envs x steps_per_batch`` per batch."""
    return Collector(
        env,
        policy,
        frames_per_batch=settings.num_envs * settings.steps_per_batch,
        total_frames=max(frames, 1),
        device=settings.device,
        auto_register_policy_transforms=False,
        # The buffer numbers the episodes itself; tracking ids costs ~0.3 ms per batch of 1 env.
        track_traj_ids=False,
    )


def make_update(
    loss: DQNLoss, optimizer: torch.optim.Optimizer, updater: FusedSoftUpdate, clock=NO_CLOCK
) -> Callable[[TensorDictBase], torch.Tensor]:
    """The gradient step on a minibatch; returns its loss, detached (still on the device)."""

    def update(batch: TensorDictBase) -> torch.Tensor:
        with clock("loss"):
            out = loss(batch)
        optimizer.zero_grad(set_to_none=True)
        with clock("backward"):
            out["loss"].backward()
        with clock("optimizer"):
            optimizer.step()
        with clock("target_update"):
            updater.step()  # theta_bar <- tau theta + (1 - tau) theta_bar
        return out["loss"].detach()

    return update


@dataclass
class DQNParts:
    """What :func:`make_dqn` builds and :func:`train_loop` runs."""

    env: EnvBase
    eval_env: EnvBase
    actor: QValueActor
    exploration: EGreedyModule
    policy: TensorDictSequential  # the actor, then epsilon-greedy
    buffer: GoalReplayBuffer
    loss: DQNLoss
    updater: FusedSoftUpdate
    optimizer: torch.optim.Optimizer

    @property
    def qnet(self) -> nn.Module:
        """The QNetwork inside QValueActor's TensorDictModule."""
        return self.actor.module[0].module


def make_dqn(encoder: nn.Module, settings: DQNSettings) -> DQNParts:
    """Seed torch with ``settings.seed`` and build the parts around ``encoder``. A bad setting
    fails here, before any step."""
    torch.manual_seed(settings.seed)
    env = make_env(settings, seed=settings.seed, num_envs=settings.num_envs, device=settings.device)
    eval_env = make_env(
        settings, seed=settings.seed + EVAL_SEED_OFFSET, num_envs=settings.eval_episodes, device=settings.device
    )
    actor = make_q_actor(env, encoder, autocast=settings.autocast).to(settings.device)
    exploration = make_exploration(env, settings)
    policy = TensorDictSequential(actor, exploration)
    buffer = make_buffer(env, settings)
    loss = make_loss(actor, env, settings)
    updater = FusedSoftUpdate(loss, tau=settings.tau)  # TorchRL's SoftUpdate in one fused kernel call
    return DQNParts(env, eval_env, actor, exploration, policy, buffer, loss, updater, make_optimizer(loss, settings))


# ---------------------------------------------------------------------------- state
@dataclass
class Progress:
    """The loop's counters and evaluation history (checkpointed with the learning state)."""

    steps: int = 0
    updates_due: float = 0.0  # gradient updates owed (updates_per_step may be fractional)
    last_eval: int = 0
    last_loss: float | torch.Tensor = math.nan
    wall_s: float = 0.0  # seconds spent by the runs this one resumes
    history: list = field(default_factory=list)


def _learning_state(parts: DQNParts, progress: Progress, episodes: TrainingEpisodes, wall_s: float) -> dict:
    return {
        "steps": progress.steps,
        "updates_due": progress.updates_due,
        "last_eval": progress.last_eval,
        "last_loss": progress.last_loss,
        "wall_s": wall_s,
        **episodes.state_dict(),
        "history": progress.history,
        "actor": parts.actor.state_dict(),
        "loss": parts.loss.state_dict(),
        "exploration": parts.exploration.state_dict(),
        "optimizer": parts.optimizer.state_dict(),
        "buffer": parts.buffer.state_dict(),
    }


def _resume(parts: DQNParts, episodes: TrainingEpisodes, settings: DQNSettings, path: Path) -> Progress:
    """Load the checkpoint at ``path`` into ``parts`` and ``episodes`` (RNG included); its progress."""
    state = load_checkpoint(path)
    batch = settings.num_envs * settings.steps_per_batch  # a run ends on the batch that passes total_steps
    if int(state["steps"]) - batch >= settings.total_steps:
        raise ValueError(
            f"{path} holds a run that has done {int(state['steps'])} env steps, more than total_steps="
            f"{settings.total_steps}: resume with total_steps >= {int(state['steps'])} (more steps extend a run; "
            "fewer cannot undo them), or start a new run in another out_dir."
        )
    parts.actor.load_state_dict(state["actor"])
    parts.loss.load_state_dict(state["loss"])
    parts.exploration.load_state_dict(state["exploration"])
    parts.optimizer.load_state_dict(state["optimizer"])
    parts.buffer.load_state_dict(state["buffer"])
    episodes.load_state_dict(state)
    # A resumed run draws new episodes: reseed the env stream from the step count.
    parts.env.set_seed(settings.seed + RESUME_SEED_OFFSET + int(state["steps"]))
    names = ("steps", "updates_due", "last_eval", "last_loss", "wall_s")
    return Progress(**{name: state[name] for name in names}, history=list(state["history"]))


def _check_finite(what: str, tensor: torch.Tensor, step: int) -> None:
    """Stop the run, naming ``what`` and the env step, when a float ``tensor`` holds NaN or inf."""
    if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
        raise FloatingPointError(
            f"{what} became NaN or inf by env step {step}: the run stopped there (the last checkpoint is the last "
            "good state). Lower lr, or check the env's observations."
        )


def _evaluate(
    parts: DQNParts,
    settings: DQNSettings,
    progress: Progress,
    episodes: TrainingEpisodes,
    clock,
    wall_s: Callable[[], float],
) -> dict:
    """A greedy evaluation on the fixed worlds; the history row it adds."""
    progress.last_eval = progress.steps
    updated = isinstance(progress.last_loss, torch.Tensor)  # an update ran since the last evaluation
    progress.last_loss = float(progress.last_loss)  # the loss's only read-back from the device
    if updated:
        _check_finite("the TD loss (DQNLoss)", torch.tensor(progress.last_loss), progress.steps)
    with clock("evaluation"):
        eval_success = greedy_success_rate(parts.actor, parts.eval_env, settings.seed + EVAL_SEED_OFFSET)
    row = {
        "env_steps": progress.steps,
        "success_rate": episodes.success_rate,
        "episode_return": episodes.mean_return,
        "eval_success_rate": eval_success,
        "loss": progress.last_loss,
        "epsilon": float(parts.exploration.eps),
        "wall_s": wall_s(),
    }
    progress.history.append(row)
    return row


# ---------------------------------------------------------------------------- the loop
def train_loop(
    parts: DQNParts,
    settings: DQNSettings,
    *,
    log: Callable[[dict], None] | None = None,
    clock=None,
    checkpoint_path: str | os.PathLike | None = None,
    resume: bool = False,
) -> dict:
    """Train ``parts`` (:func:`make_dqn`) to ``settings.total_steps``; see :func:`train_dqn_her`."""
    s, clock = settings, NO_CLOCK if clock is None else clock
    checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
    episodes = TrainingEpisodes(s.num_envs)
    progress = Progress()
    if resume and checkpoint_path is not None and checkpoint_path.exists():
        progress = _resume(parts, episodes, s, checkpoint_path)
    collector = make_collector(parts.env, parts.policy, s, frames=s.total_steps - progress.steps)
    replay = EpisodeReplay(parts.buffer, s.batch_size, clock)
    update = make_update(parts.loss, parts.optimizer, parts.updater, clock)
    clock.watch(parts.qnet)  # the Q-network's forward passes, wherever they run
    warm, started = False, time.perf_counter()

    def wall_s() -> float:
        return progress.wall_s + time.perf_counter() - started

    for batch in clock.timed("collect", collector if progress.steps < s.total_steps else ()):
        # --- collect: count the frames, anneal epsilon, store the episodes that ended
        frames = batch.numel()
        _check_finite("the observations", batch.get("observation"), progress.steps + frames)
        progress.steps += frames
        parts.exploration.step(frames)
        with clock("buffer_write"):
            replay.write(batch)
        with clock("bookkeeping"):
            episodes.add(batch)

        # --- update: updates_per_step gradient steps per env step, once warmup_steps (and at least
        # one transition) are stored
        if len(replay) >= max(s.warmup_steps, 1):
            if not warm:  # what the steps without updates cost, so that a benchmark can leave them out
                warm = True
                clock.snapshot("warmup", total=time.perf_counter() - started, env_steps=progress.steps)
            progress.updates_due += frames * s.updates_per_step
            while progress.updates_due >= 1:
                progress.last_loss = update(replay.next(math.ceil(progress.updates_due)))
                progress.updates_due -= 1

        # --- evaluate: greedy episodes on the fixed evaluation worlds, every eval_every steps (0: never
        # before the end) and at the end
        periodic = s.eval_every > 0 and progress.steps - progress.last_eval >= s.eval_every
        if periodic or progress.steps >= s.total_steps:
            row = _evaluate(parts, s, progress, episodes, clock, wall_s)
            # --- checkpoint: the whole learning state, atomically, at every evaluation
            if checkpoint_path is not None:
                save_checkpoint(checkpoint_path, _learning_state(parts, progress, episodes, wall_s()))
            # --- log
            if log is not None:
                log(row)
    collector.shutdown()
    clock.set("total", time.perf_counter() - started)
    evals = [row["eval_success_rate"] for row in progress.history]
    return {
        "env_steps": progress.steps,
        "final_success_rate": episodes.success_rate,
        "eval_success_rate": evals[-1] if evals else math.nan,
        "best_eval_success_rate": max(evals, default=math.nan),
        "wall_s": wall_s(),
        "history": progress.history,
    }


def train_dqn_her(
    encoder: nn.Module,
    settings: DQNSettings,
    *,
    log: Callable[[dict], None] | None = None,
    clock=None,
    checkpoint_path: str | os.PathLike | None = None,
    resume: bool = False,
) -> dict:
    """Train double DQN with HER on Nav2D or the point mass (``settings.env_name``) with
    ``encoder`` under the Q head; returns the training history and final figures.

    Args:
        encoder: ``observation -> latent``, the Q-network's encoder (trained with the head
            unless its parameters are frozen).
        settings: the loop's settings (:class:`~torchrl_simmetric.dqn.DQNSettings`).

    Keyword Args:
        log: called with each evaluation's row (``env_steps``, ``success_rate``,
            ``episode_return``, ``eval_success_rate``, ``loss``, ``epsilon``, ``wall_s``).
        clock: a :class:`~torchrl_simmetric.dqn.Stopwatch` to time the loop's parts in (for
            ``benchmarks/bench_dqn.py``); None (default) times nothing and costs nothing.
        checkpoint_path: where the whole learning state (Q-network and its target, optimiser,
            epsilon, the replay buffer's episodes, counters, history, RNG) is saved atomically
            at every evaluation and at the end.
        resume: load ``checkpoint_path`` (if it exists) and continue to ``total_steps``: the
            networks, buffer and schedule pick up where they were; the envs start fresh
            episodes (the episodes running at the checkpoint are dropped, and the env stream is
            reseeded from the step count), so a resumed run is a faithful continuation, not a
            bit-identical replay.

    ``settings.autocast`` is the Q-network's encoder precision: "auto" (bf16 where the device
    runs it natively, float32 elsewhere: :func:`~torchrl_simmetric.precision.resolve_autocast`),
    "bf16", or "none" / None (float32).

    A clock's ``timings`` get seconds per part of the loop: ``collect`` (env steps + acting),
    ``buffer_write``, ``sample`` (relabelling + rendering), ``loss`` (DQNLoss forward),
    ``backward``, ``optimizer``, ``target_update``, ``evaluation``, ``bookkeeping`` (episode
    statistics), ``total``, and ``network_forward``: the Q-network's forward passes wherever
    they run, also split by the part they ran in (``"collect/network_forward"``,
    ``"loss/network_forward"``, ``"evaluation/network_forward"``). ``timings["warmup"]`` holds
    the same figures as they stood when the first update was due (after the warm-up steps,
    which only collect), plus ``env_steps``.
    """
    parts = make_dqn(encoder, settings)
    return train_loop(parts, settings, log=log, clock=clock, checkpoint_path=checkpoint_path, resume=resume)
