"""psi's plateau at chance accuracy in finished pretraining runs, one line each.

    python benchmarks/psi_plateau.py RUN [RUN ...] [--json PATH]

For each run folder, reads the inverse model's accuracy per logging window
(``logs/pretrain/scalars/single_step/accuracy.csv``, one row every ``log_every`` steps) and
prints the first logged step whose window accuracy is above ``--left`` (0.3: psi has left
chance, 0.25 with four actions), the first at or above ``--reached`` (0.97), the steps psi
trained and its final accuracy, with the single-step settings, encoder init and seed of the
run's ``config.yaml``. A run that never got there reads ``null``. ``--json`` writes the figures,
keyed by the run folder's name (name folders without dots, so that a docs page can address them).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import yaml
from record import add_json_option, run_args, write_record

#: Where the CSV logger writes psi's accuracy in a run folder.
ACCURACY_CSV = Path("logs") / "pretrain" / "scalars" / "single_step" / "accuracy.csv"


def accuracy_curve(run: Path) -> list[tuple[int, float]]:
    """``(step, window accuracy)`` rows of ``run``'s psi stage."""
    path = run / ACCURACY_CSV
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: is {run} a pretraining run folder with logger=csv?")
    with path.open() as f:
        return [(int(float(step)), float(value)) for step, value in csv.reader(f) if step]


def first_step(curve: list[tuple[int, float]], threshold: float, *, strict: bool) -> int | None:
    """The first logged step above (``strict``) or at ``threshold``; None if none is."""
    return next((step for step, acc in curve if (acc > threshold if strict else acc >= threshold)), None)


def plateau(run: Path, left: float = 0.3, reached: float = 0.97) -> dict:
    """The plateau figures of one run folder (see the module docstring)."""
    curve = accuracy_curve(run)
    if not (run / "config.yaml").exists():
        raise FileNotFoundError(f"{run / 'config.yaml'} does not exist: is {run} a pretraining run folder?")
    config = yaml.safe_load((run / "config.yaml").read_text())
    single = config.get("single_step", {})
    return {
        "left_chance": first_step(curve, left, strict=True),
        "reached": first_step(curve, reached, strict=False),
        "steps": curve[-1][0] if curve else 0,
        "final_accuracy": curve[-1][1] if curve else None,
        "lr": single.get("lr"),
        "head_inputs": single.get("head_inputs"),
        "forward_coef": single.get("forward_coef"),
        "encoder": {key: config.get("encoder", {}).get(key) for key in ("init", "data_init", "coordinates")},
        "seed": config.get("seed"),
        "grid_size": config.get("env", {}).get("grid_size"),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--left", type=float, default=0.3, help="window accuracy above which psi has left chance")
    parser.add_argument("--reached", type=float, default=0.97, help="window accuracy that ends the plateau study")
    add_json_option(parser)
    args = parser.parse_args(argv)
    runs = {}
    for run in args.runs:
        if "." in run.name:
            parser.error(f"run folder {run.name!r} has a dot in its name: rename it (a docs key splits on dots)")
        fig = runs[run.name] = plateau(run, args.left, args.reached)
        print(
            f"{run.name}: left chance at {fig['left_chance']}, {args.reached:g} at {fig['reached']}, "
            f"{fig['steps']} steps, final {fig['final_accuracy'] or float('nan'):.3f} "
            f"(lr {fig['lr']}, head {fig['head_inputs']}, forward {fig['forward_coef']}, "
            f"init {fig['encoder']['init']}, seed {fig['seed']}, {fig['grid_size']} x {fig['grid_size']})"
        )
    if args.json:
        figures = {"args": {**run_args(args), "runs": [str(r) for r in args.runs]}, "runs": runs}
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
