"""``recipes/reproduce.py``: the paper's Fig. 2 comparison as one command.

Each stage is the project's own recipe run as a subprocess with the same preset and env
overrides, so that the comparison is exactly what a user would get by hand: pretraining
(``recipes/pretrain.py``, which collects its dataset), then the DQN+HER runs for every init and
seed as one Hydra multirun (``recipes/dqn_her.py --multirun``, the joblib launcher by default,
``launcher=submitit_slurm`` on a cluster), then the
figure and the tables from the runs' histories.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

from torchrl_simmetric.analysis.curves import aggregate, load_histories, plot_figure2, results_table, summarise
from torchrl_simmetric.config import ReproduceSettings
from torchrl_simmetric.folders import open_run_folder
from torchrl_simmetric.utils import atomic_write_json, atomic_write_text

__all__ = ["run_reproduce"]

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def _run(cmd: list[str], threads: int | None = None) -> None:
    print("+ " + " ".join(cmd), flush=True)
    env = dict(os.environ)
    if threads is not None and "OMP_NUM_THREADS" not in env:
        # Parallel jobs that each spin the default number of OpenMP threads oversubscribe the
        # cores and slow every small tensor op down many times; give each job its share. A
        # caller's own OMP_NUM_THREADS wins (other work may share the cores).
        env["OMP_NUM_THREADS"] = str(threads)
    subprocess.run(cmd, check=True, env=env)


INITS = ("multi_step", "single_step", "autoencoder", "none")


def check_reproduce(settings: ReproduceSettings) -> None:
    """Refuse, before any stage runs, what would only fail after the pretraining."""
    s = settings
    unknown = [init for init in s.inits if init not in INITS]
    if unknown or not s.inits or len(set(s.inits)) != len(s.inits):
        raise ValueError(
            f"inits must be distinct names among {list(INITS)}, got {list(s.inits)}: e.g. inits=[multi_step,none]."
        )
    if not s.seeds or len(set(s.seeds)) != len(s.seeds) or any(seed < 0 for seed in s.seeds):
        raise ValueError(f"seeds must be distinct non-negative integers, got {list(s.seeds)}: e.g. seeds=[0,1,2].")
    if s.n_jobs < 1:
        raise ValueError(f"n_jobs must be >= 1, got {s.n_jobs} (parallel DQN runs on this machine).")
    trains_autoencoder = any(
        o.startswith("autoencoder.steps=") and o.split("=", 1)[1].strip() not in ("0", "0.0", "")
        for o in s.pretrain_overrides
    )
    if "autoencoder" in s.inits and not trains_autoencoder:
        raise ValueError(
            "inits=[..., autoencoder] needs the pretraining to train one: add autoencoder.steps=N to "
            """pretrain_overrides, e.g. 'pretrain_overrides=["autoencoder.steps=2000"]'."""
        )


def figure_title(settings: ReproduceSettings) -> str:
    """Fig. 2's title: the env, the preset and what sets the comparison apart (distractors, a
    pretraining per seed)."""
    notes = [f"{settings.preset} preset"]
    for override in settings.common:
        key, _, value = override.partition("=")
        if key == "env.distractors" and value not in ("0", ""):
            notes.append(f"{value} distractors")
        if key == "env.distractor_noise" and value not in ("0", "0.0", ""):
            notes.append(f"noise {value}")
    if settings.pretrain_per_seed:
        notes.append("a pretraining per seed")
    return f"{settings.env_name} ({', '.join(notes)})"


def run_reproduce(settings: ReproduceSettings) -> dict:
    """Pretraining, the DQN multirun over inits x seeds, then Fig. 2 and the tables, into
    ``settings.out_dir``; returns the table (per init: AUC, final success, their standard errors)."""
    s = settings
    check_reproduce(s)
    root = s.out_dir
    # A rerun continues the same comparison: the folder must hold one with the same settings
    # (more seeds or inits extend it; the pretraining stage checks its own, composed, settings).
    open_run_folder(root, "reproduce", yaml.safe_load(s.config_yaml), resume=True)
    common = list(s.common)

    # 1-2. Data and the two encoders: one pretraining, or one per DQN seed. Always run:
    # pretrain.py checks a finished folder against the settings these overrides compose
    # (refusing other ones before it writes anything) and returns at once when it holds this run.
    # Only a comparison of fresh encoders alone (inits=[none]) skips it: no run reads an encoder.
    pretrained = any(init != "none" for init in s.inits)
    for seed in (s.seeds if s.pretrain_per_seed else (s.seed,)) if pretrained else ():
        pretrain_dir = root / (f"pretrain_{seed}" if s.pretrain_per_seed else "pretrain")
        _run(
            [
                sys.executable,
                str(RECIPES / "pretrain.py"),
                *common,
                f"seed={seed}",
                f"out_dir={pretrain_dir}",
                f"resume={str((pretrain_dir / 'config.yaml').exists()).lower()}",
                f"progress={str(s.progress).lower()}",
                *s.pretrain_overrides,
            ]
        )
    # each DQN run's encoders: Hydra resolves ${seed} to the run's seed
    encoder_path = f"{root}/pretrain_${{seed}}" if s.pretrain_per_seed else str(root / "pretrain")

    atomic_write_text(root / "config.yaml", s.config_yaml)

    # 3. DQN+HER for every init x seed, one Hydra multirun (resume=true: rerunning the command
    # continues killed runs from their checkpoints and only re-summarises finished ones).
    sweep = root / "dqn"
    inits = ",".join(s.inits)
    seeds = ",".join(str(seed) for seed in s.seeds)
    # joblib runs n_jobs here, each with its share of the cores; another launcher (a cluster's
    # submitit_slurm) takes its own options through dqn_overrides.
    local = s.launcher == "joblib"
    _run(
        [
            sys.executable,
            str(RECIPES / "dqn_her.py"),
            "--multirun",
            f"hydra/launcher={s.launcher}",
            *([f"hydra.launcher.n_jobs={s.n_jobs}"] if local else []),
            f"hydra.sweep.dir={root / '.hydra_sweep'}",
            *common,
            f"init={inits}",
            f"seed={seeds}",
            f"encoder_path={encoder_path}",
            f"out_dir={sweep}/${{init}}_${{seed}}",
            "resume=true",
            "progress=false",
            *s.dqn_overrides,
        ],
        threads=max(1, (os.cpu_count() or 1) // s.n_jobs) if local else None,
    )

    # 4. Figure 2 and the tables.
    runs = load_histories(sweep)
    curves = aggregate(runs, "success_rate")
    plot_figure2(curves, root / "figure2.png", title=figure_title(s))
    table = summarise(curves)
    markdown = results_table(table)
    atomic_write_text(root / "results.md", markdown + "\n")
    atomic_write_json(root / "results.json", {k: {c: v for c, v in row.items()} for k, row in table.items()})
    print(markdown)
    print(f"wrote figure2.png, results.md and results.json to {root}")
    return table
