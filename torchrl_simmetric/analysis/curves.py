"""Learning curves over seeds (paper Fig. 2): mean with one standard error, and the table."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["LEGEND", "aggregate", "load_histories", "plot_figure2", "results_table", "summarise"]

#: The paper's legend names (Fig. 2).
LEGEND = {
    "multi_step": "Multi-step",
    "single_step": "Single-step",
    "autoencoder": "Autoencoder",
    "none": "No pretraining",
}


def load_histories(sweep_dir: str | Path) -> dict[str, list[list[dict]]]:
    """``{init: [history of each seed]}`` from the run folders of a DQN sweep (each with a
    ``summary.json`` naming its ``init`` and a ``history.json``)."""
    runs: dict[str, list[list[dict]]] = {}
    for summary_path in sorted(Path(sweep_dir).glob("*/summary.json")):
        summary = json.loads(summary_path.read_text())
        history = json.loads((summary_path.parent / "history.json").read_text())
        runs.setdefault(summary["init"], []).append(history)
    if not runs:
        raise FileNotFoundError(f"no DQN runs (*/summary.json) under {sweep_dir}.")
    return runs


def _curve(history: list[dict], key: str, grid: np.ndarray) -> np.ndarray:
    steps = np.array([row["env_steps"] for row in history], dtype=float)
    values = np.array([row[key] for row in history], dtype=float)
    return np.interp(grid, np.concatenate([[0.0], steps]), np.concatenate([[0.0], values]))


def aggregate(runs: dict[str, list[list[dict]]], key: str = "success_rate", points: int = 50) -> dict:
    """Curves of every seed on a shared step grid: ``{init: {"steps", "curves" [S, P],
    "mean", "se"}}`` (se: standard error over seeds, 0 for one seed)."""
    last = min(max(row["env_steps"] for row in h) for seeds in runs.values() for h in seeds)
    grid = np.linspace(0, last, points + 1)[1:]
    out = {}
    for init, seeds in runs.items():
        curves = np.stack([_curve(h, key, grid) for h in seeds])
        se = curves.std(0, ddof=1) / math.sqrt(len(seeds)) if len(seeds) > 1 else np.zeros(len(grid))
        out[init] = {"steps": grid, "curves": curves, "mean": curves.mean(0), "se": se}
    return out


def _mean_se(values) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    finite = values[np.isfinite(values)]
    if len(finite) == 0:
        return float("nan"), float("nan")
    se = finite.std(ddof=1) / math.sqrt(len(finite)) if len(finite) > 1 else 0.0
    return float(finite.mean()), float(se)


def summarise(curves: dict, at_fractions=(0.25, 0.5, 1.0), thresholds=(0.5, 0.9)) -> dict:
    """Per init: success at fixed step counts, steps to reach each threshold (seeds that never
    reach it are counted in ``reached``), and the normalised area under the curve; each as
    mean and standard error over seeds."""
    table = {}
    for init, c in curves.items():
        steps, per_seed = c["steps"], c["curves"]
        row = {"seeds": len(per_seed)}
        for frac in at_fractions:
            i = max(0, int(round(frac * len(steps))) - 1)
            row[f"success_at_{int(steps[i])}"] = _mean_se(per_seed[:, i])
        for thr in thresholds:
            hit = [steps[np.argmax(s >= thr)] if (s >= thr).any() else np.nan for s in per_seed]
            row[f"steps_to_{int(thr * 100)}"] = _mean_se(hit)
            row[f"reached_{int(thr * 100)}"] = int(np.isfinite(hit).sum())
        row["auc"] = _mean_se(per_seed.mean(1))
        table[init] = row
    return table


def results_table(table: dict) -> str:
    """The summary as a markdown table (mean +- standard error)."""
    inits = [k for k in LEGEND if k in table] + [k for k in table if k not in LEGEND]
    columns = [k for k in table[inits[0]] if k != "seeds"]
    lines = ["| init | seeds | " + " | ".join(columns) + " |", "|" + "---|" * (len(columns) + 2)]
    for init in inits:
        cells = []
        for col in columns:
            value = table[init][col]
            cells.append(f"{value[0]:.3g} +- {value[1]:.2g}" if isinstance(value, tuple) else str(value))
        lines.append(f"| {LEGEND.get(init, init)} | {table[init]['seeds']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_figure2(curves: dict, path: str | Path, title: str = "Nav2D") -> None:
    """Success rate against env steps, mean and one standard error over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for init in [k for k in LEGEND if k in curves] + [k for k in curves if k not in LEGEND]:
        c = curves[init]
        ax.plot(c["steps"], c["mean"], label=LEGEND.get(init, init))
        ax.fill_between(c["steps"], c["mean"] - c["se"], c["mean"] + c["se"], alpha=0.25)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
