"""Figures and numbers for a pretraining run (paper Sec. 5.4): obstacle attention (Fig. 3) and
the corridor t-SNE (Fig. 4) for Nav2D, attention by direction of motion (Fig. 5) for the point
mass. Also a command line::

    python -m torchrl_simmetric.analysis RUN_DIR [--num-states 64] [--tsne-states 600]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from torchrl_simmetric.analysis.attention import attention_by_distance, encode, latent_spread, obstacle_attention  # noqa: E402
from torchrl_simmetric.analysis.corridor import corridor_distances, corridor_states, exact_corridor_ratio  # noqa: E402
from torchrl_simmetric.analysis.exact_metric import exact_obstacle_attention  # noqa: E402
from torchrl_simmetric.envs import Nav2DEnv  # noqa: E402
from torchrl_simmetric.envs.grid import render_observation  # noqa: E402
from torchrl_simmetric.utils import atomic_write_json  # noqa: E402

__all__ = ["analyse_point_mass_run", "analyse_run", "attention_table", "main"]

NAMES = {"single_step": "single-step (psi)", "multi_step": "multi-step (phi)"}
DEFAULTS = {"num_states": 64, "tsne_states": 600, "max_distance": 8, "seed": 123, "exact_states": 0}


def _save(fig, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)


def attention_table(profiles: dict[str, torch.Tensor], max_distance: int) -> str:
    """Attention by L1 distance from the agent, raw and relative to distance 1 (markdown)."""
    kinds = list(profiles)
    head = "| L1 distance | " + " | ".join(f"{NAMES[k]}" for k in kinds)
    head += " | " + " | ".join(f"{NAMES[k]} / d=1" for k in kinds) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(kinds))]
    for d in range(1, max_distance + 1):
        raw = [f"{float(profiles[k][d]):.4g}" for k in kinds]
        rel = [f"{float(profiles[k][d] / profiles[k][1]):.3f}" for k in kinds]
        lines.append(f"| {d} | " + " | ".join(raw) + " | " + " | ".join(rel) + " |")
    return "\n".join(lines)


def _plot_attention(obstacles, agent, maps: dict[str, torch.Tensor], path: Path, examples: int = 4) -> None:
    kinds = list(maps)
    examples = min(examples, len(obstacles))
    fig, axes = plt.subplots(len(kinds), examples, figsize=(2.6 * examples, 2.7 * len(kinds)), squeeze=False)
    for row, kind in enumerate(kinds):
        for col in range(examples):
            ax = axes[row, col]
            att = maps[kind][col].numpy()
            scale = np.nanmax(att) if np.isfinite(att).any() else 1.0
            img = np.zeros((*att.shape, 3))
            img[..., 0] = img[..., 1] = img[..., 2] = np.nan_to_num(att / max(scale, 1e-12))
            img[obstacles[col].numpy()] = (0.85, 0.1, 0.1)
            img[int(agent[col, 0]), int(agent[col, 1])] = (0.1, 0.85, 0.1)
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(NAMES[kind])
    fig.suptitle("Obstacle attention (white = large change of the representation)")
    _save(fig, path)


def _plot_profile(profiles: dict[str, torch.Tensor], path: Path, max_distance: int) -> None:
    fig, ax = plt.subplots(figsize=(5, 3.4))
    d = np.arange(1, max_distance + 1)
    for kind, prof in profiles.items():
        ax.plot(d, (prof[1:] / prof[1]).numpy(), marker="o", label=NAMES[kind])
    ax.set_yscale("log")
    ax.set_xlabel("L1 distance of the added obstacle from the agent")
    ax.set_ylabel("attention / attention at distance 1")
    ax.legend()
    ax.grid(alpha=0.3)
    _save(fig, path)


def _plot_tsne(embeddings: dict[str, np.ndarray], block: torch.Tensor, path: Path) -> None:
    fig, axes = plt.subplots(1, len(embeddings), figsize=(5.2 * len(embeddings), 4.4), squeeze=False)
    block = block.numpy()
    clear, fully, partly = block < 0, block == 0, block > 0
    for ax, (kind, xy) in zip(axes[0], embeddings.items()):
        ax.scatter(*xy[clear].T, s=8, c="0.6", label="clear")
        sc = ax.scatter(*xy[partly].T, s=8, c=block[partly], cmap="viridis_r", label="partly blocked")
        ax.scatter(*xy[fully].T, s=8, c="tab:red", label="fully blocked")
        ax.set_title(f"{NAMES[kind]}: t-SNE of corridor states")
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(sc, ax=ax, label="cells free before the block")
        ax.legend(loc="best", fontsize=8, markerscale=2)
    _save(fig, path)


def _latent_spread(encoders: dict, observations: torch.Tensor, progress: bool) -> dict[str, float]:
    """:func:`latent_spread` of each encoder over the env's own observations (goal shown, as
    the DQN sees them)."""
    spread = {kind: latent_spread(enc, observations) for kind, enc in encoders.items()}
    if progress:
        print("Latent spread (std of each latent dimension over the states, mean over dimensions): "
              + ", ".join(f"{NAMES[k]} {v:.3g}" for k, v in spread.items())
              + " (recipes/dqn_her.py latent_scale=unit rescales to 1)")
    return spread


def exact_attention_report(encoders: dict, env_kwargs: dict, *, num_states: int, max_distance: int = 8,
                           cells_per_distance: int = 2, gamma: float = 0.75, seed: int = 123,
                           progress: bool = True) -> dict:
    """phi's obstacle attention beside the exact metric it is trained towards.

    In ``num_states`` random Nav2D states, ``cells_per_distance`` free cells at each L1
    distance 1..``max_distance`` from the agent get an obstacle; for each, the attention of psi
    and phi (:func:`obstacle_attention`) and the exact fixed point of eq. 2 built on psi
    (:func:`exact_obstacle_attention`, the mean reduction, ``gamma``). Each is given in units of
    its own mean distance between random states (psi's l1 for the exact metric, whose fixed point
    averages C), so the three compare directly. About 30 s per state on a 2-core CPU.
    """
    psi, phi = encoders["single_step"], encoders["multi_step"]
    env = Nav2DEnv(**env_kwargs, batch_size=(num_states,), seed=seed)
    td = env.reset()
    obstacles, agent, goal = td["observation"][:, 0] > 0, td["achieved_goal"], td["desired_goal"]
    masked = td["observation"].clone()
    masked[:, 2] = -1.0  # as in training
    scale = {}
    for kind, enc in (("single_step", psi), ("multi_step", phi)):
        z = encode(enc, masked)
        scale[kind] = float(torch.cdist(z, z, p=1).sum() / max(num_states * (num_states - 1), 1))
    learned = {kind: obstacle_attention(enc, obstacles, agent, goal) for kind, enc in encoders.items()}
    gen = torch.Generator().manual_seed(seed)
    rows = {d: {"exact": [], "single_step": [], "multi_step": []} for d in range(1, max_distance + 1)}
    for i in range(num_states):
        free = (~obstacles[i]).nonzero()
        dist = (free - agent[i]).abs().sum(-1)
        for d in rows:
            cand = free[(dist == d) & ~(free == goal[i]).all(-1)]
            if not len(cand):
                continue
            pick = cand[torch.randperm(len(cand), generator=gen)[:cells_per_distance]]
            exact = exact_obstacle_attention(psi, obstacles[i], agent[i], pick, gamma=gamma)
            rows[d]["exact"] += (exact / scale["single_step"]).tolist()
            for kind in encoders:
                rows[d][kind] += (learned[kind][i, pick[:, 0], pick[:, 1]] / scale[kind]).tolist()
    means = {key: [sum(rows[d][key]) / len(rows[d][key]) if rows[d][key] else math.nan for d in rows]
             for key in ("exact", *encoders)}
    lines = ["| L1 distance | exact metric on psi | phi | psi | exact / d=1 | phi / d=1 | psi / d=1 |",
             "|---|---|---|---|---|---|---|"]
    for j, d in enumerate(rows):
        lines.append(f"| {d} | " + " | ".join(f"{means[k][j]:.3g}" for k in ("exact", "multi_step", "single_step"))
                     + " | " + " | ".join(f"{means[k][j] / means[k][0]:.3f}" if means[k][0] else "nan"
                                          for k in ("exact", "multi_step", "single_step"))
                     + " |")
    table = "\n".join(lines)
    if progress:
        print(f"Obstacle attention against the exact metric ({num_states} states, in units of each "
              "representation's mean distance between random states):")
        print(table)
    by_distance = {k: [None if math.isnan(v) else v for v in values] for k, values in means.items()}
    return {"num_states": num_states, "by_distance": by_distance, "scale": scale, "table": table}


def analyse_run(run_dir, cfg: DictConfig | dict | None = None, *, device="cpu", progress: bool = True) -> dict:
    """Write ``attention.png``, ``attention_by_distance.png`` and ``corridor_tsne.png`` into
    ``run_dir`` and return (and save as ``analysis.json``) the numbers behind them; with
    ``progress``, print the attention table and the corridor ratios as they are computed.
    ``exact_states > 0`` (Nav2D) adds :func:`exact_attention_report` over that many states and
    Fig. 4's ratio for the exact metric in up to 4 clear corridors."""
    from sklearn.manifold import TSNE

    from torchrl_simmetric.pretrain import ENCODER_KINDS, load_encoder

    run_dir = Path(run_dir)
    opts = dict(DEFAULTS)
    if cfg is not None:
        opts.update({k: v for k, v in (OmegaConf.to_container(cfg) if isinstance(cfg, DictConfig) else cfg).items() if k in DEFAULTS})
    encoders = {kind: load_encoder(run_dir, kind, device=device) for kind in ENCODER_KINDS}
    exact_states = int(opts["exact_states"])
    if encoders["multi_step"].env["name"] == "point_mass":
        if exact_states > 0:
            raise ValueError("exact_states (--exact-states) needs a Nav2D run.")
        return analyse_point_mass_run(run_dir, encoders, opts, progress=progress)
    env_kwargs = dict(encoders["multi_step"].env["kwargs"])
    env_kwargs["layout"] = "random"
    size = int(env_kwargs["grid_size"])
    max_distance = min(int(opts["max_distance"]), 2 * (size - 1))

    # Fig. 3: attention in random states of the env the encoders were trained on.
    env = Nav2DEnv(**env_kwargs, batch_size=(int(opts["num_states"]),), seed=int(opts["seed"]))
    td = env.reset()
    obstacles, agent, goal = td["observation"][:, 0] > 0, td["achieved_goal"], td["desired_goal"]
    maps = {k: obstacle_attention(enc, obstacles, agent, goal) for k, enc in encoders.items()}
    profiles = {k: attention_by_distance(m, agent, max_distance) for k, m in maps.items()}
    _plot_attention(obstacles, agent, maps, run_dir / "attention.png")
    _plot_profile(profiles, run_dir / "attention_by_distance.png", max_distance)
    table = attention_table(profiles, max_distance)
    if progress:
        print("Obstacle attention by L1 distance from the agent (mean over states):")
        print(table)

    result: dict = {
        "attention_by_distance": {k: [None if math.isnan(v) else float(v) for v in p.tolist()] for k, p in profiles.items()},
        "attention_table": table,
        "latent_spread": _latent_spread(encoders, td["observation"], progress),
    }

    # Fig. 4: the corridor layout, for grids large enough to hold it.
    if size >= 8:
        obstacles_c, agent_c, block = corridor_states(
            int(opts["tsne_states"]), grid_size=size, num_obstacles=int(env_kwargs["num_obstacles"]),
            seed=int(opts["seed"]),
        )
        embeddings, distances = {}, {}
        for kind, enc in encoders.items():
            z = encode(enc, render_observation(obstacles_c, agent_c, None)).cpu().numpy()
            perplexity = max(5.0, min(30.0, (len(z) - 1) / 3))
            embeddings[kind] = TSNE(2, perplexity=perplexity, init="pca", random_state=int(opts["seed"])).fit_transform(z)
            distances[kind] = corridor_distances(enc, obstacles_c, agent_c, block)
        _plot_tsne(embeddings, block, run_dir / "corridor_tsne.png")
        result["corridor"] = distances
        if progress:
            for kind, dist in distances.items():
                print(
                    f"{NAMES[kind]}: latent change from one unreachable obstacle outside the "
                    f"corridor / from one obstacle blocking it = {dist['outside']:.4g} / "
                    f"{dist['blocking']:.4g} = {dist['ratio']:.3f}"
                )

    # What phi is trained towards, exactly (slow: opt-in).
    if exact_states > 0:
        result["exact_attention"] = exact_attention_report(
            encoders, env_kwargs, num_states=exact_states, seed=int(opts["seed"]), progress=progress
        )
        if size >= 8:
            obstacles_c, agent_c, block = corridor_states(
                64, grid_size=size, num_obstacles=int(env_kwargs["num_obstacles"]), seed=int(opts["seed"])
            )
            exact = exact_corridor_ratio(encoders["single_step"], obstacles_c, agent_c, block,
                                         max_states=min(4, exact_states))
            result["exact_attention"]["corridor"] = exact
            if progress:
                print(f"exact metric on psi: latent change from one unreachable obstacle outside the corridor / "
                      f"from one obstacle blocking it = {exact['outside']:.4g} / {exact['blocking']:.4g} = "
                      f"{exact['ratio']:.3f} ({exact['num_states']} clear corridors, "
                      f"{exact['cells_per_state']} cells of each kind)")
    atomic_write_json(run_dir / "analysis.json", result)
    return result


def analyse_point_mass_run(run_dir: Path, encoders: dict, opts: dict, *, progress: bool = True) -> dict:
    """Fig. 5 for a point-mass run: ``figure5.png`` (egocentric obstacle attention of psi and
    phi by the agent's direction of motion) and, in ``analysis.json``, the share of attention
    in the half-plane the agent moves towards. States: ``num_states`` arenas after 20 steps of
    the epsilon-greedy expert (epsilon 0.2), so that the agents are moving."""
    from torchrl_simmetric.analysis.point_mass import attention_by_motion, egocentric_attention, plot_figure5, towards_share
    from torchrl_simmetric.data import make_expert_policy
    from torchrl_simmetric.envs import EgocentricPointMassEnv

    kwargs = dict(encoders["multi_step"].env["kwargs"])
    env = EgocentricPointMassEnv(**kwargs, batch_size=(int(opts["num_states"]),), seed=int(opts["seed"]))
    with torch.random.fork_rng():  # the epsilon-greedy draws leave the caller's RNG alone
        torch.manual_seed(int(opts["seed"]))
        policy = make_expert_policy(env, 0.2)
        td = env.reset()
        for _ in range(20):  # finished episodes restart (at rest: left out of the motion groups)
            _, td = env.step_and_maybe_reset(policy(td))
    maps, shares = {}, {}
    for kind, enc in encoders.items():
        attention = egocentric_attention(
            enc, td["layout"], td["frame_positions"], view_size=env.view_size, image_size=env.image_size,
            agent_radius=env.physics["agent_radius"],
        )
        maps[NAMES[kind]] = attention_by_motion(attention, td["velocity"])
        shares[kind] = towards_share(attention, td["velocity"])
    plot_figure5(maps, run_dir / "figure5.png", title="obstacle attention by direction of motion")
    result = {
        "towards_share": shares, "num_states": int(opts["num_states"]),
        "latent_spread": _latent_spread(encoders, td["observation"], progress),
    }
    if progress:
        for kind, share in shares.items():
            print(f"{NAMES[kind]}: share of obstacle attention ahead of the motion = {share:.3f} (0.5: none)")
    atomic_write_json(run_dir / "analysis.json", result)
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Obstacle attention and corridor t-SNE of a pretraining run.")
    parser.add_argument("run_dir", help="out_dir of recipes/pretrain.py")
    parser.add_argument("--num-states", type=int, default=DEFAULTS["num_states"])
    parser.add_argument("--tsne-states", type=int, default=DEFAULTS["tsne_states"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--exact-states", type=int, default=0,
                        help="Nav2D: also compare phi's attention with the exact metric in this many states (~30 s each)")
    args = parser.parse_args(argv)
    analyse_run(args.run_dir, {"num_states": args.num_states, "tsne_states": args.tsne_states,
                               "exact_states": args.exact_states}, device=args.device)
    print(f"wrote the figures and analysis.json to {args.run_dir}")
