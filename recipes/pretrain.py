"""Pretrain the single-step encoder psi (inverse dynamics) and the multi-step encoder phi
(recursive state similarity metric), then analyse what they attend to.

    python recipes/pretrain.py [dataset=DATASET_DIR] out_dir=RUN_DIR [preset=paper] [resume=true]

Load the encoders with ``torchrl_simmetric.load_encoder(RUN_DIR, "single_step" | "multi_step")``.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_simmetric.analysis.probe import yardstick_hooks
from torchrl_simmetric.analysis.report import analyse_run, analysis_options
from torchrl_simmetric.config import run_pretraining_from_config
from torchrl_simmetric.folders import finished_summary, stamp_summary
from torchrl_simmetric.utils import atomic_write_json


def pretrain_and_analyse(cfg: DictConfig) -> dict:
    """The recipe: the two encoders, then (``analysis.enabled``) what they attend to, recorded
    in the run's ``summary.json``; returns the summary."""
    started = time.perf_counter()
    if cfg.resume:  # a finished run with these settings: nothing to do (reproduce.py relies on it)
        done = finished_summary(cfg.out_dir, "pretrain", OmegaConf.to_container(cfg, resolve=True))
        if done is not None:
            print(f"{cfg.out_dir} holds this run, finished: nothing to do", flush=True)
            return done
    # 1. data (a dataset folder, or one collected first), 2. psi by inverse dynamics,
    # 3. phi by the recursive metric on frozen psi: torchrl_simmetric.pretrain.run_pretraining.
    # With analysis.yardstick_every, phi is measured against the exact metric as it trains.
    every = int(cfg.analysis.get("yardstick_every") or 0) if cfg.analysis.enabled else 0
    hooks = yardstick_hooks(every, analysis_options(cfg.analysis)) if every > 0 else None
    summary = run_pretraining_from_config(cfg, write_summary=not cfg.analysis.enabled, phi_hooks=hooks)
    if not cfg.analysis.enabled:
        return summary
    # 4. Attention maps, the corridor and the yardstick (paper Sec. 5.4), into the run folder.
    run_dir = Path(cfg.out_dir)
    analysis = analyse_run(run_dir, cfg.analysis, device=summary["device"], progress=True)  # where psi, phi trained
    # 5. The summary, with the analysis and the whole wall time (written once, at the end: a
    # run without summary.json is unfinished for recipes/reproduce.py).
    head = {key: value for key, value in summary.items() if key not in ("wall_s", "config")}
    wall_s = round(time.perf_counter() - started, 1)
    summary = stamp_summary(run_dir, {**head, "analysis": analysis, "wall_s": wall_s, "config": summary["config"]})
    atomic_write_json(run_dir / "summary.json", summary)
    return summary


@hydra.main(config_path="../configs", config_name="pretrain", version_base="1.3")
def main(cfg: DictConfig) -> None:
    summary = pretrain_and_analyse(cfg)
    ss, ms = summary["single_step"], summary["multi_step"]
    print(
        f"single-step: accuracy {ss.get('accuracy', float('nan')):.3f} after {ss['steps']} steps"
        f"{' (stop_accuracy reached)' if ss.get('stopped_early') else ''}; "
        f"multi-step: loss_metric {ms.get('loss_metric', float('nan')):.4g} after {ms['steps']} steps; "
        f"{summary['wall_s']:.0f} s"
    )
    print(f"wrote encoders, logs, figures and summary.json to {cfg.out_dir}")


if __name__ == "__main__":
    main()
