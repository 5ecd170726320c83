"""phi's objective follows the env unless one is named: objective=fidelity on Nav2D (the
measured choice, README "Fidelity"), the paper's on the point mass (no tabular partners)."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]


def pretrain_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("pretrain", overrides=list(overrides))


def objective_file(name):
    """The multi_step block a configs/objective/<name>.yaml sets, read from the file itself."""
    return OmegaConf.to_container(OmegaConf.load(ROOT / "configs" / "objective" / f"{name}.yaml").multi_step)


def assert_sets(cfg, block):
    for key, value in block.items():
        assert cfg.multi_step[key] == value, key


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ((), "fidelity"),
        (("env=point_mass",), "paper"),
        (("objective=paper",), "paper"),
        (("objective=fidelity_mse",), "fidelity_mse"),  # an earlier default, by name
        (("env=point_mass", "objective=paper"), "paper"),
        (("preset=cpu",), "fidelity"),
        (("preset=cpu_1x1",), "fidelity"),
        (("preset=point_mass_cpu",), "paper"),  # the preset switches the env inside its own defaults
        (("preset=paper",), "paper"),  # the paper's settings include phi's objective
        (("preset=point_mass_paper",), "paper"),
    ],
)
def test_the_objective_follows_the_env_unless_named(overrides, expected):
    assert_sets(pretrain_cfg(*overrides), objective_file(expected))


@pytest.mark.parametrize("recipe", ["collect", "dqn_her", "reproduce"])
def test_the_papers_presets_compose_for_the_recipes_without_phi(recipe):
    # their defaults hold an empty objective group, so the preset's override has one to name
    for preset in ("paper", "point_mass_paper"):
        with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
            cfg = compose(recipe, overrides=[f"preset={preset}"])
        assert cfg.checkpoint_every == 10_000  # a key only the preset sets: it was applied


def test_a_preset_budget_still_wins_over_the_objective_budget():
    assert pretrain_cfg("preset=paper").multi_step.steps == 500_000
    assert pretrain_cfg("preset=paper", "env=point_mass").multi_step.steps == 500_000
    named = pretrain_cfg("preset=paper", "objective=fidelity")  # a named objective still wins, not its budget
    assert_sets(named, {k: v for k, v in objective_file("fidelity").items() if k != "steps"})
    assert named.multi_step.steps == 500_000


def test_psi_has_the_forward_term_by_default_and_the_papers_loss_in_its_presets():
    """psi trains its whole budget with the released code's latent forward term by default; the
    paper's presets drop the term (the paper's psi loss is the inverse model's alone)."""
    default = pretrain_cfg().single_step
    assert (default.stop_accuracy, default.forward_coef) == (None, 0.8)
    for preset in ("paper", "point_mass_paper"):
        paper = pretrain_cfg(f"preset={preset}").single_step
        assert (paper.stop_accuracy, paper.forward_coef, paper.steps) == (None, 0.0, 500_000)
    assert pretrain_cfg("preset=point_mass_cpu").single_step.steps == 1_800  # its earlier runs' budget


def test_psi_learns_at_the_measured_rate_by_default_and_at_the_papers_in_its_presets():
    assert pretrain_cfg().single_step.lr == pretrain_cfg("env=point_mass").single_step.lr == 5e-4
    assert pretrain_cfg("preset=paper").single_step.lr == 2e-4
    assert pretrain_cfg("preset=point_mass_paper").single_step.lr == 2e-4


def test_psi_s_inverse_model_and_fresh_encoder_options_reach_what_they_build():
    from torchrl_simmetric.config import pretrain_settings_from_config
    from torchrl_simmetric.modules.io import build_encoder
    from torchrl_simmetric.pretrain import single_step_stage

    cfg = pretrain_cfg("encoder.agent_gain=10")
    settings = pretrain_settings_from_config(cfg)
    plain = build_encoder((3, 8, 8), pretrain_cfg().encoder)
    psi = build_encoder((3, 8, 8), settings.encoder)
    stage = single_step_stage(settings.single_step, psi, 4, sample=None)
    assert stage.loss_module.inverse_model.inputs == "difference"
    assert pretrain_cfg().single_step.head_inputs == "difference"
    assert pretrain_cfg("env=point_mass").single_step.head_inputs == "difference"
    assert pretrain_cfg("preset=paper").single_step.head_inputs == "pair"
    assert pretrain_cfg("preset=point_mass_paper").single_step.head_inputs == "pair"
    # the gain is part of the group's fresh weights: phi's multi_step.init=torch does not get it
    w, w_plain = psi.net[0].weight.abs().mean((0, 2, 3)), plain.net[0].weight.abs().mean((0, 2, 3))
    assert w[1] > 5 * w_plain[1] and w[0] < 2 * w_plain[0]
    phi = build_encoder((3, 8, 8), settings.encoder, init="torch")
    assert phi.net[0].weight[:, 1].abs().max() <= 1.0 / (5**0.5) + 1e-6  # PyTorch's bound 1/sqrt(fan_in)


def _flat(block, prefix=""):
    for key, value in block.items():
        if isinstance(value, dict):
            yield from _flat(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


RELEASED = dict(_flat(OmegaConf.to_container(OmegaConf.load(ROOT / "configs" / "preset" / "released.yaml"))))


@pytest.mark.parametrize("recipe", ["pretrain", "collect", "dqn_her", "reproduce"])
@pytest.mark.parametrize("presets", ["released", "[cpu,released]"])
def test_the_released_preset_composes_with_every_recipe_and_keeps_the_size_presets_sizes(recipe, presets):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(recipe, overrides=[f"preset={presets}"])
    assert len(RELEASED) >= 12
    for key, value in RELEASED.items():
        if key != "defaults":
            assert OmegaConf.select(cfg, key) == value, key
    assert cfg.env.grid_size == (10 if "cpu" in presets else 20)
    if recipe == "pretrain":
        assert_sets(cfg, {k: v for k, v in objective_file("paper").items() if k != "steps"})


def test_the_released_preset_reaches_the_dqn_loop():
    from torchrl_simmetric.config import dqn_settings_from_config

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("dqn_her", overrides=["preset=[cpu,released]"])
    settings, run = dqn_settings_from_config(cfg)
    assert (settings.her_mode, settings.eps_schedule, settings.warmup_steps) == ("stored", "exponential", 0)
    assert (settings.num_envs, settings.steps_per_batch, run.latent_scale) == (1, 1, "none")
    assert settings.env_kwargs["obstacle_diameter"] == 2
