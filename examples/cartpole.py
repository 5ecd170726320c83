"""State-similarity representations on CartPole, from stock TorchRL parts.

gymnasium's CartPole-v1 through TorchRL's ``GymEnv`` (4-dim vector observations, one-hot
actions, its defaults), nothing of this project's envs:

1. random transitions from a TorchRL ``Collector`` into a ``ReplayBuffer`` (``LazyTensorStorage``);
2. the single-step encoder psi: an ``MLPEncoder`` trained by inverse dynamics (paper eq. 5);
3. the multi-step encoder phi: an ``MLPEncoder`` trained by ``RecursiveMetricLoss`` towards the
   recursive metric over psi's base distance (eqs. 2-4), its EMA target driven by ``SoftUpdate``;
4. DQN (``QValueActor`` + ``DQNLoss`` + ``SoftUpdate``) on the frozen phi, greedy return before
   and after.

    python examples/cartpole.py            # 1-1.5 min on one CPU thread
    python examples/cartpole.py --quick    # a few seconds: the smoke test's run

Copy it and swap the env: every shape comes from the env's specs.
"""

from __future__ import annotations

import argparse
import random
import time

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, SoftUpdate

from torchrl_simmetric.dqn import make_q_actor
from torchrl_simmetric.modules import ForwardModel, InverseDynamicsHead, MLPEncoder
from torchrl_simmetric.objectives import InverseDynamicsLoss, RecursiveMetricLoss

#: --quick: a run of a few seconds, for the smoke test (tests/test_examples.py).
QUICK = dict(
    frames=1_000,
    eval_frames=500,
    psi_steps=100,
    phi_steps=50,
    dqn_frames=300,
    dqn_warmup=200,
    eval_episodes=1,
)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--seed", type=int, default=0, help="seeds python, numpy, torch and the envs")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (small networks: 1 is about as fast)")
    # collector / buffer
    p.add_argument("--frames", type=int, default=5_000, help="random transitions for psi and phi")
    p.add_argument("--eval-frames", type=int, default=1_000, help="held-out random transitions (another seed)")
    p.add_argument("--batch-size", type=int, default=128, help="psi and phi batch (paper: 128)")
    # single step (psi)
    p.add_argument("--psi-steps", type=int, default=300, help="inverse-dynamics updates")
    p.add_argument("--psi-lr", type=float, default=1e-3, help="Adam learning rate of psi and its head")
    # multi step (phi)
    p.add_argument("--phi-steps", type=int, default=600, help="recursive-metric updates")
    p.add_argument("--phi-lr", type=float, default=1e-3, help="Adam learning rate of phi and P")
    p.add_argument("--gamma", type=float, default=0.75, help="the metric's discount (paper: 0.75)")
    p.add_argument("--tau", type=float, default=0.01, help="EMA rate of the target phi_bar")
    p.add_argument("--latent-dim", type=int, default=64, help="latent size of psi and phi")
    # DQN on phi
    p.add_argument("--dqn-frames", type=int, default=6_000, help="env frames of DQN training")
    p.add_argument("--dqn-warmup", type=int, default=500, help="random frames collected before the first update")
    p.add_argument("--dqn-lr", type=float, default=1e-3, help="Adam learning rate of the Q-network")
    p.add_argument("--utd", type=float, default=0.5, help="DQN updates per collected frame")
    p.add_argument("--dqn-tau", type=float, default=0.01, help="EMA rate of the target Q-network")
    p.add_argument("--finetune", action="store_true", help="train phi with the Q head (else phi is frozen)")
    p.add_argument("--eval-episodes", type=int, default=5, help="greedy episodes per evaluation")
    p.add_argument("--quick", action="store_true", help=f"tiny run for smoke tests: {QUICK}")
    args = p.parse_args(argv)
    if args.quick:
        for key, value in QUICK.items():
            setattr(args, key, value)
    return args


def make_env(seed: int) -> GymEnv:
    env = GymEnv("CartPole-v1")
    env.set_seed(seed)
    return env


@torch.no_grad()
def greedy_return(actor, env: GymEnv, episodes: int, seed: int) -> float:
    """Mean undiscounted return of the greedy policy over ``episodes`` full episodes (at most
    500 steps, CartPole-v1's limit), from the same start states for the same ``seed``."""
    env.set_seed(seed)
    total = 0.0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(500, actor, break_when_any_done=True)
            total += float(rollout["next", "reward"].sum())
    return total / episodes


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    print(f"CartPole-v1__cartpole__{args.seed}: {vars(args)}", flush=True)
    started = time.perf_counter()

    # 1. Env and data: random transitions, collected by a stock Collector into a replay buffer.
    env = make_env(args.seed)
    action_spec = env.action_spec  # OneHot(2): the losses decode it, make_q_actor keeps it
    num_actions = action_spec.space.n
    obs_dim = env.observation_spec["observation"].shape[-1]
    collector = Collector(
        env,
        RandomPolicy(action_spec),
        frames_per_batch=min(1_000, args.frames),
        total_frames=args.frames,
        auto_register_policy_transforms=False,
    )
    rb = ReplayBuffer(storage=LazyTensorStorage(args.frames), batch_size=args.batch_size)
    for batch in collector:
        rb.extend(batch)  # [frames_per_batch] transitions: observation, action, ("next", "observation"), ...
    collector.shutdown()
    # Held-out transitions from another seed, for the accuracy and the metric loss below.
    held_out = make_env(args.seed + 1).rollout(args.eval_frames, break_when_any_done=False)
    print(f"collected {len(rb):,} random transitions (at {time.perf_counter() - started:.1f} s)", flush=True)

    # 2. Single-step encoder psi: inverse dynamics, CE(a, ID(psi(x), psi(x'))) (eq. 5).
    psi = MLPEncoder(obs_dim, latent_dim=args.latent_dim)
    id_loss = InverseDynamicsLoss(psi, InverseDynamicsHead(psi.latent_dim, num_actions), action_spec=action_spec)
    psi_optim = torch.optim.Adam(id_loss.parameters(), lr=args.psi_lr)

    def update_psi(batch):
        out = id_loss(batch)
        psi_optim.zero_grad(set_to_none=True)
        out["loss_inverse"].backward()
        psi_optim.step()
        return out.detach()

    for step in range(1, args.psi_steps + 1):
        out = update_psi(rb.sample())
        if step % max(args.psi_steps // 5, 1) == 0:
            print(
                f"psi step {step:5d}: loss_inverse {float(out['loss_inverse']):.4f}, "
                f"accuracy {float(out['accuracy']):.3f}",
                flush=True,
            )
    with torch.no_grad():
        id_accuracy = float(id_loss(held_out)["accuracy"])
    print(
        f"inverse-dynamics accuracy (held out, {held_out.numel():,} transitions): {id_accuracy:.3f} "
        f"(chance {1 / num_actions:.2f}; at {time.perf_counter() - started:.1f} s)",
        flush=True,
    )

    # 3. Multi-step encoder phi: ||phi(x) - phi(y)||_1 regressed on d_hat(x, y) =
    #    mean_a[(1 - gamma) ||psi(x) - psi(y)||_1 + gamma ||P(phi_bar(x), a) - P(phi_bar(y), a)||_1]
    #    (eq. 4) over all pairs of the batch; psi frozen inside the loss, P trained beside phi.
    phi = MLPEncoder(obs_dim, latent_dim=args.latent_dim)
    metric_loss = RecursiveMetricLoss(
        phi,
        ForwardModel(phi.latent_dim, num_actions),
        base_encoder=psi,
        action_spec=action_spec,
        gamma=args.gamma,
        # C divided by its batch mean: the metric's scale near 1 whatever psi's (the recipe's default too).
        base_scale="batch_mean",
    )
    phi_target = SoftUpdate(metric_loss, tau=args.tau)  # phi_bar <- (1 - tau) phi_bar + tau phi (Algorithm 1)
    phi_optim = torch.optim.Adam(
        [*metric_loss.encoder_network_params.values(True, True), *metric_loss.forward_model.parameters()],
        lr=args.phi_lr,
    )

    def update_phi(batch):
        out = metric_loss(batch)
        phi_optim.zero_grad(set_to_none=True)
        # loss_metric reaches only phi, loss_forward only P: one sum, one optimiser.
        (out["loss_metric"] + out["loss_forward"]).backward()
        phi_optim.step()
        phi_target.step()
        return out.detach()

    with torch.no_grad():
        metric_before = float(metric_loss(held_out[: args.batch_size])["loss_metric"])
    for step in range(1, args.phi_steps + 1):
        out = update_phi(rb.sample())
        if step % max(args.phi_steps // 5, 1) == 0:
            print(
                f"phi step {step:5d}: loss_metric {float(out['loss_metric']):.4f}, "
                f"loss_forward {float(out['loss_forward']):.4f}, target_distance "
                f"{float(out['target_distance']):.3f}, latent_distance {float(out['latent_distance']):.3f}",
                flush=True,
            )
    with torch.no_grad():
        metric_after = float(metric_loss(held_out[: args.batch_size])["loss_metric"])
    print(
        f"metric loss (held out, {args.batch_size} states): {metric_before:.4f} fresh -> {metric_after:.4f} trained "
        f"(at {time.perf_counter() - started:.1f} s)",
        flush=True,
    )

    # 4. DQN on phi. Frozen by default (the representation is what is evaluated), rescaled so that
    #    its latents vary with unit std: a metric trained with base_scale="batch_mean" has small
    #    latents, which a fresh Q head would see as nearly constant. The rescale is exact
    #    (scale_output_), so phi stays the same metric up to scale.
    with torch.no_grad():
        spread = float(phi(held_out["observation"]).std(0).mean())
    phi.scale_output_(1.0 / spread)
    phi.requires_grad_(args.finetune)
    actor = make_q_actor(env, phi, in_keys=["observation"])  # one-hot actions, as the env's spec
    exploration = EGreedyModule(action_spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=args.dqn_frames // 2)
    policy = TensorDictSequential(actor, exploration)
    dqn_loss = DQNLoss(actor, loss_function="l2", delay_value=True, action_space=action_spec)
    dqn_loss.make_value_estimator(gamma=0.99)
    q_target = SoftUpdate(dqn_loss, tau=args.dqn_tau)
    dqn_optim = torch.optim.Adam([p for p in dqn_loss.parameters() if p.requires_grad], lr=args.dqn_lr)
    dqn_rb = ReplayBuffer(storage=LazyTensorStorage(args.dqn_frames), batch_size=128)

    def update_q(batch):
        out = dqn_loss(batch)
        dqn_optim.zero_grad(set_to_none=True)
        out["loss"].backward()
        dqn_optim.step()
        q_target.step()
        return out["loss"].detach()

    eval_env = make_env(args.seed + 2)
    return_before = greedy_return(actor, eval_env, args.eval_episodes, seed=args.seed + 2)
    collector = Collector(
        env,
        policy,
        frames_per_batch=10,
        total_frames=args.dqn_frames,
        init_random_frames=args.dqn_warmup,
        auto_register_policy_transforms=False,
    )
    frames, q_loss = 0, float("nan")
    for batch in collector:
        dqn_rb.extend(batch)
        frames += batch.numel()
        exploration.step(batch.numel())
        if frames >= args.dqn_warmup:
            for _ in range(round(batch.numel() * args.utd)):
                q_loss = float(update_q(dqn_rb.sample()))
    collector.shutdown()
    return_after = greedy_return(actor, eval_env, args.eval_episodes, seed=args.seed + 2)
    print(
        f"DQN on {'fine-tuned' if args.finetune else 'frozen'} phi, {frames:,} frames: loss {q_loss:.4f}, "
        f"greedy return {return_before:.1f} before -> {return_after:.1f} after "
        f"(mean of {args.eval_episodes} episodes)",
        flush=True,
    )

    summary = {
        "inverse_dynamics_accuracy": id_accuracy,
        "metric_loss_before": metric_before,
        "metric_loss_after": metric_after,
        "return_before": return_before,
        "return_after": return_after,
        "wall_s": time.perf_counter() - started,
    }
    print(f"done in {summary['wall_s']:.1f} s", flush=True)
    return summary


if __name__ == "__main__":
    main()
