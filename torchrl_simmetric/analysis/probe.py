"""The yardstick against training steps: phi measured against the exact fixed point of eq. 2
on its psi every few hundred steps of its stage, so that a run shows whether its budget
limits its fidelity.

The exact side (the solves) is computed once per run (:func:`yardstick_reference`); each
measurement then only encodes a few hundred images. :func:`yardstick_hooks` makes the hook for
``torchrl_simmetric.pretrain.run_pretraining(phi_hooks=...)``; ``recipes/pretrain.py`` turns it
on with ``analysis.yardstick_every``. The history goes to ``yardstick_steps.json`` in the run
folder (kept across ``resume=true``) and is drawn as ``yardstick_steps.png`` by
:func:`torchrl_simmetric.analysis.report.analyse_run`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
import yaml
from torch import nn

from torchrl_simmetric.analysis.corridor import MAX_CLEAR_STATES, corridor_distances, corridor_states
from torchrl_simmetric.analysis.exact_metric import (
    YARDSTICK_TOL,
    YardstickReference,
    summarise_yardstick,
    yardstick_of,
    yardstick_reference,
)
from torchrl_simmetric.envs import Nav2DEnv
from torchrl_simmetric.utils import atomic_save, atomic_write_json

__all__ = [
    "HISTORY_FILE",
    "REFERENCE_FILE",
    "YardstickProbe",
    "cached_reference",
    "run_metric",
    "yardstick_hooks",
    "yardstick_max_distance",
    "yardstick_states",
]

#: The probe's history in a run folder.
HISTORY_FILE = "yardstick_steps.json"
#: The exact side of the yardstick, solved once per run and read back by the probe on resume
#: and by the final analysis (:func:`cached_reference`).
REFERENCE_FILE = "yardstick_reference.pt"
#: Bump when what :func:`yardstick_reference` computes changes: older files are then solved again.
REFERENCE_FORMAT = 1


def yardstick_states(env_kwargs: Mapping, num_states: int, seed: int):
    """The yardstick's states: ``num_states`` random Nav2D states of the run's env (obstacles
    ``[N, H, W]``, agent ``[N, 2]``, goal ``[N, 2]``); the same for the probe and the analysis."""
    kwargs = {**env_kwargs, "layout": "random"}
    td = Nav2DEnv(**kwargs, batch_size=(num_states,), seed=seed).reset()
    return td["observation"][:, 0] > 0, td["achieved_goal"], td["desired_goal"]


def yardstick_max_distance(max_distance: int, grid_size: int) -> int:
    """The farthest L1 distance the yardstick takes on a ``grid_size`` grid: ``max_distance``,
    at most the grid's diameter."""
    return min(int(max_distance), 2 * (int(grid_size) - 1))


def _digest(tensors) -> str:
    """sha256 of the tensors' names, shapes, dtypes and bytes: equal exactly when they are."""
    h = hashlib.sha256()
    for name, t in tensors:
        t = t.detach().cpu().contiguous().reshape(-1)
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
        h.update(t.view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def cached_reference(
    path: str | Path | None,
    base_encoder: nn.Module,
    obstacles: torch.Tensor,
    agent: torch.Tensor,
    goal: torch.Tensor | None = None,
    **solve,
) -> YardstickReference:
    """:func:`yardstick_reference` (``solve``: its keywords), read from ``path`` when the file
    there was solved for the same psi (its weights, byte for byte), the same states and the same
    settings; otherwise solved and written there (atomically). ``path=None``, or an
    ``action_reduction`` that is not a name, solves without the file. The solve is the costly
    part of the yardstick (~40 s per state on 20 x 20): the probe and the final analysis of a
    run, and a second analysis of it, then share one."""
    reduction = solve.get("action_reduction", "mean")
    if path is None or not isinstance(reduction, str):
        return yardstick_reference(base_encoder, obstacles, agent, goal, **solve)
    path = Path(path)
    states = [("obstacles", obstacles), ("agent", agent)] + ([] if goal is None else [("goal", goal)])
    key = {
        "format": REFERENCE_FORMAT,
        "tol": YARDSTICK_TOL,
        "psi": _digest(sorted(base_encoder.state_dict().items())),
        "states": _digest(states),
        "solve": json.dumps({k: solve[k] for k in sorted(solve)}),
    }
    if path.exists():
        payload = torch.load(path, weights_only=True)
        if payload.get("key") == key:
            fields = payload["reference"]
            fields["states"] = tuple(None if st is None else tuple(st) for st in fields["states"])
            return YardstickReference(**fields)
    reference = yardstick_reference(base_encoder, obstacles, agent, goal, **solve)
    atomic_save({"key": key, "reference": dataclasses.asdict(reference)}, path)
    return reference


def run_metric(run_dir: Path) -> tuple[float, str]:
    """``multi_step.gamma`` and ``action_reduction`` of a run (its ``config.yaml``), else the paper's."""
    path = Path(run_dir) / "config.yaml"
    ms = (yaml.safe_load(path.read_text()) or {}).get("multi_step", {}) if path.exists() else {}
    return float(ms.get("gamma", 0.75)), str(ms.get("action_reduction", "mean"))


class YardstickProbe:
    """A pretraining hook (``hook(step)``) that measures phi's yardstick every ``every`` steps
    and at ``total_steps``, against one exact reference on ``base_encoder`` (psi, frozen while
    phi trains), and writes the history to ``path`` (JSON: per step the ratio phi / exact per
    L1 distance, the worst ``|log2|`` over 1-6, phi's far / near, phi's Fig. 4 outside /
    blocking ratio, and the measurement's seconds). Fig. 4's ratio is taken on the final
    analysis's corridor states (``tsne_states`` draws, of which up to ``MAX_CLEAR_STATES`` (48)
    clear corridors, as ``analyse_run`` takes them), so that the last entry is the run's final
    Fig. 4 ratio.

    A fresh probe (no history at ``path``) solves the reference and measures the untrained phi
    as step 0 when it is made; on ``resume=true`` the history is kept and the reference is
    solved at the first measurement.
    """

    def __init__(
        self,
        base_encoder: nn.Module,
        encoder: nn.Module,
        env_kwargs: Mapping,
        path: str | Path,
        *,
        every: int,
        total_steps: int,
        options: Mapping,
    ):
        if int(every) < 1:
            raise ValueError(f"analysis.yardstick_every must be a positive number of steps (or 0: off), got {every}.")
        self.base_encoder, self.encoder = base_encoder, encoder
        self.path, self.every, self.total_steps = Path(path), int(every), int(total_steps)
        self.env_kwargs, self.options = dict(env_kwargs), dict(options)
        self._reference = None
        self._corridor = None
        self._clear_corridors = None  # how many clear corridors the Fig. 4 ratio averages over
        self.history: dict[str, dict] = {}
        if self.path.exists():
            self.history = json.loads(self.path.read_text())["steps"]
        else:
            self.measure(0)

    def _setup(self) -> None:
        opts, size = self.options, int(self.env_kwargs["grid_size"])
        obstacles, agent, goal = yardstick_states(self.env_kwargs, int(opts["exact_states"]), int(opts["seed"]))
        self._reference = cached_reference(
            self.path.with_name(REFERENCE_FILE),
            self.base_encoder,
            obstacles,
            agent,
            goal,
            max_distance=int(opts["max_distance"]),
            cells_per_distance=int(opts["exact_cells_per_distance"]),
            gamma=float(opts["gamma"]),
            action_reduction=str(opts["action_reduction"]),
            seed=int(opts["seed"]),
        )
        if size >= 8:  # the corridor layout needs room
            corridor = corridor_states(
                int(opts["tsne_states"]),
                grid_size=size,
                num_obstacles=int(self.env_kwargs["num_obstacles"]),
                seed=int(opts["seed"]),
            )
            clear = int((corridor[2] < 0).sum())
            if clear >= 2:  # corridor_distances needs 2 clear corridors: else no ratio
                self._corridor, self._clear_corridors = corridor, min(MAX_CLEAR_STATES, clear)

    def measure(self, step: int) -> dict:
        """The yardstick of phi as it is now, recorded as ``step``."""
        if self._reference is None:
            self._setup()
        started = time.perf_counter()
        raw = yardstick_of(self._reference, self.encoder)
        summary = summarise_yardstick(raw["exact_rel"], raw["phi_rel"])
        entry = {
            "ratio": summary["ratio"],
            "worst_abs_log2": summary["worst_abs_log2"],
            "worst_distance": summary["worst_distance"],
            "phi_far_near": summary["phi_far_near"],
            "exact_far_near": summary["exact_far_near"],
            "corridor_ratio": None,
        }
        if self._corridor is not None:
            entry["corridor_ratio"] = corridor_distances(self.encoder, *self._corridor, autocast=False)["ratio"]
        entry["seconds"] = round(time.perf_counter() - started, 2)  # this measurement's cost (the solve excluded)
        self.history[str(step)] = entry
        atomic_write_json(
            self.path,
            {
                "num_states": int(self.options["exact_states"]),
                "cells_per_distance": int(self.options["exact_cells_per_distance"]),
                "corridor_states": self._clear_corridors,
                "steps": dict(sorted(self.history.items(), key=lambda kv: int(kv[0]))),
            },
        )
        return entry

    def __call__(self, step: int) -> None:
        if step % self.every == 0 or step == self.total_steps:
            self.measure(step)


def yardstick_hooks(every: int, options: Mapping) -> Callable[..., list]:
    """The ``phi_hooks`` factory of :func:`torchrl_simmetric.pretrain.run_pretraining`: a
    :class:`YardstickProbe` every ``every`` steps on Nav2D runs (none on envs without a tabular
    MDP, such as the point mass). ``options``: the analysis settings (``exact_states``,
    ``exact_cells_per_distance``, ``max_distance``, ``seed``); ``gamma`` and
    ``action_reduction`` come from the run's ``config.yaml``."""

    def hooks(*, psi: nn.Module, phi: nn.Module, run_dir: Path, env: Mapping, total_steps: int) -> list:
        if env["name"] != "nav2d" or int(options["exact_states"]) <= 0:
            return []
        gamma, reduction = run_metric(run_dir)
        opts = {
            **options,
            "max_distance": yardstick_max_distance(options["max_distance"], env["kwargs"]["grid_size"]),
            "gamma": gamma,
            "action_reduction": reduction,
        }
        probe = YardstickProbe(
            psi, phi, env["kwargs"], Path(run_dir) / HISTORY_FILE, every=every, total_steps=total_steps, options=opts
        )
        return [probe]

    return hooks
