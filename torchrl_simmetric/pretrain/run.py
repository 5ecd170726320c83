"""``recipes/pretrain.py`` in the package, its analysis aside: the data, psi, phi, and the run's
``summary.json``."""

from __future__ import annotations

import inspect
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torchrl.data import TensorDictReplayBuffer
from torchrl.record.loggers import get_logger

from torchrl_simmetric.data import collect_dataset, load_dataset, load_dataset_meta, make_dataset_env
from torchrl_simmetric.data.dataset import CODECS
from torchrl_simmetric.folders import record_progress, stamp_summary
from torchrl_simmetric.modules.io import DATA_INIT_STATES, build_encoder, data_init_, load_encoder, save_encoder
from torchrl_simmetric.precision import resolve_autocast
from torchrl_simmetric.pretrain.init import SMALL_START, init_from_base, scale_to_mean_distance
from torchrl_simmetric.pretrain.loop import Stage, train_stage
from torchrl_simmetric.pretrain.settings import PretrainSettings
from torchrl_simmetric.pretrain.stages import (
    autoencoder_stage,
    check_multi_step,
    multi_step_data,
    multi_step_stage,
    side_by_side_stage,
    single_step_stage,
)
from torchrl_simmetric.utils import atomic_write_json

__all__ = ["PhiHooks", "run_pretraining"]

#: ``phi_hooks(psi=, phi=, run_dir=, env=, total_steps=) -> [hook(step), ...]``: extra hooks for
#: phi's stage (``env``: ``{"name", "kwargs"}`` of the dataset's env).
PhiHooks = Callable[..., list[Callable[[int], None]]]


#: The stage whose ``<name>.steps`` setting a stage's steps count, where it is not its own name.
STEPS_OF = {"side_by_side": "multi_step"}


@dataclass
class _Run:
    """What both stages share: the run folder, the device, the data, and how a stage trains."""

    dir: Path
    device: torch.device
    dataset: Path
    rb: TensorDictReplayBuffer  # psi's batches (and phi's, when its targets need nothing more)
    env: dict  # {"name", "kwargs"} of the env the dataset comes from, saved with each encoder
    observation_shape: tuple[int, ...]
    num_actions: int
    train_kwargs: dict  # train_stage's keyword arguments, the checkpoint aside
    phi_autocast: str  # phi's stage precision (multi_step.autocast, resolved); train_kwargs has the run's

    def train(self, stage: Stage, autocast: str | None = None) -> dict:
        """``stage`` trained to its end (or resumed), checkpointed as ``checkpoints/<name>.pt``,
        under ``autocast`` (resolved; None: the run's)."""
        kwargs = self.train_kwargs if autocast is None else {**self.train_kwargs, "autocast": autocast}
        return train_stage(
            stage,
            checkpoint_path=self.dir / "checkpoints" / f"{stage.name}.pt",
            # the marker learns what the checkpoint holds: a resume asking for fewer steps is refused at once
            on_checkpoint=lambda step: record_progress(self.dir, f"{STEPS_OF.get(stage.name, stage.name)}.steps", step),
            **kwargs,
        )


def _make_logger(name: str | None, run_dir: Path):
    if name in (None, "none", ""):
        return None
    if name == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ImportError("logger=tensorboard needs the tensorboard package: pip install tensorboard") from None
    if name not in ("csv", "tensorboard"):
        raise ValueError(f"logger must be csv, tensorboard or none, got {name!r}.")
    return get_logger(name, logger_name=str(run_dir / "logs"), experiment_name="pretrain")


def _named_dataset(settings: PretrainSettings) -> Path:
    """``settings.data.dataset``, checked: a dataset folder of this run's env, collected with the
    env settings this run gives (the data decides the env)."""
    data = settings.data
    path = Path(data.dataset)
    meta = load_dataset_meta(path)  # fails early, with the fix, on a bad folder
    if meta["env"]["name"] != data.env_name:
        raise ValueError(
            f"the dataset at {path} holds {meta['env']['name']} transitions but env={data.env_name}: pass "
            f"env={meta['env']['name']} (the encoder config follows the env), or a {data.env_name} dataset."
        )
    # Arguments a dataset does not record (written before they existed, or left out at their
    # default, as distractors=0 is) had the env constructor's default.
    defaults = {
        name: p.default
        for name, p in inspect.signature(CODECS[meta["env"]["name"]].env_class.__init__).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    recorded = {**defaults, **meta["env"]["kwargs"]}
    differ = {k: v for k, v in data.env_kwargs.items() if k in recorded and recorded[k] != v}
    if differ:
        now = " ".join(f"env.{k}={v}" for k, v in differ.items())
        there = " ".join(f"env.{k}={recorded[k]}" for k in differ)
        raise ValueError(
            f"the dataset at {path} was collected with {there}, but this run says {now}: the data decides the "
            f"env, so pass {there} (or the preset it was collected with), or collect a dataset with {now}."
        )
    return path


def _dataset(settings: PretrainSettings, run_dir: Path, device: torch.device, psi_data: Path | None) -> Path:
    """The dataset folder: ``settings.data.dataset``, else ``psi_data`` (that of a
    ``single_step.from_run``, :func:`_dataset_of_run`), else one collected into the run folder."""
    data = settings.data
    if data.dataset:
        return _named_dataset(settings)
    if psi_data is not None:  # the data a from_run psi was trained on
        return psi_data
    path = run_dir / "dataset"
    if not (path / "meta.json").exists():
        collect_dataset(
            path,
            data,
            seed=int(settings.seed),
            device=device,
            overwrite=True,
            progress=bool(settings.progress),
            config=settings.config,
        )
    return path


def _dataset_of_run(source: Path) -> Path:
    """The dataset a finished run trained psi on: its own ``dataset`` folder, or the one its
    ``single_step_summary.json`` / ``summary.json`` names (a ``dataset=`` it was given)."""
    candidates = [source / "dataset"]
    for name in ("single_step_summary.json", "summary.json"):
        if (source / name).exists():
            named = json.loads((source / name).read_text()).get("dataset")
            if named:
                candidates.append(Path(named))
    for path in candidates:
        if (path / "meta.json").exists():
            return path
    raise FileNotFoundError(
        f"single_step.from_run={source}: found none of the datasets that run trained psi on "
        f"({', '.join(str(c) for c in candidates)}): pass it as dataset=<folder>."
    )


def _open_run(
    settings: PretrainSettings,
    run_dir: Path,
    device: torch.device,
    autocast: str,
    phi_autocast: str,
    psi_data: Path | None,
) -> _Run:
    """The run's data (collected first when no dataset is given) and its logger."""
    dataset = _dataset(settings, run_dir, device, psi_data)
    rb = load_dataset(dataset, batch_size=int(settings.batch_size), device=device)
    env = make_dataset_env(dataset)
    train_kwargs = dict(
        device=device,
        logger=_make_logger(settings.logger, run_dir),
        log_every=int(settings.log_every),
        checkpoint_every=int(settings.checkpoint_every),
        autocast=autocast,
        resume=bool(settings.resume),
        progress=bool(settings.progress),
    )
    return _Run(
        dir=run_dir,
        device=device,
        dataset=dataset,
        rb=rb,
        env={"name": rb.meta["env"]["name"], "kwargs": rb.meta["env"]["kwargs"]},
        observation_shape=tuple(env.observation_spec["observation"].shape[-3:]),
        num_actions=int(env.action_spec.space.n),
        train_kwargs=train_kwargs,
        phi_autocast=phi_autocast,
    )


def _single_step(settings: PretrainSettings, run: _Run) -> tuple[nn.Module, dict]:
    """psi and its summary: trained here, reloaded on resume, or taken from ``from_run``."""
    ss = settings.single_step
    psi = build_encoder(run.observation_shape, settings.encoder).to(run.device)
    psi_path = run.dir / "single_step_encoder.pt"
    if ss.from_run:  # reuse a finished run's psi: only phi is trained here
        source = load_encoder(ss.from_run, "single_step")
        if source.env != run.env:
            raise ValueError(
                f"single_step.from_run={ss.from_run} holds a psi trained on {source.env}, but this run's data is "
                f"{run.env}: pass that run's dataset (dataset=...) and env settings, or train psi here."
            )
        psi = source.to(run.device)  # as it was built there (phi's encoder settings may differ)
        save_encoder(psi, psi_path, kind="single_step", env=run.env)
        previous = Path(ss.from_run) / "single_step_summary.json"
        return psi, {"from_run": str(ss.from_run), **(json.loads(previous.read_text()) if previous.exists() else {})}
    if settings.resume and psi_path.exists():
        psi.load_state_dict(load_encoder(psi_path, "single_step").state_dict())
        return psi, json.loads((run.dir / "single_step_summary.json").read_text())
    data_init = _data_init(psi, settings, run)
    record = run.train(single_step_stage(ss, psi, run.num_actions, run.rb.sample))
    record = {**record, "dataset": str(Path(run.dataset).resolve())}  # for a later single_step.from_run
    if data_init is not None:
        record = {**record, "data_init": data_init}
    save_encoder(psi, psi_path, kind="single_step", env=run.env)
    atomic_write_json(run.dir / "single_step_summary.json", record)
    return psi, record


def _observations(rb: TensorDictReplayBuffer, batches: int, device: torch.device) -> torch.Tensor:
    return torch.cat([rb.sample()["observation"] for _ in range(batches)]).to(device)


def _data_init(psi: nn.Module, settings: PretrainSettings, run: _Run) -> dict | None:
    """``encoder.data_init`` on the fresh ``psi``, on ~DATA_INIT_STATES states of the run's data
    (whole batches, drawn only when asked); its report, or ``None`` when not asked."""
    batches = -(-DATA_INIT_STATES // int(settings.batch_size))
    return data_init_(psi, settings.encoder, lambda: _observations(run.rb, batches, run.device))


def _phi_stage(settings: PretrainSettings, psi: nn.Module, run: _Run, phi_hooks: PhiHooks | None):
    """phi, built (and initialised as ``multi_step.init`` says), and its stage on ``psi``."""
    ms = settings.multi_step
    phi = build_encoder(run.observation_shape, settings.encoder, init="torch" if ms.init == "torch" else None)
    phi = phi.to(run.device)
    extras = multi_step_data(ms)  # the paper's targets need nothing beyond psi's batches
    needs_more = extras["successors"] or extras["walk_steps"] or extras["partners"]
    batch_size = int(settings.batch_size)
    rb = load_dataset(run.dataset, batch_size=batch_size, device=run.device, **extras) if needs_more else run.rb
    if ms.init == "psi":
        init_from_base(phi, psi, run.rb.sample()["observation"])
    elif ms.init == "small":
        scale_to_mean_distance(phi, run.rb.sample()["observation"], SMALL_START)
    stage = multi_step_stage(ms, phi, psi, run.num_actions, rb.sample)
    if phi_hooks is not None:
        stage.hooks += phi_hooks(psi=psi, phi=phi, run_dir=run.dir, env=run.env, total_steps=int(ms.steps))
    return phi, stage


def _multi_step(settings: PretrainSettings, psi: nn.Module, run: _Run, phi_hooks: PhiHooks | None) -> dict:
    """phi trained on the frozen ``psi`` (or resumed), saved; returns its summary."""
    psi.eval().requires_grad_(False)
    phi, stage = _phi_stage(settings, psi, run, phi_hooks)
    record = run.train(stage, autocast=run.phi_autocast)
    save_encoder(phi, run.dir / "multi_step_encoder.pt", kind="multi_step", env=run.env)
    return record


def _autoencoder(settings: PretrainSettings, run: _Run) -> dict:
    """The reconstruction baseline (``autoencoder.steps`` > 0): a third encoder of the same
    architecture trained on pixel MSE, saved as ``autoencoder_encoder.pt``; returns its summary."""
    encoder = build_encoder(run.observation_shape, settings.encoder).to(run.device)
    record = run.train(autoencoder_stage(settings.autoencoder, encoder, run.rb.sample))
    save_encoder(encoder, run.dir / "autoencoder_encoder.pt", kind="autoencoder", env=run.env)
    return record


def _side_by_side(settings: PretrainSettings, run: _Run) -> tuple[dict, dict]:
    """``side_by_side=true``: psi and phi trained together (the released code), both saved;
    returns psi's and phi's summaries (the stage's one record, each with its own terms)."""
    psi = build_encoder(run.observation_shape, settings.encoder).to(run.device)
    data_init = _data_init(psi, settings, run)
    psi_stage = single_step_stage(settings.single_step, psi, run.num_actions, run.rb.sample)
    psi_stage.stop_when = None  # psi trains as long as phi
    phi, phi_stage = _phi_stage(settings, psi, run, None)
    record = run.train(side_by_side_stage(psi_stage, phi_stage), autocast=run.phi_autocast)  # the stage trains phi
    save_encoder(psi, run.dir / "single_step_encoder.pt", kind="single_step", env=run.env)
    save_encoder(phi, run.dir / "multi_step_encoder.pt", kind="multi_step", env=run.env)
    psi_terms = ("loss_inverse", "loss_psi_forward", "accuracy")
    common = {"steps": record["steps"], "side_by_side": True, "dataset": str(Path(run.dataset).resolve())}
    psi_record = {**common, **{k: v for k, v in record.items() if k in psi_terms}}
    if data_init is not None:
        psi_record["data_init"] = data_init
    atomic_write_json(run.dir / "single_step_summary.json", psi_record)
    return psi_record, {**common, **{k: v for k, v in record.items() if k not in psi_terms}}


def run_pretraining(
    settings: PretrainSettings,
    *,
    open_run_dir: Callable[[], Path],
    write_summary: bool = True,
    phi_hooks: PhiHooks | None = None,
) -> dict[str, Any]:
    """The whole of ``recipes/pretrain.py`` but its analysis: data, psi, phi, summary.

    Every setting is checked before any work, and before ``open_run_dir`` is called: it
    creates and returns the run folder (:func:`torchrl_simmetric.config.open_run_dir`), so bad
    input leaves no folder behind. With ``settings.resume``, a stage that finished is skipped
    and one that did not continues from its checkpoint.

    Returns the summary, also written to the run folder's ``summary.json`` unless
    ``write_summary`` is false (``recipes/pretrain.py`` writes it itself, once its analysis of
    the encoders is in it).

    ``phi_hooks(psi=, phi=, run_dir=, env=, total_steps=)`` returns extra ``hook(step)``
    callables for phi's stage (run after each step, see :class:`Stage`), e.g.
    :func:`torchrl_simmetric.analysis.probe.yardstick_hooks`, which measures phi against the
    exact metric as it trains.
    """
    started = time.perf_counter()
    # 1. Inputs, checked by the parts that use them, before any work.
    device = torch.device(settings.device)
    autocast, autocast_reason = resolve_autocast(settings.autocast, device)  # an unknown name fails here
    phi_requested = settings.multi_step.autocast
    if phi_requested is None:  # as the run's
        phi_autocast, phi_reason = autocast, "as autocast"
    else:
        try:
            phi_autocast, phi_reason = resolve_autocast(phi_requested, device)
        except ValueError as err:
            raise ValueError(f"multi_step.{err}") from None
    print(
        f"autocast={settings.autocast} -> {autocast} ({autocast_reason}); "
        f"multi_step.autocast={phi_requested} -> {phi_autocast} ({phi_reason})",
        flush=True,
    )
    check_multi_step(settings.multi_step)  # builds the loss, the target updater and the hooks on stand-ins
    from_run = settings.single_step.from_run
    if settings.side_by_side and from_run:
        raise ValueError(
            f"side_by_side=true trains psi alongside phi, but single_step.from_run={from_run} reuses a finished psi: "
            "drop one of them."
        )
    # a from_run psi's data must be found (or named by dataset=) before the run folder is made
    psi_data = _dataset_of_run(Path(from_run)) if from_run and not settings.data.dataset else None
    if settings.data.dataset:
        _named_dataset(settings)  # a named dataset is checked (its env included) before the folder is made
    run_dir = open_run_dir()
    torch.manual_seed(int(settings.seed))

    # 2. Offline data (collected first when no dataset is given).
    run = _open_run(settings, run_dir, device, autocast, phi_autocast, psi_data)
    summary: dict[str, Any] = {
        "dataset": str(run.dataset),
        "env": run.env,
        "device": str(device),
        "autocast": {
            "requested": settings.autocast,
            "used": autocast,
            "reason": autocast_reason,
            "multi_step": {"requested": phi_requested, "used": phi_autocast, "reason": phi_reason},
        },
    }

    if settings.side_by_side:
        # 3-4. psi and phi trained together, C from the psi being trained (the released code).
        if phi_hooks is not None:
            print("side_by_side=true: phi is measured at the end only (the yardstick needs a fixed psi)", flush=True)
        summary["single_step"], summary["multi_step"] = _side_by_side(settings, run)
    else:
        # 3. Single-step encoder psi: inverse dynamics (eq. 5).
        psi, summary["single_step"] = _single_step(settings, run)

        # 4. Multi-step encoder phi: recursive metric on the frozen psi (eqs. 2-4, Algorithm 1).
        summary["multi_step"] = _multi_step(settings, psi, run, phi_hooks)

    # 5. The reconstruction baseline, when asked for (autoencoder.steps > 0).
    if settings.autoencoder.steps:
        summary["autoencoder"] = _autoencoder(settings, run)

    # 6. The summary.
    summary["wall_s"] = round(time.perf_counter() - started, 1)
    summary["config"] = settings.config
    if write_summary:
        summary = stamp_summary(run_dir, summary)
        atomic_write_json(run_dir / "summary.json", summary)  # last: the run is finished
    return summary
