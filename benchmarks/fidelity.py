"""The fidelity yardstick of finished pretraining runs, one line each (the fidelity study's variant table).

    python benchmarks/fidelity.py RUN [RUN ...] [--states 8] [--cells 4]
    python benchmarks/fidelity.py RUN [RUN ...] --steps   # the yardstick against phi's steps

For each run folder with a trained phi, runs :func:`torchrl_simmetric.analysis.report.analyse_run`
with the yardstick over ``--states`` states x ``--cells`` cells per L1 distance (Fig. 3 on 16
states, a small t-SNE), writes its ``analysis.json`` and prints phi / exact at L1 1 / 3 / 6 / 8,
the worst |log2| over 1-6, far / near and Fig. 4's ratios. Runs that already hold an
``analysis.json`` with a yardstick are read, not recomputed (``--force`` recomputes).
``--steps`` prints, instead, one line per step of each run's ``yardstick_steps.json`` (recorded
while phi trained, ``analysis.yardstick_every``): phi / exact at every L1 distance 1-8, worst
|log2|, far / near and Fig. 4's ratio.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from torchrl_simmetric.analysis.probe import HISTORY_FILE
from torchrl_simmetric.analysis.report import analyse_run


def line(name: str, y: dict, seconds: float | None = None) -> str:
    r = y["ratio"]
    text = (
        f"{name}: phi/exact at L1 1/3/6/8 {r[0]:.2f} / {r[2]:.2f} / {r[5]:.2f} / {r[7]:.2f}; worst |log2| (1-6) "
        f"{y['worst_abs_log2']:.2f}; far/near phi {y['phi_far_near']:.3f} (exact {y['exact_far_near']:.3f}); "
        f"Fig. 4 ratio phi {y['corridor']['phi']:.3f} (exact {y['corridor']['exact']:.3f})"
    )
    return text if seconds is None else f"{text}; {seconds:.0f} s"


def step_lines(run: Path) -> list[str]:
    """One line per step of ``run``'s probe history (``yardstick_steps.json``)."""
    path = run / HISTORY_FILE
    if not path.exists():
        return [f"{run.name}: no {HISTORY_FILE} (analysis.yardstick_every=0?)"]
    history = json.loads(path.read_text())
    lines = [f"{run.name}: step | phi/exact at L1 1-8 | worst |log2| (1-6) | far/near | Fig. 4 ratio"]
    for step, e in history["steps"].items():
        ratio = " / ".join("n/a" if r is None else f"{r:.2f}" for r in e["ratio"])
        fig4 = "n/a" if e["corridor_ratio"] is None else f"{e['corridor_ratio']:.3f}"
        lines.append(f"  {step} | {ratio} | {e['worst_abs_log2']:.2f} | {e['phi_far_near']:.3f} | {fig4}")
    return lines


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--states", type=int, default=8)
    parser.add_argument("--cells", type=int, default=4)
    parser.add_argument("--force", action="store_true")
    parser.add_argument("--steps", action="store_true", help="print each run's yardstick against steps")
    args = parser.parse_args(argv)
    for run in map(Path, args.runs):
        if args.steps:
            print("\n".join(step_lines(run)))
            continue
        if not (run / "multi_step_encoder.pt").exists():
            print(f"{run.name}: no trained phi yet")
            continue
        cached = run / "analysis.json"
        if cached.exists() and not args.force and "yardstick" in (data := json.loads(cached.read_text())):
            print(line(run.name, data["yardstick"]))
            continue
        started = time.perf_counter()
        result = analyse_run(
            run,
            {"num_states": 16, "tsne_states": 60, "exact_states": args.states, "exact_cells_per_distance": args.cells},
            progress=False,
        )
        print(line(run.name, result["yardstick"], time.perf_counter() - started), flush=True)


if __name__ == "__main__":
    main()
