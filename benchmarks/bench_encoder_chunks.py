"""CoordConvEncoder on a CPU: one pass over a batch against chunks of ``cpu_chunk`` states, side
by side in one run (alternating rounds, medians), for this project's encoder shapes, then for
whole pretraining steps through the library's loop (``train_stage``).

    python benchmarks/bench_encoder_chunks.py [--rounds 3] [--steps 4] [--skip-steps] [--json PATH]

Part 1, the bare encoder: a no-grad pass over as many states as a fidelity phi step encodes
with its target (Nav2D: 128 states + 4 successors each + 2 x 32 partners with theirs = 960),
and a forward + backward over 256 (psi's step: x and x'), with ``cpu_chunk=None`` (one pass),
``"auto"`` (about ``CPU_CHUNK_BYTES`` of widest activation per chunk) and fixed sizes.
Part 2: seconds per step of psi and of the default phi objective (``objective=fidelity``) on a
20 x 20 Nav2D dataset collected here (20,000 transitions), both ways.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from bench_pretrain import CONFIGS, library_round
from hydra import compose, initialize_config_dir
from record import add_json_option, run_args, write_record

from torchrl_simmetric.config import collect_from_config, pretrain_settings_from_config
from torchrl_simmetric.data import load_dataset, make_dataset_env
from torchrl_simmetric.modules.encoder import CPU_CHUNK_BYTES, CoordConvEncoder
from torchrl_simmetric.pretrain import build_encoder, multi_step_data, multi_step_stage, single_step_stage

POINT_MASS = dict(
    latent_dim=196, hidden_channels=(32, 32, 64, 64, 96, 96), kernel_sizes=(3,) * 7, pool_after=(2, 2, 2, 2, 1, 1, 1)
)
#: name -> (observation shape, encoder kwargs, states of the no-grad pass)
SHAPES = {
    "nav2d 10x10": ((3, 10, 10), {}, 960),
    "nav2d 20x20": ((3, 20, 20), {}, 960),
    "point mass 6x32x32": ((6, 32, 32), POINT_MASS, 1024),
    "point mass 6x64x64": ((6, 64, 64), POINT_MASS, 256),
}


def _median_times(fns: dict, rounds: int) -> dict:
    for fn in fns.values():  # warm-up
        fn()
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def _pass(enc: CoordConvEncoder, x: torch.Tensor, chunk: int | None, grad: bool):
    """One pass of ``enc`` over ``x`` in chunks of ``chunk`` (no-grad, or forward + backward)."""

    def fn():
        enc.cpu_chunk = chunk
        if grad:
            enc.zero_grad(set_to_none=True)
            enc(x).square().mean().backward()
        else:
            with torch.no_grad():
                enc(x)

    return fn


def bare(rounds: int) -> dict:
    """Part 1; returns the printed figures: per shape and pass, the states, the chunk "auto"
    chose, and the median seconds and speed-up over one pass of each chunking."""
    print(f"part 1: the encoder alone, median s over {rounds} alternating rounds (ratio: one pass / that)")
    figures = {}
    for name, (shape, kwargs, states) in SHAPES.items():
        torch.manual_seed(0)
        enc = CoordConvEncoder(shape, **kwargs)
        auto = enc.cpu_chunk
        chunks = {"one pass": None, f"auto ({auto})": auto, **{str(c): c for c in (16, 32, 64, 128) if c != auto}}
        x = (torch.rand(states, *shape) > 0.8).float()
        for label, batch, grad in (("no-grad", x, False), ("fwd+bwd", x[:256], True)):
            t = _median_times({k: _pass(enc, batch, c, grad) for k, c in chunks.items()}, rounds)
            one = t["one pass"]
            cells = "  ".join(f"{k} {v:.3f} ({one / v:.2f}x)" for k, v in t.items())
            print(f"  {name:>18} {label:>8} {batch.shape[0]:>5}: {cells}", flush=True)
            keys = {k: "auto" if k.startswith("auto") else k.replace(" ", "_") for k in chunks}
            figures.setdefault(name.replace(" ", "_"), {})[label.replace("-", "_").replace("+", "_")] = {
                "states": batch.shape[0],
                "auto_chunk": auto,
                "s": {keys[k]: v for k, v in t.items()},
                "speedup": {keys[k]: one / v for k, v in t.items()},
            }
    return figures


def steps(rounds: int, per_round: int) -> dict:
    """Part 2; returns the printed figures: per stage, the median s/step both ways and the ratio."""
    figures = {}
    print(f"part 2: library steps, Nav2D 20 x 20, median s/step over {rounds} alternating rounds of {per_round} steps")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
            cfg = compose("pretrain", overrides=["num_transitions=20000", "progress=false"])
        collect_from_config(cfg, tmp / "data", overwrite=True, device=torch.device("cpu"))
        settings = pretrain_settings_from_config(cfg)
        env = make_dataset_env(tmp / "data")
        shape = tuple(env.observation_spec["observation"].shape[-3:])
        num_actions = int(env.action_spec.space.n)
        torch.manual_seed(0)
        psi = build_encoder(shape, settings.encoder)
        rb = load_dataset(tmp / "data", batch_size=int(settings.batch_size))
        psi_stage = single_step_stage(settings.single_step, psi, num_actions, rb.sample)
        ms = settings.multi_step
        rb_phi = load_dataset(tmp / "data", batch_size=int(settings.batch_size), **multi_step_data(ms))
        phi = build_encoder(shape, settings.encoder, init="torch")
        frozen = build_encoder(shape, settings.encoder).eval().requires_grad_(False)
        phi_stage = multi_step_stage(ms, phi, frozen, num_actions, rb_phi.sample)
        # (the loss modules hold their encoders functionally, not as submodules: name them)
        for name, stage, encoders in (("psi", psi_stage, [psi]), ("phi, objective=fidelity", phi_stage, [phi, frozen])):
            stage.total_steps = 0
            auto = [m.cpu_chunk for m in encoders]  # what cpu_chunk="auto" chose for each
            rates: dict[str, list[float]] = {"one pass": [], "auto": []}
            for r in range(rounds + 1):  # the first round warms up
                for label in rates:
                    for m, chunk in zip(encoders, auto):
                        m.cpu_chunk = None if label == "one pass" else chunk
                    rate = library_round(stage, per_round, None, tmp / f"{name}.pt")
                    if r:
                        rates[label].append(1 / rate)
            one, chunked = statistics.median(rates["one pass"]), statistics.median(rates["auto"])
            print(f"  {name:>24}: one pass {one:.3f} s/step, auto chunks {chunked:.3f} s/step ({one / chunked:.2f}x)")
            figures["psi" if name == "psi" else "phi_fidelity"] = {
                "one_pass_s_per_step": one,
                "auto_s_per_step": chunked,
                "speedup": one / chunked,
            }
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="alternating timed rounds (after a warm-up)")
    parser.add_argument("--steps", type=int, default=4, help="library steps per round (part 2)")
    parser.add_argument("--skip-steps", action="store_true", help="part 1 only")
    add_json_option(parser)
    args = parser.parse_args()
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, fp32, "
        f"cpu_chunk='auto' targets {CPU_CHUNK_BYTES / 2**20:.0f} MiB of widest activation per chunk"
    )
    figures = {
        "args": run_args(args),
        "cpu_chunk_mib": CPU_CHUNK_BYTES / 2**20,
        "bare": bare(args.rounds),
    }
    if not args.skip_steps:
        figures["steps"] = steps(args.rounds, args.steps)
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
