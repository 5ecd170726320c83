"""State-similarity representations on DMControl point_mass, from pixels, with stock TorchRL parts.

dm_control's ``point_mass`` (task ``easy``) through TorchRL's ``DMControlWrapper`` with
``from_pixels=True, pixels_only=True``, rendered by MuJoCo with ``MUJOCO_GL=egl``, nothing of
this project's envs:

1. the env: 64 x 64 RGB frames (``ToTensorImage``: channels first), the last 2 frames stacked
   (``CatFrames``: the paper's point mass stacks 2, so that velocity is visible), and the 2-D
   continuous force discretised by ``ActionDiscretizer`` (3 values per dim) into ONE joint
   ``Categorical(9)`` action by ``torchrl_simmetric.envs.JointAction``; random transitions from a TorchRL
   ``Collector`` into a ``ReplayBuffer`` (``LazyTensorStorage``);
2. the single-step encoder psi: a ``CoordConvEncoder`` trained by inverse dynamics (paper
   eq. 5), its held-out accuracy against chance (1/9);
3. the multi-step encoder phi: a ``CoordConvEncoder`` trained by ``RecursiveMetricLoss`` towards
   the recursive metric over psi's base distance (eqs. 2-4), its EMA target driven by
   ``SoftUpdate``.

    MUJOCO_GL=egl python examples/dmc_point_mass.py            # ~6 min on one CPU thread
    MUJOCO_GL=egl python examples/dmc_point_mass.py --quick    # ~20 s (mostly imports): the smoke test's run

Deviations from the stock task, all in ``make_env``: one action lasts 1 s of simulated time
(50 physics steps, ``n_sub_steps``; 20 actions per episode), shadows and reflections are off
(llvmpipe, a software EGL, renders a frame 4x faster), and the ball is drawn 2.5x larger
(radius 2.5 cm, ~5 pixels across; contacts are disabled in ``point_mass.xml`` and the mass is
fixed at compile time, so the dynamics do not change).
"""

from __future__ import annotations

import argparse
import os
import random
import time

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported: headless rendering

import numpy as np  # noqa: E402
import torch  # noqa: E402
from dm_control import suite  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import LazyTensorStorage, ReplayBuffer  # noqa: E402
from torchrl.envs import (  # noqa: E402
    ActionDiscretizer,
    CatFrames,
    Compose,
    DMControlWrapper,
    ToTensorImage,
    TransformedEnv,
)
from torchrl.envs.utils import RandomPolicy  # noqa: E402
from torchrl.objectives import SoftUpdate  # noqa: E402

from torchrl_simmetric.envs import JointAction  # noqa: E402
from torchrl_simmetric.modules import CoordConvEncoder, ForwardModel, InverseDynamicsHead  # noqa: E402
from torchrl_simmetric.objectives import InverseDynamicsLoss, RecursiveMetricLoss  # noqa: E402

#: --quick: a run of a few seconds after the imports, for the smoke test (tests/test_dmc_example.py).
QUICK = dict(frames=200, eval_frames=100, batch_size=16, psi_steps=10, phi_steps=5)

#: psi's and phi's CoordConvEncoder, lighter than configs/encoder/point_mass.yaml (7 conv layers,
#: ~31 M multiply-adds per frame pair, 2.6 s per batch-128 update here): a 1x1 conv that can pick
#: the ball out by its colour at full resolution, a 4x4 max-pool, then three 3x3 convs (~2.6 M
#: multiply-adds, ~0.4 s per batch-64 update of psi on one thread).
ENCODER = dict(hidden_channels=[16, 32, 32], kernel_sizes=[1, 3, 3, 3], pool_after=[4, 2, 2, 1])


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--seed", type=int, default=0, help="seeds python, numpy, torch and the envs")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    # env
    p.add_argument("--image-size", type=int, default=64, help="rendered frame height and width")
    p.add_argument("--sub-steps", type=int, default=50, help="physics steps of 0.02 s per action (the stock task: 1)")
    p.add_argument("--num-values", type=int, default=3, help="values per action dim (ActionDiscretizer)")
    p.add_argument("--ball-scale", type=float, default=2.5, help="drawn radius of the ball / its 1 cm (render only)")
    # collector / buffer
    p.add_argument("--frames", type=int, default=4_000, help="random transitions for psi and phi")
    p.add_argument("--eval-frames", type=int, default=1_000, help="held-out random transitions (another seed)")
    p.add_argument("--batch-size", type=int, default=64, help="psi and phi batch (paper: 128)")
    # single step (psi)
    p.add_argument("--psi-steps", type=int, default=700, help="inverse-dynamics updates")
    p.add_argument("--psi-lr", type=float, default=3e-3, help="Adam learning rate of psi and its head")
    # multi step (phi)
    p.add_argument("--phi-steps", type=int, default=150, help="recursive-metric updates")
    p.add_argument("--phi-lr", type=float, default=1e-3, help="Adam learning rate of phi and P")
    p.add_argument("--gamma", type=float, default=0.75, help="the metric's discount (paper: 0.75)")
    p.add_argument("--tau", type=float, default=0.01, help="EMA rate of the target phi_bar")
    p.add_argument("--latent-dim", type=int, default=64, help="latent size of psi and phi")
    p.add_argument("--quick", action="store_true", help=f"tiny run for smoke tests: {QUICK}")
    args = p.parse_args(argv)
    if args.quick:
        for key, value in QUICK.items():
            setattr(args, key, value)
    return args


def make_env(args: argparse.Namespace, seed: int) -> TransformedEnv:
    # One action lasts args.sub_steps physics steps, rendered once (TorchRL's frame_skip would
    # render every repeat): the force's effect on the ball is then a few pixels, not a fraction
    # of one (top speed 0.1 m/s; the 0.6 m arena spans ~60 of the 64 pixels).
    dmc = suite.load(
        "point_mass", "easy", task_kwargs={"random": seed}, environment_kwargs={"n_sub_steps": args.sub_steps}
    )
    model = dmc.physics.model
    model.light_castshadow[:] = False  # no shadow pass and no reflection pass: 57 -> 14 ms per frame here
    model.mat_reflectance[:] = 0.0
    model.geom_size[model.name2id("pointmass", "geom")] *= args.ball_scale  # render only, see the docstring
    env = DMControlWrapper(
        dmc,
        from_pixels=True,
        pixels_only=True,
        # camera 0: the fixed top-down view of the whole arena
        render_kwargs={"height": args.image_size, "width": args.image_size, "camera_id": 0},
    )
    env = TransformedEnv(
        env,
        Compose(
            # [H, W, 3] uint8 -> [3, H, W], kept uint8 (from_int=False): 4x smaller in the buffer, and
            # CoordConvEncoder scales uint8 frames to [0, 1] itself.
            ToTensorImage(from_int=False, dtype=torch.uint8, in_keys=["pixels"]),
            CatFrames(N=2, dim=-3, in_keys=["pixels"]),  # [6, H, W]: the previous frame, then the current one
            ActionDiscretizer(args.num_values),  # MultiCategorical([n, n]) -> bin centres (n=3: -2/3, 0, 2/3)
            JointAction(),  # Categorical(n * n) -> MultiCategorical([n, n])
        ),
    )
    env.set_seed(seed)
    return env


@torch.no_grad()
def held_out(loss, data, key: str, chunk: int = 250) -> float:
    """``loss(data)[key]`` averaged over chunks (a 1,000-transition batch's activations would
    take GBs)."""
    total = sum(
        float(loss(data[i : i + chunk])[key]) * data[i : i + chunk].numel() for i in range(0, data.numel(), chunk)
    )
    return total / data.numel()


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    print(f"point_mass-easy__dmc_point_mass__{args.seed}: {vars(args)}", flush=True)
    started = time.perf_counter()

    # 1. Env and data: random transitions, collected by a stock Collector into a replay buffer.
    env = make_env(args, args.seed)
    action_spec = env.action_spec  # Categorical(9): one joint action, what the losses take
    num_actions = action_spec.space.n
    obs_shape = env.observation_spec["pixels"].shape  # (6, 64, 64)
    collector = Collector(
        env,
        RandomPolicy(action_spec),
        frames_per_batch=min(1_000, args.frames),
        total_frames=args.frames,
        auto_register_policy_transforms=False,
    )
    rb = ReplayBuffer(storage=LazyTensorStorage(args.frames), batch_size=args.batch_size)
    for batch in collector:
        rb.extend(batch)  # [frames_per_batch] transitions: pixels, action, ("next", "pixels"), ...
    collector.shutdown()
    # Held-out transitions from another seed, for the accuracy and the metric loss below.
    eval_data = make_env(args, args.seed + 1).rollout(args.eval_frames, break_when_any_done=False)
    print(
        f"collected {len(rb):,} random transitions of {tuple(obs_shape)} uint8 frames, {num_actions} actions "
        f"(at {time.perf_counter() - started:.1f} s)",
        flush=True,
    )

    # 2. Single-step encoder psi: inverse dynamics, CE(a, ID(psi(x), psi(x'))) (eq. 5). From
    #    x = (frame t-1, frame t) and x' = (frame t, frame t+1) the force is read off the change
    #    of velocity, up to the walls' stops (there, pushing outwards does nothing).
    psi = CoordConvEncoder(obs_shape, latent_dim=args.latent_dim, **ENCODER)
    id_loss = InverseDynamicsLoss(psi, InverseDynamicsHead(psi.latent_dim, num_actions), action_spec=action_spec)
    id_loss.set_keys(observation="pixels", next_observation=("next", "pixels"))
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
    id_accuracy = held_out(id_loss, eval_data, "accuracy")
    print(
        f"inverse-dynamics accuracy (held out, {eval_data.numel():,} transitions): {id_accuracy:.3f} "
        f"(chance {1 / num_actions:.2f}; at {time.perf_counter() - started:.1f} s)",
        flush=True,
    )

    # 3. Multi-step encoder phi: ||phi(x) - phi(y)||_1 regressed on d_hat(x, y) =
    #    mean_a[(1 - gamma) ||psi(x) - psi(y)||_1 + gamma ||P(phi_bar(x), a) - P(phi_bar(y), a)||_1]
    #    (eq. 4) over all pairs of the batch; psi frozen inside the loss, P trained beside phi.
    phi = CoordConvEncoder(obs_shape, latent_dim=args.latent_dim, **ENCODER)
    metric_loss = RecursiveMetricLoss(
        phi,
        ForwardModel(phi.latent_dim, num_actions),
        base_encoder=psi,
        action_spec=action_spec,
        gamma=args.gamma,
        # C divided by its batch mean: the metric's scale near 1 whatever psi's.
        base_scale="batch_mean",
    )
    metric_loss.set_keys(observation="pixels", next_observation=("next", "pixels"))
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
        metric_before = float(metric_loss(eval_data[: args.batch_size])["loss_metric"])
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
        metric_after = float(metric_loss(eval_data[: args.batch_size])["loss_metric"])
    print(
        f"metric loss (held out, {args.batch_size} states): {metric_before:.4f} fresh -> {metric_after:.4f} trained "
        f"(at {time.perf_counter() - started:.1f} s)",
        flush=True,
    )

    summary = {
        "inverse_dynamics_accuracy": id_accuracy,
        "chance": 1 / num_actions,
        "metric_loss_before": metric_before,
        "metric_loss_after": metric_after,
        "wall_s": time.perf_counter() - started,
    }
    print(f"done in {summary['wall_s']:.1f} s", flush=True)
    return summary


if __name__ == "__main__":
    main()
