"""Figures and numbers for a pretraining run (paper Sec. 5.4): obstacle attention (Fig. 3) and
the corridor t-SNE (Fig. 4) for Nav2D, attention by direction of motion (Fig. 5) for the point
mass. Also a command line::

    python -m torchrl_simmetric.analysis RUN_DIR [--num-states 64] [--tsne-states 600] [--exact-states 8]

Nav2D runs also get the yardstick of phi's fidelity (:func:`yardstick_report`): phi's obstacle
attention over that of the exact metric it is trained towards.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchrl_simmetric.analysis.attention import (  # noqa: E402
    attention_by_distance,
    distractor_attention,
    encode,
    latent_spread,
    obstacle_attention,
)
from torchrl_simmetric.analysis.corridor import corridor_distances, corridor_states, exact_corridor_ratio  # noqa: E402
from torchrl_simmetric.analysis.exact_metric import summarise_yardstick, yardstick_of  # noqa: E402
from torchrl_simmetric.analysis.invariance import invariance_score, invariance_states, metric_invariance  # noqa: E402
from torchrl_simmetric.analysis.point_mass import (  # noqa: E402
    attention_by_motion,
    egocentric_attention,
    plot_figure5,
    towards_share,
)
from torchrl_simmetric.analysis.probe import (  # noqa: E402
    HISTORY_FILE,
    REFERENCE_FILE,
    cached_reference,
    run_metric,
    yardstick_max_distance,
    yardstick_states,
)
from torchrl_simmetric.data import make_expert_policy  # noqa: E402
from torchrl_simmetric.envs import EgocentricPointMassEnv, Nav2DEnv  # noqa: E402
from torchrl_simmetric.envs.grid import render_observation  # noqa: E402
from torchrl_simmetric.modules.io import ENCODER_KINDS, load_encoder  # noqa: E402
from torchrl_simmetric.utils import atomic_write_json  # noqa: E402

__all__ = [
    "analyse_point_mass_run",
    "analyse_run",
    "analysis_options",
    "attention_table",
    "main",
    "plot_yardstick_steps",
    "print_yardstick",
    "yardstick_report",
    "yardstick_table",
]

NAMES = {"single_step": "single-step (psi)", "multi_step": "multi-step (phi)", "autoencoder": "autoencoder"}
DEFAULTS = {
    "num_states": 64,
    "tsne_states": 600,
    "max_distance": 8,
    "seed": 123,
    "exact_states": 8,
    "exact_cells_per_distance": 4,
    "invariance_states": 256,
    "invariance_walks": 16,
}


def analysis_options(options: Mapping | None = None) -> dict:
    """:data:`DEFAULTS` updated by ``options``' keys among them (other keys are ignored)."""
    return {**DEFAULTS, **{k: v for k, v in (options or {}).items() if k in DEFAULTS}}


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


def _plot_attention(
    obstacles, agent, maps: dict[str, torch.Tensor], path: Path, examples: int = 4, what: str = "Obstacle"
) -> None:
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
    fig.suptitle(f"{what} attention (white = large change of the representation)")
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
        print(
            "Latent spread (std of each latent dimension over the states, mean over dimensions): "
            + ", ".join(f"{NAMES[k]} {v:.3g}" for k, v in spread.items())
            + " (recipes/dqn_her.py latent_scale=unit rescales to 1)"
        )
    return spread


def plot_yardstick_steps(history: Mapping, path: str | Path) -> None:
    """``yardstick_steps.png``: phi / exact per L1 distance against steps (left; 0.5-2 shaded:
    within 2x) and the worst ``|log2|``, far / near and Fig. 4 ratio against steps with their
    targets (right)."""
    steps = sorted(int(s) for s in history["steps"])
    entries = [history["steps"][str(s)] for s in steps]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    distances = len(entries[0]["ratio"])
    cmap = plt.get_cmap("viridis")
    for j in range(distances):
        values = [math.nan if e["ratio"][j] is None else e["ratio"][j] for e in entries]
        left.plot(steps, values, marker=".", color=cmap(j / max(1, distances - 1)), label=f"L1 {j + 1}")
    left.axhspan(0.5, 2.0, color="0.85", zorder=0)
    left.set_yscale("log")
    left.set_xlabel("phi steps")
    left.set_ylabel("phi / exact attention")
    left.legend(fontsize=7, ncol=2)
    for key, label, target in (
        ("worst_abs_log2", "worst |log2| (L1 1-6), target 1", 1.0),
        ("phi_far_near", "far / near (L1 6-8 / 1), target 0.1", 0.1),
        ("corridor_ratio", "Fig. 4 outside / blocking, target 0.05", 0.05),
    ):
        values = [math.nan if e[key] is None else e[key] for e in entries]
        (line,) = right.plot(steps, values, marker=".", label=label)
        right.axhline(target, color=line.get_color(), ls=":", lw=1)
    right.set_yscale("log")
    right.set_xlabel("phi steps")
    right.legend(fontsize=7)
    for ax in (left, right):
        ax.grid(alpha=0.3)
    _save(fig, Path(path))


def yardstick_table(summary: dict, num_cells, excluded) -> str:
    """The per-distance numbers of :func:`summarise_yardstick` (markdown)."""

    def fmt(v, spec=".3g"):
        return "-" if v is None else format(v, spec)

    lines = ["| L1 | cells (excluded) | exact rel | phi rel | psi rel | phi/exact |", "|---|---|---|---|---|---|"]
    for j in range(len(summary["ratio"])):
        values = [fmt(summary[k][j]) for k in ("exact_rel", "phi_rel", "psi_rel")] + [fmt(summary["ratio"][j], ".3f")]
        lines.append(f"| {j + 1} | {int(num_cells[j])} ({int(excluded[j])}) | " + " | ".join(values) + " |")
    return "\n".join(lines)


def yardstick_report(
    encoders: dict,
    env_kwargs: dict,
    *,
    num_states: int,
    max_distance: int = 8,
    cells_per_distance: int = 4,
    gamma: float = 0.75,
    action_reduction: str = "mean",
    seed: int = 123,
    corridor_phi: dict | None = None,
    reference_path: str | Path | None = None,
) -> dict:
    """The yardstick of phi's fidelity: its obstacle attention over that of the exact fixed
    point of eq. 2 on psi, both in units of a one-cell move of the agent
    (:func:`fidelity_yardstick`, :func:`summarise_yardstick`), in ``num_states`` random Nav2D
    states, beside Fig. 4's outside / blocking ratio of phi (``corridor_phi``, from
    :func:`corridor_distances`) and of the exact metric (:func:`exact_corridor_ratio`, up to 4
    clear corridors). A few seconds per state on a 10 x 10 grid (2-core CPU); with
    ``reference_path``, the exact side is read from (or saved to) that file
    (:func:`~torchrl_simmetric.analysis.probe.cached_reference`)."""
    started = time.perf_counter()
    psi, phi = encoders["single_step"], encoders["multi_step"]
    obstacles, agent, goal = yardstick_states(env_kwargs, num_states, seed)
    reference = cached_reference(  # = fidelity_yardstick's solve, shared through the file
        reference_path,
        psi,
        obstacles,
        agent,
        goal,
        max_distance=max_distance,
        cells_per_distance=cells_per_distance,
        gamma=gamma,
        action_reduction=action_reduction,
        seed=seed,
    )
    raw = yardstick_of(reference, phi)
    summary = summarise_yardstick(raw["exact_rel"], raw["phi_rel"], raw["psi_rel"])
    record = {
        "num_states": num_states,
        "cells_per_distance": cells_per_distance,
        "gamma": gamma,
        "action_reduction": action_reduction,
        "distances": list(range(1, max_distance + 1)),
        **summary,
        "num_cells": raw["num_cells"].tolist(),
        "excluded": raw["excluded"].tolist(),
        "per_state": {
            k: [[None if math.isnan(v) else v for v in row] for row in raw[k].tolist()]
            for k in ("exact_rel", "phi_rel", "psi_rel")
        },
    }
    record["corridor"] = _corridor_record(psi, env_kwargs, corridor_phi, num_states, gamma, action_reduction, seed)
    record["seconds"] = round(time.perf_counter() - started, 1)
    record["table"] = yardstick_table(summary, raw["num_cells"], raw["excluded"])
    return record


def _corridor_record(psi, env_kwargs, corridor_phi, num_states, gamma, action_reduction, seed) -> dict:
    """Fig. 4's outside / blocking ratio of phi (given) and of the exact metric on psi (up to 4
    clear corridors; grids of 8 cells and more)."""
    size = int(env_kwargs["grid_size"])
    corridor = {"phi": None if corridor_phi is None else corridor_phi["ratio"], "exact": None}
    if size >= 8:
        obstacles_c, agent_c, block = corridor_states(
            64, grid_size=size, num_obstacles=int(env_kwargs["num_obstacles"]), seed=seed
        )
        exact = exact_corridor_ratio(
            psi,
            obstacles_c,
            agent_c,
            block,
            max_states=min(4, num_states),
            gamma=gamma,
            action_reduction=action_reduction,
        )
        corridor.update(exact=exact["ratio"], exact_detail=exact)
    return corridor


def print_yardstick(record: dict) -> None:
    """Print a :func:`yardstick_report` record: the table and the summary line."""

    def fmt(v, spec=".3g"):
        return "n/a" if v is None else format(v, spec)

    corridor = record["corridor"]
    print(
        f"Yardstick of phi's fidelity: obstacle attention of phi and of the exact metric on psi (eq. 2, "
        f"gamma={record['gamma']}, {record['action_reduction']}), each in units of its distance to the same state "
        f"with the agent moved one cell; geometric means over {record['num_states']} states, up to "
        f"{record['cells_per_distance']} cells per distance (excluded: exact attention ~0):"
    )
    print(record["table"])
    print(
        f"worst |log2(phi/exact)| over L1 1-6: {fmt(record['worst_abs_log2'], '.3f')} (at L1 "
        f"{record['worst_distance']}; <= 1: within 2x everywhere) | corridor outside/blocking: phi "
        f"{fmt(corridor['phi'])}, exact {fmt(corridor['exact'])} | far/near (L1 6-8 / L1 1): phi "
        f"{fmt(record['phi_far_near'])} (target <= 0.1), exact {fmt(record['exact_far_near'])} | "
        f"{record['seconds']} s"
    )


def analyse_run(run_dir, options: Mapping | None = None, *, device="cpu", progress: bool = True) -> dict:
    """Write ``attention.png``, ``attention_by_distance.png`` and ``corridor_tsne.png`` into
    ``run_dir`` and return (and save as ``analysis.json``) the numbers behind them; with
    ``progress``, print the attention table and the corridor ratios as they are computed.
    ``exact_states > 0`` (Nav2D; ignored for the point mass) adds, under ``"yardstick"``,
    :func:`yardstick_report` over that many states with ``exact_cells_per_distance`` cells per
    distance, with the run's ``multi_step.gamma`` and ``action_reduction`` (``config.yaml``).
    ``options``: any of :data:`DEFAULTS`' keys (other keys are ignored)."""

    run_dir = Path(run_dir)
    opts = analysis_options(options)
    encoders = {  # psi and phi; the autoencoder where the run trained one
        kind: load_encoder(run_dir, kind, device=device)
        for kind in ENCODER_KINDS
        if kind != "autoencoder" or (run_dir / "autoencoder_encoder.pt").exists()
    }
    exact_states = int(opts["exact_states"])
    if encoders["multi_step"].env["name"] == "point_mass":  # the yardstick needs a tabular MDP: none here
        return analyse_point_mass_run(run_dir, encoders, opts, progress=progress)
    env_kwargs = dict(encoders["multi_step"].env["kwargs"])
    env_kwargs["layout"] = "random"
    size = int(env_kwargs["grid_size"])
    max_distance = yardstick_max_distance(opts["max_distance"], size)

    # Fig. 3: attention in random states of the env the encoders were trained on.
    env = Nav2DEnv(**env_kwargs, batch_size=(int(opts["num_states"]),), seed=int(opts["seed"]))
    td = env.reset()
    obstacles, agent, goal = td["observation"][:, 0] > 0, td["achieved_goal"], td["desired_goal"]
    # float32 throughout: bf16 rounding of the latents is of the order of one obstacle's effect
    # (on a 10 x 10 run: a median 14% (psi) and 4% (phi) per cell, +5-7% on psi's far rings),
    # and bf16 is no faster than float32 on a CPU without native bf16.
    maps = {k: obstacle_attention(enc, obstacles, agent, goal, autocast=False) for k, enc in encoders.items()}
    profiles = {k: attention_by_distance(m, agent, max_distance) for k, m in maps.items()}
    _plot_attention(obstacles, agent, maps, run_dir / "attention.png")
    _plot_profile(profiles, run_dir / "attention_by_distance.png", max_distance)
    table = attention_table(profiles, max_distance)
    if progress:
        print("Obstacle attention by L1 distance from the agent (mean over states):")
        print(table)

    result: dict = {
        "attention_by_distance": {
            k: [None if math.isnan(v) else float(v) for v in p.tolist()] for k, p in profiles.items()
        },
        "attention_table": table,
        "latent_spread": _latent_spread(encoders, td["observation"], progress),
    }

    # What the agent cannot affect: the invariance score and Fig. 3 for a distractor.
    if int(env_kwargs.get("distractors", 0)) or float(env_kwargs.get("distractor_noise", 0.0)):
        result["invariance"] = _invariance(encoders, env_kwargs, opts, run_dir, (obstacles, agent), progress)

    # Fig. 4: the corridor layout, for grids large enough to hold it.
    if size >= 8:
        result["corridor"] = _figure4(encoders, env_kwargs, opts, run_dir, progress)

    # The yardstick: phi against the exact fixed point of eq. 2 it is trained towards.
    if exact_states > 0:
        gamma, reduction = run_metric(run_dir)
        result["yardstick"] = yardstick_report(
            encoders,
            env_kwargs,
            num_states=exact_states,
            max_distance=max_distance,
            cells_per_distance=int(opts["exact_cells_per_distance"]),
            gamma=gamma,
            action_reduction=reduction,
            seed=int(opts["seed"]),
            corridor_phi=result.get("corridor", {}).get("multi_step"),
            reference_path=run_dir / REFERENCE_FILE,
        )
        if progress:
            print_yardstick(result["yardstick"])
    # The yardstick against phi's steps, where the run measured it (analysis.yardstick_every).
    if (run_dir / HISTORY_FILE).exists():
        history = json.loads((run_dir / HISTORY_FILE).read_text())
        plot_yardstick_steps(history, run_dir / "yardstick_steps.png")
        result["yardstick_steps"] = history
    atomic_write_json(run_dir / "analysis.json", result)
    return result


def _invariance(encoders: dict, env_kwargs: dict, opts: dict, run_dir: Path, world, progress: bool) -> dict:
    """Each encoder's invariance score, the metric's own on the run's psi (a coupled-walk upper
    bound, :func:`~torchrl_simmetric.analysis.invariance.metric_invariance`) and the distractor
    attention maps (``distractor_attention.png``)."""
    seed = int(opts["seed"])
    states = invariance_states(env_kwargs, int(opts["invariance_states"]), seed=seed)
    out = {kind: invariance_score(enc, states, seed=seed) for kind, enc in encoders.items()}
    gamma, _ = run_metric(run_dir)
    out["metric_on_psi"] = metric_invariance(
        encoders["single_step"], states, gamma=gamma, walks=int(opts["invariance_walks"]), seed=seed
    )
    obstacles, agent = world
    maps = {kind: distractor_attention(enc, obstacles, agent, autocast=False) for kind, enc in encoders.items()}
    _plot_attention(obstacles, agent, maps, run_dir / "distractor_attention.png", what="Distractor")
    max_distance = yardstick_max_distance(opts["max_distance"], obstacles.shape[-1])
    out["distractor_attention_by_distance"] = {
        kind: [None if math.isnan(v) else float(v) for v in attention_by_distance(m, agent, max_distance).tolist()]
        for kind, m in maps.items()
    }
    if progress:
        print("Invariance (latent change when only the distractors are redrawn / when the agent moves one cell):")
        for kind in encoders:
            print(f"  {NAMES.get(kind, kind):<20} {out[kind]['score']:.3f}")
        print(f"  {'exact metric on psi':<20} {out['metric_on_psi']['score']:.3f} (coupled-walk upper bound)")
    return out


def _figure4(encoders: dict, env_kwargs: dict, opts: dict, run_dir: Path, progress: bool) -> dict:
    """Fig. 4: ``corridor_tsne.png`` (the t-SNE of each encoder's latents of corridor states)
    and each encoder's outside / blocking latent change (:func:`corridor_distances`)."""
    from sklearn.manifold import TSNE  # slow to import: only when needed

    obstacles_c, agent_c, block = corridor_states(
        int(opts["tsne_states"]),
        grid_size=int(env_kwargs["grid_size"]),
        num_obstacles=int(env_kwargs["num_obstacles"]),
        seed=int(opts["seed"]),
    )
    embeddings, distances = {}, {}
    for kind, enc in encoders.items():
        z = encode(enc, render_observation(obstacles_c, agent_c, None), autocast=False).cpu().numpy()
        perplexity = max(5.0, min(30.0, (len(z) - 1) / 3))
        tsne = TSNE(2, perplexity=perplexity, init="pca", random_state=int(opts["seed"]))
        embeddings[kind] = tsne.fit_transform(z)
        distances[kind] = corridor_distances(enc, obstacles_c, agent_c, block, autocast=False)
    _plot_tsne(embeddings, block, run_dir / "corridor_tsne.png")
    if progress:
        for kind, dist in distances.items():
            print(
                f"{NAMES[kind]}: latent change from one unreachable obstacle outside the "
                f"corridor / from one obstacle blocking it = {dist['outside']:.4g} / "
                f"{dist['blocking']:.4g} = {dist['ratio']:.3f}"
            )
    return distances


def analyse_point_mass_run(run_dir: Path, encoders: dict, opts: dict, *, progress: bool = True) -> dict:
    """Fig. 5 for a point-mass run: ``figure5.png`` (egocentric obstacle attention of psi and
    phi by the agent's direction of motion) and, in ``analysis.json``, the share of attention
    in the half-plane the agent moves towards. States: ``num_states`` arenas after 20 steps of
    the epsilon-greedy expert (epsilon 0.2), so that the agents are moving."""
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
            enc,
            td["layout"],
            td["frame_positions"],
            view_size=env.view_size,
            image_size=env.image_size,
            agent_radius=env.physics["agent_radius"],
        )
        maps[NAMES[kind]] = attention_by_motion(attention, td["velocity"])
        shares[kind] = towards_share(attention, td["velocity"])
    plot_figure5(maps, run_dir / "figure5.png", title="obstacle attention by direction of motion")
    result = {
        "towards_share": shares,
        "num_states": int(opts["num_states"]),
        "latent_spread": _latent_spread(encoders, td["observation"], progress),
    }
    if progress:
        for kind, share in shares.items():
            print(f"{NAMES[kind]}: share of obstacle attention ahead of the motion = {share:.3f} (0.5: none)")
    atomic_write_json(run_dir / "analysis.json", result)
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description="Obstacle attention, corridor t-SNE, the yardstick of phi's fidelity and (with distractors) "
        "the invariance score of a pretraining run."
    )
    parser.add_argument("run_dir", help="out_dir of recipes/pretrain.py")
    parser.add_argument("--num-states", type=int, default=DEFAULTS["num_states"])
    parser.add_argument("--tsne-states", type=int, default=DEFAULTS["tsne_states"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--exact-states",
        type=int,
        default=DEFAULTS["exact_states"],
        help="Nav2D: the yardstick of phi's fidelity to the exact metric in this many states "
        "(with 4 cells per distance ~4 s each on 10 x 10, ~30-80 s on 20 x 20, 2-core CPU; "
        "0: skip)",
    )
    parser.add_argument(
        "--cells-per-distance",
        type=int,
        default=DEFAULTS["exact_cells_per_distance"],
        help="yardstick: cells per L1 distance and state",
    )
    parser.add_argument(
        "--invariance-states",
        type=int,
        default=DEFAULTS["invariance_states"],
        help="an env with distractors: states of the invariance score",
    )
    parser.add_argument(
        "--invariance-walks",
        type=int,
        default=DEFAULTS["invariance_walks"],
        help="coupled walks per state of the exact metric's invariance on psi",
    )
    args = parser.parse_args(argv)
    analyse_run(
        args.run_dir,
        {
            "num_states": args.num_states,
            "tsne_states": args.tsne_states,
            "exact_states": args.exact_states,
            "exact_cells_per_distance": args.cells_per_distance,
            "invariance_states": args.invariance_states,
            "invariance_walks": args.invariance_walks,
        },
        device=args.device,
    )
    print(f"wrote the figures and analysis.json to {args.run_dir}")
