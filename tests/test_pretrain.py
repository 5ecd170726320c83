"""The pretraining pipeline on a tiny problem: outputs, encoders, resume."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_simmetric import load_encoder
from torchrl_simmetric.checkpoint import load_checkpoint
from torchrl_simmetric.config import pretrain_settings_from_config, run_pretraining_from_config
from torchrl_simmetric.data import CollectionSettings, collect_dataset

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(grid_size=8, num_obstacles=4, min_goal_dist=4, max_steps=30)
TINY = [
    "env.grid_size=8",
    "env.num_obstacles=4",
    "env.min_goal_dist=4",
    "env.max_steps=30",
    "batch_size=16",
    "encoder.latent_dim=16",
    "encoder.hidden_channels=[8,8,8,8,8]",
    "analysis.num_states=2",
    "analysis.tsne_states=40",
    "log_every=5",
    "checkpoint_every=5",
    "progress=false",
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("pre") / "data"
    settings = CollectionSettings(env_kwargs=ENV, num_transitions=4000, num_envs=64, frames_per_batch=1024)
    return collect_dataset(out, settings, progress=False)


def config(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("pretrain", overrides=[*TINY, *overrides])


@pytest.mark.slow
def test_recipe_writes_encoders_logs_figures_and_summary(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "pretrain.py"),
            f"out_dir={out}",
            "num_transitions=3000",
            "num_envs=32",
            "single_step.steps=10",
            "multi_step.steps=10",
            "analysis.yardstick_every=4",
            *TINY,
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(out) in proc.stdout
    for name in (
        "config.yaml",
        "summary.json",
        "single_step_encoder.pt",
        "multi_step_encoder.pt",
        "attention.png",
        "attention_by_distance.png",
        "corridor_tsne.png",
        "analysis.json",
        "dataset/meta.json",
        "logs/pretrain/scalars/multi_step/loss_metric.csv",
        "yardstick_steps.json",
        "yardstick_steps.png",
    ):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    # The yardstick against phi's steps: every 4 steps and the last; its last entry is the
    # run's final yardstick (the same states, cells and phi).
    steps = summary["analysis"]["yardstick_steps"]["steps"]
    assert list(steps) == ["0", "4", "8", "10"]
    assert steps["10"]["ratio"] == summary["analysis"]["yardstick"]["ratio"]
    assert steps["10"]["corridor_ratio"] == summary["analysis"]["corridor"]["multi_step"]["ratio"]  # Fig. 4's
    assert summary["single_step"]["steps"] == 10 and summary["multi_step"]["steps"] == 10
    assert summary["autocast"]["requested"] == "auto" and summary["autocast"]["used"] in ("bf16", "none")
    assert "attention_by_distance" in summary["analysis"] and "corridor" in summary["analysis"]
    spread = summary["analysis"]["latent_spread"]
    assert set(spread) == {"single_step", "multi_step"} and all(0 < v < float("inf") for v in spread.values())
    # The CLI's comparison with the exact metric (one state is enough to check the plumbing).
    from torchrl_simmetric.analysis.report import main as analysis_cli

    analysis_cli([str(out), "--num-states", "2", "--tsne-states", "40", "--exact-states", "1"])
    yard = json.loads((out / "analysis.json").read_text())["yardstick"]
    assert yard["num_states"] == 1 and len(yard["ratio"]) == 8 and yard["ratio"][0] > 0
    assert yard["table"].count("\n") == 9  # header, rule, 8 distances
    assert yard["corridor"]["exact_detail"]["num_states"] == 1 and yard["corridor"]["exact_detail"]["blocking"] > 0
    for kind in ("single_step", "multi_step"):
        encoder = load_encoder(out, kind)
        assert encoder(torch.zeros(3, 3, 8, 8)).shape == (3, 16)
        assert encoder.env["kwargs"]["grid_size"] == 8


@pytest.mark.slow
def test_resume_continues_with_identical_state(tmp_path, dataset):
    base = [f"dataset={dataset}", "single_step.steps=10", "analysis.enabled=false"]
    straight = run_pretraining_from_config(config(*base, "multi_step.steps=20", f"out_dir={tmp_path / 'a'}"))
    run_pretraining_from_config(config(*base, "multi_step.steps=10", f"out_dir={tmp_path / 'b'}"))
    resumed = run_pretraining_from_config(
        config(*base, "multi_step.steps=20", f"out_dir={tmp_path / 'b'}", "resume=true")
    )
    a = load_encoder(tmp_path / "a", "multi_step").state_dict()
    b = load_encoder(tmp_path / "b", "multi_step").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["multi_step"]["steps"] == straight["multi_step"]["steps"] == 20
    psi_a = load_encoder(tmp_path / "a", "single_step").state_dict()
    psi_b = load_encoder(tmp_path / "b", "single_step").state_dict()
    assert all(torch.equal(psi_a[k], psi_b[k]) for k in psi_a)
    # Fewer steps than the checkpoints hold: refused from the folder's marker, before anything is written
    # (the finished run keeps its summary and config).
    before = {name: (tmp_path / "b" / name).read_bytes() for name in ("summary.json", "config.yaml")}
    with pytest.raises(FileExistsError, match=r"has done multi_step.steps=20: resume with multi_step.steps >= 20"):
        run_pretraining_from_config(config(*base, "multi_step.steps=15", f"out_dir={tmp_path / 'b'}", "resume=true"))
    assert before == {name: (tmp_path / "b" / name).read_bytes() for name in before}


def test_bad_input_is_refused_before_training(tmp_path, dataset):
    run_pretraining_from_config(
        config(
            f"dataset={dataset}",
            "single_step.steps=2",
            "multi_step.steps=2",
            "analysis.enabled=false",
            f"out_dir={tmp_path / 'r'}",
        )
    )
    with pytest.raises(FileExistsError, match="resume=true"):
        run_pretraining_from_config(config(f"dataset={dataset}", f"out_dir={tmp_path / 'r'}"))
    from torchrl_simmetric.data import DatasetError

    with pytest.raises(DatasetError, match="no dataset at"):
        run_pretraining_from_config(config(f"dataset={tmp_path / 'missing'}", f"out_dir={tmp_path / 's'}"))
    with pytest.raises(FileNotFoundError, match="finished `python recipes/pretrain.py` run"):
        load_encoder(tmp_path / "nothing", "multi_step")
    with pytest.raises(ValueError, match="kind must be one of"):
        load_encoder(tmp_path / "r", "both")


@pytest.mark.slow
def test_bad_settings_are_refused_before_any_work(tmp_path, dataset):
    out = tmp_path / "never"
    for override, match in [
        ("multi_step.gamma=1.0", "multi_step.gamma must lie in"),
        ("multi_step.gamma=0", "multi_step.gamma must lie in"),
        ("multi_step.tau=0", "multi_step.tau must lie in"),
        ("multi_step.tau=1.5", "multi_step.tau must lie in"),
        ("autocast=bfloat16", "autocast must be one of auto, bf16"),
        ("multi_step.targets=model", "multi_step.targets must be one of"),
        ("multi_step.init=copy", "multi_step.init must be one of fresh, torch, psi, small"),
        ("single_step.stop_accuracy=1.5", "single_step.stop_accuracy must lie in"),
    ]:
        with pytest.raises(ValueError, match=match):
            run_pretraining_from_config(config(override, f"out_dir={out}"))
    with pytest.raises(FileNotFoundError, match="holds no run to continue"):
        run_pretraining_from_config(config(f"dataset={dataset}", f"out_dir={out}", "resume=true"))
    assert not out.exists()
    with pytest.raises(ValueError, match="holds nav2d transitions but env=point_mass"):
        run_pretraining_from_config(config(f"dataset={dataset}", "env=point_mass", f"out_dir={tmp_path / 'pm'}"))


class _Quadratic(torch.nn.Module):
    """loss_a = (w * x)^2 summed, loss_b = |w| summed: finite until the data holds a NaN."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(3))

    def forward(self, batch):
        from tensordict import TensorDict

        return TensorDict(loss_a=((self.w * batch["x"]) ** 2).sum(), loss_b=self.w.abs().sum())


def test_a_nan_loss_stops_training_naming_the_step_and_keeps_the_last_good_checkpoint(tmp_path):
    from tensordict import TensorDict

    from torchrl_simmetric.pretrain.loop import Stage, train_stage

    calls = []

    def sample():
        calls.append(None)
        x = torch.full((3,), float("nan")) if len(calls) == 7 else torch.ones(3)
        return TensorDict(x=x)

    module = _Quadratic()
    stage = Stage("toy", module, {"sgd": torch.optim.SGD(module.parameters(), lr=0.01)}, sample, total_steps=20)
    path = tmp_path / "toy.pt"
    with pytest.raises(
        FloatingPointError, match=r"toy: loss_a became NaN or inf at step 7.*last good checkpoint \(step 5\)"
    ):
        train_stage(
            stage, device=torch.device("cpu"), checkpoint_path=path, log_every=5, checkpoint_every=5, progress=False
        )
    assert len(calls) == 10  # noticed at the next logging step, not later
    saved = load_checkpoint(path, restore_rng=False)
    assert saved["step"] == 5 and torch.isfinite(saved["loss_module"]["w"]).all()
    assert not torch.isfinite(module.w).all()  # the NaN did reach the parameters: the checkpoint is what is left


def test_a_stop_condition_ends_the_stage_at_its_first_window_and_resume_trains_no_further(tmp_path):
    from tensordict import TensorDict

    from torchrl_simmetric.pretrain.loop import Stage, train_stage

    def stage(total):
        module = _Quadratic()
        sgd = torch.optim.SGD(module.parameters(), lr=0.01)
        sample = lambda: TensorDict(x=torch.ones(3))  # noqa: E731
        return Stage("toy", module, {"sgd": sgd}, sample, total, stop_when=lambda m: m["loss_a"] < 1.5)

    # Independently: w_t = 0.98 w_{t-1} - 0.01 (the gradient of w^2 + |w| is 2w + 1), w_0 = 1;
    # step t logs loss_a = 3 w_{t-1}^2, and each window averages 5 steps.
    w, losses = 1.0, []
    for _ in range(200):
        losses.append(3 * w * w)
        w = 0.98 * w - 0.01
    expected = next(end for end in range(5, 201, 5) if sum(losses[end - 5 : end]) / 5 < 1.5)
    assert 5 < expected < 200

    def train(stage_, **kwargs):
        cpu = torch.device("cpu")
        return train_stage(
            stage_, device=cpu, checkpoint_path=tmp_path / "toy.pt", log_every=5, checkpoint_every=1000, **kwargs
        )

    first = stage(200)
    record = train(first, progress=False)
    assert record["steps"] == expected and record["stopped_early"] is True
    assert load_checkpoint(tmp_path / "toy.pt", restore_rng=False)["step"] == expected  # checkpointed where it stopped
    again = stage(400)
    resumed = train(again, progress=False, resume=True)
    assert resumed["steps"] == expected and resumed["stopped_early"] is True
    assert torch.equal(again.loss_module.w, first.loss_module.w)  # restored, not trained further


def test_stop_accuracy_ends_psi_early(tmp_path, dataset):
    """single_step.stop_accuracy reaches the psi stage: any accuracy >= 0.01 stops it at its first window."""
    summary = run_pretraining_from_config(
        config(
            f"dataset={dataset}",
            "single_step.steps=50",
            "single_step.stop_accuracy=0.01",
            "multi_step.steps=2",
            "analysis.enabled=false",
            f"out_dir={tmp_path / 'r'}",
        )
    )
    ss = summary["single_step"]
    assert ss["steps"] == 5 and ss["stopped_early"] is True and ss["accuracy"] >= 0.01
    assert summary["multi_step"]["steps"] == 2


@pytest.mark.parametrize(
    "overrides",
    [
        [
            "multi_step.targets=successors",
            "multi_step.partners.obstacle=2",
            "multi_step.partners.move=1",
            "multi_step.distance_loss=log",
        ],
        [
            "multi_step.targets=coupled_walk",
            "multi_step.walk_steps=2",
            "multi_step.partners.obstacle=1",
            "multi_step.init=small",
        ],
        ["multi_step.targets=same_action", "multi_step.init=psi"],
        [
            "multi_step.targets=successors",
            "multi_step.partners.obstacle_near=0.1",
            "multi_step.partners.move=0.1",
            "multi_step.partner_loss=log",
        ],
        ["objective=fidelity"],
    ],
)
def test_target_modes_train_from_the_dataset(tmp_path, dataset, overrides):
    """Each target mode runs from the recipe's config on a real dataset: the batches carry what
    the mode reads, the pair terms are logged, no forward model is built without latent_model."""
    summary = run_pretraining_from_config(
        config(
            f"dataset={dataset}",
            "single_step.steps=2",
            "multi_step.steps=5",
            "analysis.enabled=false",
            f"out_dir={tmp_path / 'r'}",
            *overrides,
        )
    )
    ms = summary["multi_step"]
    assert ms["steps"] == 5 and "loss_forward" not in ms
    named = [o.split("=")[0].rsplit(".", 1)[-1] for o in overrides if o.startswith("multi_step.partners.")]
    for name in named:
        assert ms[f"loss_{name}_pairs"] >= 0 and ms[f"{name}_target_distance"] > 0


def test_forward_model_reset_hook(dataset, tmp_path):
    """multi_step.reset_model_every=N re-initialises P (and its Adam state) every N steps."""
    from torchrl_simmetric.data import load_dataset
    from torchrl_simmetric.modules import CoordConvEncoder
    from torchrl_simmetric.pretrain import multi_step_stage

    cfg = config(f"dataset={dataset}", "objective=paper", "multi_step.reset_model_every=3")  # P: the latent model
    small = dict(latent_dim=16, hidden_channels=(8, 8, 8, 8, 8))
    psi, phi = CoordConvEncoder((3, 8, 8), **small), CoordConvEncoder((3, 8, 8), **small)
    stage = multi_step_stage(
        pretrain_settings_from_config(cfg).multi_step,
        phi,
        psi.requires_grad_(False),
        4,
        load_dataset(dataset, batch_size=8).sample,
    )
    (hook,) = stage.hooks
    model, opt = stage.loss_module.forward_model, stage.optimizers["forward_model"]
    out = stage.loss_module(stage.sample())
    out["loss_forward"].backward()
    opt.step()
    before = [p.detach().clone() for p in model.parameters()]
    hook(2)  # not a multiple of 3: nothing happens
    assert all(torch.equal(a, p) for a, p in zip(before, model.parameters())) and opt.state
    hook(3)
    assert not any(torch.equal(a, p) for a, p in zip(before, model.parameters())) and not opt.state


def test_data_init_of_psi_is_run_and_recorded(tmp_path, dataset):
    """encoder.data_init=true: the fresh psi gets init_from_data_ on dataset states before its
    stage (the report in the summary), and a run without it is left alone."""
    base = [f"dataset={dataset}", "single_step.steps=1", "multi_step.steps=1", "analysis.enabled=false"]
    with_init = run_pretraining_from_config(config(*base, "encoder.data_init=true", f"out_dir={tmp_path / 'a'}"))
    without = run_pretraining_from_config(config(*base, f"out_dir={tmp_path / 'b'}"))
    report = with_init["single_step"]["data_init"]
    assert report["constant"] == 0 and 0 < report["scale"][0] <= report["scale"][1]
    assert "data_init" not in without["single_step"]
    a = load_encoder(tmp_path / "a", "single_step").state_dict()
    b = load_encoder(tmp_path / "b", "single_step").state_dict()
    assert not all(torch.equal(a[k], b[k]) for k in a)


def test_from_run_trains_phi_on_the_data_psi_was_trained_on(tmp_path, dataset):
    """A psi run given dataset=... is followed there by single_step.from_run (no new collection);
    a run that names no dataset is refused before any folder is made, naming dataset=."""
    psi_run = tmp_path / "psi"
    first = run_pretraining_from_config(
        config(
            f"dataset={dataset}",
            "single_step.steps=2",
            "multi_step.steps=1",
            "analysis.enabled=false",
            f"out_dir={psi_run}",
        )
    )
    assert Path(first["single_step"]["dataset"]) == Path(dataset).resolve()
    phi_run = tmp_path / "phi"
    second = run_pretraining_from_config(
        config(f"single_step.from_run={psi_run}", "multi_step.steps=2", "analysis.enabled=false", f"out_dir={phi_run}")
    )
    assert Path(second["dataset"]).resolve() == Path(dataset).resolve()
    assert not (phi_run / "dataset").exists() and second["multi_step"]["steps"] == 2
    psi_a = load_encoder(psi_run, "single_step").state_dict()
    psi_b = load_encoder(phi_run, "single_step").state_dict()
    assert all(torch.equal(psi_a[k], psi_b[k]) for k in psi_a)
    bare = tmp_path / "bare"
    bare.mkdir()
    with pytest.raises(FileNotFoundError, match="dataset=<folder>"):
        run_pretraining_from_config(
            config(f"single_step.from_run={bare}", "analysis.enabled=false", f"out_dir={tmp_path / 'never'}")
        )
    assert not (tmp_path / "never").exists()


def test_autocast_sets_psis_precision_and_multi_step_autocast_phis(tmp_path, dataset):
    """autocast=bf16 trains psi under bf16 and leaves phi in fp32 (multi_step.autocast=none, the
    default): a run that also asks bf16 for phi trains the same psi and another phi. A bad name for
    phi's precision is refused before any folder is made, naming the key."""
    common = [
        f"dataset={dataset}",
        "single_step.steps=3",
        "multi_step.steps=3",
        "analysis.enabled=false",
        "autocast=bf16",
    ]
    fp32_phi = run_pretraining_from_config(config(*common, f"out_dir={tmp_path / 'a'}"))
    bf16_phi = run_pretraining_from_config(config(*common, "multi_step.autocast=bf16", f"out_dir={tmp_path / 'b'}"))
    assert fp32_phi["autocast"]["used"] == bf16_phi["autocast"]["used"] == "bf16"
    assert fp32_phi["autocast"]["multi_step"]["used"] == "none"
    assert bf16_phi["autocast"]["multi_step"]["used"] == "bf16"
    for kind, same in (("single_step", True), ("multi_step", False)):
        a = load_encoder(tmp_path / "a", kind).state_dict()
        b = load_encoder(tmp_path / "b", kind).state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a) is same, kind
    with pytest.raises(ValueError, match="multi_step.autocast must be one of"):
        run_pretraining_from_config(config(*common, "multi_step.autocast=bf17", f"out_dir={tmp_path / 'never'}"))
    assert not (tmp_path / "never").exists()


@pytest.mark.slow
def test_side_by_side_trains_psi_and_phi_together_and_resumes_exactly(tmp_path, dataset):
    """side_by_side=true (the released code): one stage, psi and phi for multi_step.steps each,
    psi's forward term included; stopped halfway and resumed, it ends where an unbroken run does."""
    base = [f"dataset={dataset}", "side_by_side=true", "single_step.forward_coef=0.8", "analysis.enabled=false"]
    straight = run_pretraining_from_config(config(*base, "multi_step.steps=10", f"out_dir={tmp_path / 'a'}"))
    run_pretraining_from_config(config(*base, "multi_step.steps=5", f"out_dir={tmp_path / 'b'}"))
    run_pretraining_from_config(config(*base, "multi_step.steps=10", f"out_dir={tmp_path / 'b'}", "resume=true"))
    assert straight["single_step"]["steps"] == straight["multi_step"]["steps"] == 10
    assert straight["single_step"]["side_by_side"] and "loss_psi_forward" in straight["single_step"]
    assert "loss_metric" in straight["multi_step"] and "accuracy" not in straight["multi_step"]
    assert (tmp_path / "a" / "checkpoints" / "side_by_side.pt").exists()
    for kind in ("single_step", "multi_step"):
        a = load_encoder(tmp_path / "a", kind).state_dict()
        b = load_encoder(tmp_path / "b", kind).state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a), kind
    fresh = run_pretraining_from_config(
        config(
            f"dataset={dataset}",
            "single_step.steps=1",
            "multi_step.steps=1",
            "analysis.enabled=false",
            f"out_dir={tmp_path / 'c'}",
        )
    )
    assert fresh["single_step"]["steps"] == 1
    trained = load_encoder(tmp_path / "a", "single_step").state_dict()
    once = load_encoder(tmp_path / "c", "single_step").state_dict()
    assert any(not torch.equal(trained[k], once[k]) for k in trained)  # psi moved on during the stage


def test_side_by_side_applies_data_init_to_psi_and_records_its_steps(tmp_path, dataset):
    base = [f"dataset={dataset}", "side_by_side=true", "analysis.enabled=false", "encoder.data_init=true"]
    out = tmp_path / "s"
    summary = run_pretraining_from_config(config(*base, "multi_step.steps=2", f"out_dir={out}"))
    assert summary["single_step"]["data_init"]["redrawn"] >= 0  # the fresh psi was measured on its data
    with pytest.raises(FileExistsError, match=r"has done multi_step.steps=2: resume with multi_step.steps >= 2"):
        run_pretraining_from_config(config(*base, "multi_step.steps=1", f"out_dir={out}", "resume=true"))


def test_side_by_side_terms_reach_only_their_own_networks(dataset):
    from torchrl_simmetric.data import load_dataset
    from torchrl_simmetric.modules import CoordConvEncoder
    from torchrl_simmetric.pretrain.settings import MultiStepSettings, SingleStepSettings
    from torchrl_simmetric.pretrain.stages import multi_step_stage, side_by_side_stage, single_step_stage

    torch.manual_seed(0)
    rb = load_dataset(dataset, batch_size=16)
    psi, phi = CoordConvEncoder((3, 8, 8), latent_dim=16), CoordConvEncoder((3, 8, 8), latent_dim=16)
    psi_stage = single_step_stage(SingleStepSettings(forward_coef=0.8), psi, 4, rb.sample)
    stage = side_by_side_stage(psi_stage, multi_step_stage(MultiStepSettings(), phi, psi, 4, rb.sample))
    assert stage.loss_module.multi_step.base_encoder.module is psi  # C from the psi being trained
    out = stage.loss_module(rb.sample())
    assert {"loss_inverse", "loss_psi_forward", "loss_metric", "loss_forward"} <= set(out.keys())
    out["loss_metric"].backward(retain_graph=True)
    assert all(p.grad is None for p in psi.parameters()) and any(p.grad is not None for p in phi.parameters())
    phi.zero_grad(set_to_none=True)
    (out["loss_inverse"] + out["loss_psi_forward"]).backward()
    assert all(p.grad is None for p in phi.parameters()) and any(p.grad is not None for p in psi.parameters())


def test_env_settings_that_disagree_with_the_dataset_are_refused_before_any_work(tmp_path, dataset):
    with pytest.raises(ValueError, match="collected with env.grid_size=8, but this run says env.grid_size=10"):
        run_pretraining_from_config(
            config(f"dataset={dataset}", "env.grid_size=10", "analysis.enabled=false", f"out_dir={tmp_path / 'r'}")
        )
    assert not (tmp_path / "r").exists()


def test_zero_intervals_log_and_checkpoint_at_the_end_only(tmp_path, monkeypatch):
    from tensordict import TensorDict

    from torchrl_simmetric.pretrain import loop
    from torchrl_simmetric.pretrain.loop import Stage, train_stage

    saved = []
    monkeypatch.setattr(loop, "save_checkpoint", lambda path, state: saved.append(state["step"]))
    module = _Quadratic()
    sample = lambda: TensorDict(x=torch.ones(3))  # noqa: E731
    stage = Stage("toy", module, {"sgd": torch.optim.SGD(module.parameters(), lr=0.01)}, sample, 12)
    record = train_stage(
        stage,
        device=torch.device("cpu"),
        checkpoint_path=tmp_path / "t.pt",
        log_every=0,
        checkpoint_every=0,
        progress=False,
    )
    assert saved == [12] and record["steps"] == 12 and "loss_a" in record
