"""One short check of the library on another device (a GPU when one is lent): the main paths
run with ``device=...`` end to end, and a few throughput figures are printed beside the same
figures on the CPU.

    python benchmarks/device_check.py --device cuda [--out DIR] [--skip-recipes]

Checks, each reported as ok / FAILED with its time (the script exits 1 if any failed):

- both envs on the device pass TorchRL's ``check_env_specs`` and keep their outputs there;
- Nav2D env steps/s (batch 4096) and point-mass env steps/s (batch 256, physics on the CPU,
  rendering on the device), device beside CPU;
- DQN+HER steps/s and the share outside the network (the ``paper`` preset's problem, 1 env,
  bf16), device beside CPU, as ``benchmarks/bench_dqn.py`` measures them;
- ``recipes/reproduce.py device=...`` on a tiny Nav2D and a tiny point-mass problem (collect,
  pretrain psi and phi with the analysis, DQN+HER for the three inits, the figure and tables).

On this 2-core CPU with ``--device cpu`` it takes about a minute.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import torch
from torchrl.envs.utils import check_env_specs

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_dqn import measure, problem  # noqa: E402

from torchrl_simmetric.config import list_override  # noqa: E402
from torchrl_simmetric.envs import EgocentricPointMassEnv, Nav2DEnv  # noqa: E402


def run_check(name: str, fn, results: list) -> None:
    """Run one check, recording ok / FAILED, its time and what it returned (or the traceback);
    a check that fails does not stop the others."""
    started = time.perf_counter()
    try:
        detail, ok = fn() or "", True
    except Exception:
        detail, ok = traceback.format_exc(limit=6), False
    seconds = time.perf_counter() - started
    results.append((name, ok))
    print(f"[{'ok' if ok else 'FAILED'}] {name} ({seconds:.1f} s)\n{detail}".rstrip(), flush=True)


def env_rate(env, steps: int) -> float:
    td = env.reset()
    n = env.batch_size.numel()
    started = time.perf_counter()
    for _ in range(steps):
        td.set("action", env.action_spec.rand())
        _, td = env.step_and_maybe_reset(td)
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    return steps * n / (time.perf_counter() - started)


#: Tiny problems for the end-to-end recipe run: (env, pretraining, DQN) overrides.
TINY = {
    "nav2d": (
        ["env.grid_size=8", "env.num_obstacles=3", "env.min_goal_dist=4", "env.max_steps=20"],
        [
            "num_transitions=3000",
            "num_envs=32",
            "single_step.steps=20",
            "multi_step.steps=20",
            "batch_size=32",
            "analysis.num_states=2",
            "analysis.tsne_states=40",
        ],
        ["total_steps=300", "warmup_steps=64", "eval.every=150", "eval.episodes=8"],
    ),
    "point_mass": (
        [
            "env.grid_size=6",
            "env.num_obstacles=3",
            "env.min_goal_dist=3",
            "env.max_steps=30",
            "env.image_size=32",
            "env.view_size=4.0",
        ],
        [
            "num_transitions=2000",
            "num_envs=16",
            "frames_per_batch=256",
            "single_step.steps=10",
            "multi_step.steps=10",
            "batch_size=16",
            "analysis.num_states=2",
        ],
        [
            "total_steps=96",
            "warmup_steps=24",
            "eval.every=48",
            "eval.episodes=2",
            "collector.num_envs=2",
            "collector.steps_per_batch=4",
        ],
    ),
}


def reproduce(env_name: str, dev: torch.device, out: Path, env_overrides, pretrain, dqn) -> str:
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "reproduce.py"),
        f"env={env_name}",
        f"device={dev}",
        f"out_dir={out}",
        "seeds=[0]",
        "n_jobs=1",
        "progress=false",
        *env_overrides,
        list_override("pretrain_overrides", pretrain),
        list_override("dqn_overrides", dqn),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2500:]
    missing = [p for p in ("figure2.png", "results.json") if not (out / p).exists()]
    assert not missing, f"missing outputs: {missing}"
    return f"  outputs in {out}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", default=None, help="where the recipe runs go (default: a temporary folder)")
    parser.add_argument("--skip-recipes", action="store_true")
    args = parser.parse_args()
    dev = torch.device(args.device)
    print(
        f"torch {torch.__version__}, device {dev}"
        + (f" ({torch.cuda.get_device_name(dev)})" if dev.type == "cuda" else ""),
        flush=True,
    )

    def specs_and_outputs():
        envs = (
            Nav2DEnv(batch_size=(8,), device=dev, seed=0),
            EgocentricPointMassEnv(batch_size=(4,), device=dev, seed=0),
        )
        for env in envs:
            check_env_specs(env, seed=0)
            td = env.rollout(5, break_when_any_done=False)
            # By type: the env reports "cuda:0" for a device given as "cuda".
            wrong = [k for k, v in td.items(True, True) if v.device.type != dev.type]
            assert not wrong, f"{type(env).__name__}: not on {dev}: {wrong}"

    def nav2d_rates():
        rates = [env_rate(Nav2DEnv(batch_size=(4096,), device=d, seed=0), 200) for d in (dev, "cpu")]
        return f"  {rates[0]:,.0f} / {rates[1]:,.0f} env steps/s"

    def point_mass_rates():
        rates = [env_rate(EgocentricPointMassEnv(batch_size=(256,), device=d, seed=0), 40) for d in (dev, "cpu")]
        return f"  {rates[0]:,.0f} / {rates[1]:,.0f} env steps/s"

    def dqn_rates():
        lines = []
        for d in (dev, torch.device("cpu")):
            t = measure(argparse.Namespace(steps=200, steps_per_batch=1), problem("paper"), 1, "bf16", device=d)
            share = 1 - (t["network_forward"] + t["backward"]) / t["total"]
            rate = t["env_steps"] / t["total"]
            lines.append(f"  {d}: {rate:.1f} env steps/s, {100 * share:.1f} % outside the network")
        if dev.type == "cuda":  # the parts are timed on the host, without synchronising the device
            lines.append("  (on cuda the forward/backward split is not synchronised: the share is indicative)")
        return "\n".join(lines)

    results: list = []
    run_check("envs on the device: specs and outputs", specs_and_outputs, results)
    run_check("Nav2D env steps/s, batch 4096 (device / cpu)", nav2d_rates, results)
    run_check("point-mass env steps/s, batch 256 (device / cpu)", point_mass_rates, results)
    run_check("DQN+HER, paper problem, 1 env, bf16 (device / cpu)", dqn_rates, results)
    if not args.skip_recipes:
        out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="device_check_"))
        for env_name, overrides in TINY.items():
            run_check(
                f"recipes/reproduce.py env={env_name} device={dev} (tiny problem)",
                lambda env_name=env_name, overrides=overrides: reproduce(env_name, dev, out / env_name, *overrides),
                results,
            )

    failed = [name for name, ok in results if not ok]
    print(f"\n{len(results) - len(failed)} of {len(results)} checks ok" + (f"; FAILED: {failed}" if failed else ""))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
