"""The yardstick of phi's fidelity: phi's obstacle attention over the exact metric's, both in
one-move units (torchrl_simmetric.analysis.exact_metric, report.yardstick_report)."""

import json
import math

import pytest
import torch
from torch import nn

from torchrl_simmetric.analysis import (
    corridor_distances,
    corridor_states,
    exact_cross_metric,
    exact_obstacle_attention,
    exact_recursive_metric,
    fidelity_yardstick,
    summarise_yardstick,
    yardstick_of,
)
from torchrl_simmetric.modules import CoordConvEncoder


def small_encoder(size, seed=0):
    torch.manual_seed(seed)
    return CoordConvEncoder((3, size, size), latent_dim=16, hidden_channels=[8] * 5).eval()


class Scaled(nn.Module):
    def __init__(self, encoder, scale):
        super().__init__()
        self.encoder, self.scale = encoder, scale

    def forward(self, observation):
        return self.encoder(observation) * self.scale


def test_cross_block_is_the_cross_block_of_the_union_mdp():
    # Two random tabular MDPs with shared actions; their union's metric restricted to pairs of
    # one state of each is the cross fixed point on its own.
    g = torch.Generator().manual_seed(0)
    nx, ny, actions = 7, 5, 3
    tx, ty = torch.randint(0, nx, (nx, actions), generator=g), torch.randint(0, ny, (ny, actions), generator=g)
    features = torch.rand(nx + ny, 4, generator=g, dtype=torch.float64)
    for reduction in ("mean", "max"):
        union = exact_recursive_metric(
            torch.cat((tx, ty + nx)),
            torch.cdist(features, features, p=1),
            gamma=0.75,
            action_reduction=reduction,
            tol=1e-13,
        )
        cross = exact_cross_metric(
            tx, ty, torch.cdist(features[:nx], features[nx:], p=1), gamma=0.75, action_reduction=reduction, tol=1e-13
        )
        assert torch.allclose(cross, union[:nx, nx:], rtol=1e-9, atol=1e-12)


def test_cross_solver_matches_the_full_2n_solve_on_nav2d():
    size = 6
    psi = small_encoder(size)
    obstacles = torch.zeros(size, size, dtype=torch.bool)
    obstacles[[0, 1, 3, 4, 4], [3, 3, 1, 4, 5]] = True
    agent = torch.tensor([2, 2])
    cells = torch.tensor([[2, 3], [1, 1], [5, 0], [0, 5]])  # next to the agent .. far, and cut off behind
    full = exact_obstacle_attention(psi, obstacles, agent, cells, solver="full", tol=1e-12)
    cross = exact_obstacle_attention(psi, obstacles, agent, cells, tol=1e-12)
    assert (full > 0).all()
    assert torch.allclose(cross, full, rtol=1e-6, atol=0)


def test_yardstick_of_psi_against_itself_is_one_when_gamma_vanishes():
    # gamma -> 0: the fixed point of eq. 2 is C itself, so phi := psi (at any scale: the
    # one-move unit carries none) attends exactly as the exact metric does.
    size = 6
    psi = small_encoder(size)
    g = torch.Generator().manual_seed(3)
    obstacles = torch.rand(2, size, size, generator=g) < 0.15
    agent = torch.tensor([[2, 2], [0, 5]])
    obstacles[0, 2, 2] = obstacles[1, 0, 5] = False
    for phi in (psi, Scaled(psi, 7.0)):
        raw = fidelity_yardstick(psi, phi, obstacles, agent, max_distance=6, cells_per_distance=2, gamma=1e-6)
        summary = summarise_yardstick(raw["exact_rel"], raw["phi_rel"], raw["psi_rel"])
        assert all(r is not None and abs(math.log2(r)) < 0.01 for r in summary["ratio"])
        assert summary["worst_abs_log2"] < 0.01
        assert torch.allclose(raw["exact_rel"], raw["psi_rel"], rtol=1e-4, equal_nan=True)
        assert int(raw["num_cells"].sum()) > 0 and int(raw["excluded"].sum()) == 0


def test_yardstick_excludes_cells_the_exact_metric_ignores():
    class AgentOnly(nn.Module):  # C sees the agent alone: an obstacle it can never reach changes nothing
        def __init__(self):
            super().__init__()
            self.scale = nn.Parameter(torch.ones(()))

        def forward(self, observation):
            return observation[:, 1].flatten(1) * self.scale

    obstacles = torch.zeros(1, 5, 5, dtype=torch.bool)
    obstacles[0, :, 2] = True  # a wall: columns 3-4 are cut off from the agent at (0, 0)
    raw = fidelity_yardstick(
        AgentOnly(), AgentOnly(), obstacles, torch.tensor([[0, 0]]), max_distance=8, cells_per_distance=10
    )
    # Free cells by distance from (0, 0): columns 0-1 (reachable) and 3-4 (cut off, exact attention 0).
    assert (raw["num_cells"] + raw["excluded"]).tolist() == [2, 2, 3, 4, 3, 2, 2, 1]
    assert raw["num_cells"].tolist() == [2, 2, 2, 2, 1, 0, 0, 0]
    assert math.isnan(float(raw["exact_rel"][0, 5])) and (raw["exact_rel"][0, :5] > 0).all()
    assert (raw["phi_rel"][0, :5] == 0).all()  # this "phi" ignores obstacles


def test_summary_geometric_means_and_worst_log2_by_hand():
    nan = math.nan
    exact = torch.tensor([[1.0, 2.0, 0.5, nan], [4.0, 0.5, 0.5, 1.0]])
    phi = torch.tensor([[2.0, 2.0, 0.25, nan], [1.0, 2.0, 0.5, 0.1]])
    psi = torch.tensor([[1.0, 1.0, 1.0, nan], [4.0, 1.0, 0.25, 0.1]])
    out = summarise_yardstick(exact, phi, psi, headline=(1, 3), far=(3, 4))
    # Ratios per state: d1 (2, 1/4), d2 (1, 4), d3 (1/2, 1), d4 (-, 1/10).
    assert out["ratio"] == pytest.approx([math.sqrt(0.5), 2.0, math.sqrt(0.5), 0.1])
    assert out["exact_rel"] == pytest.approx([2.0, 1.0, 0.5, 1.0])
    assert out["phi_rel"] == pytest.approx([math.sqrt(2.0), 2.0, math.sqrt(0.125), 0.1])
    assert out["psi_rel"] == pytest.approx([2.0, 1.0, 0.5, 0.1])
    assert out["states_per_distance"] == [2, 2, 2, 1]
    # Worst over d = 1..3: |log2 2| = 1 at d = 2 (d = 4's 0.1 lies outside the headline).
    assert out["worst_abs_log2"] == pytest.approx(1.0) and out["worst_distance"] == 2
    # far / near: geometric mean of d = 3, 4 over d = 1.
    assert out["phi_far_near"] == pytest.approx(math.sqrt(math.sqrt(0.125) * 0.1) / math.sqrt(2.0))
    assert out["exact_far_near"] == pytest.approx(math.sqrt(0.5 * 1.0) / 2.0)
    empty = summarise_yardstick(torch.full((1, 2), nan), torch.full((1, 2), nan))
    assert empty["ratio"] == [None, None] and empty["worst_abs_log2"] is None and empty["phi_far_near"] is None


def test_cli_writes_the_yardstick(tmp_path, capsys):
    from torchrl_simmetric.analysis.report import main
    from torchrl_simmetric.pretrain import save_encoder

    size = 7  # below 8: no corridor, so no t-SNE (slow); yardstick_report's corridor is tested below
    env = {"name": "nav2d", "kwargs": {"grid_size": size, "num_obstacles": 4, "min_goal_dist": 4, "max_steps": 30}}
    for seed, kind in enumerate(("single_step", "multi_step")):
        save_encoder(small_encoder(size, seed), tmp_path / f"{kind}_encoder.pt", kind=kind, env=env)
    main([str(tmp_path), "--num-states", "2", "--exact-states", "2", "--cells-per-distance", "1"])
    record = json.loads((tmp_path / "analysis.json").read_text())["yardstick"]
    assert record["num_states"] == 2 and record["distances"] == list(range(1, 9))
    assert len(record["ratio"]) == 8 and record["ratio"][0] > 0 and record["worst_abs_log2"] >= 0
    assert sum(record["num_cells"]) + sum(record["excluded"]) <= 2 * 8
    assert len(record["per_state"]["phi_rel"]) == 2 and record["gamma"] == 0.75
    assert record["table"].count("\n") == 9 and record["seconds"] >= 0  # rounded to 0.1 s: 0.0 on a fast CPU
    assert "worst |log2(phi/exact)|" in capsys.readouterr().out


def test_yardstick_report_carries_both_corridor_ratios():
    from torchrl_simmetric.analysis.report import yardstick_report

    size = 8
    encoders = {"single_step": small_encoder(size, 0), "multi_step": small_encoder(size, 1)}
    env = {"grid_size": size, "num_obstacles": 4, "min_goal_dist": 4, "max_steps": 30}
    record = yardstick_report(
        encoders, env, num_states=1, max_distance=3, cells_per_distance=1, corridor_phi={"ratio": 0.25}
    )
    assert record["corridor"]["phi"] == 0.25 and record["corridor"]["exact"] > 0
    assert record["corridor"]["exact_detail"]["num_states"] == 1 and len(record["ratio"]) == 3


class Swappable(nn.Module):
    """An encoder whose weights a test replaces between probe steps, as training would."""

    def __init__(self, encoder):
        super().__init__()
        self.encoder = encoder

    def forward(self, observation):
        return self.encoder(observation)


@pytest.mark.slow
def test_yardstick_probe_measures_on_schedule_against_one_reference_and_resumes(tmp_path):
    from torchrl_simmetric.analysis.probe import HISTORY_FILE, YardstickProbe, yardstick_states

    size = 8
    psi = small_encoder(size, 0)
    phi = Swappable(small_encoder(size, 1))
    env = {"grid_size": size, "num_obstacles": 4, "min_goal_dist": 4, "max_steps": 30}
    opts = {
        "exact_states": 2,
        "exact_cells_per_distance": 2,
        "max_distance": 6,
        "tsne_states": 64,
        "seed": 5,
        "gamma": 0.75,
        "action_reduction": "mean",
    }
    path = tmp_path / HISTORY_FILE
    probe = YardstickProbe(psi, phi, env, path, every=3, total_steps=7, options=opts)
    assert list(json.loads(path.read_text())["steps"]) == ["0"]  # the untrained phi, at once
    obstacles, agent, goal = yardstick_states(env, 2, 5)
    corridor = corridor_states(64, grid_size=size, num_obstacles=4, seed=5)  # as the final analysis draws them

    def expected():  # the whole yardstick, solved afresh for phi as it is now, and Fig. 4's ratio
        raw = fidelity_yardstick(psi, phi, obstacles, agent, goal, max_distance=6, cells_per_distance=2, seed=5)
        summary = summarise_yardstick(raw["exact_rel"], raw["phi_rel"])
        return {**summary, "corridor_ratio": corridor_distances(phi, *corridor, autocast=False)["ratio"]}

    wanted = {"0": expected()}
    for step in range(1, 8):
        if step in (3, 7):  # "training" changes phi
            phi.encoder = small_encoder(size, 10 + step)
        probe(step)
        if step in (3, 6, 7):
            wanted[str(step)] = expected()
    history = json.loads(path.read_text())
    assert list(history["steps"]) == ["0", "3", "6", "7"]  # every 3 steps and the last
    for step, summary in wanted.items():
        entry = history["steps"][step]
        assert entry["ratio"] == pytest.approx(summary["ratio"], rel=1e-9)
        assert entry["worst_abs_log2"] == pytest.approx(summary["worst_abs_log2"], rel=1e-9)
        assert entry["phi_far_near"] == pytest.approx(summary["phi_far_near"], rel=1e-9)
        assert entry["corridor_ratio"] == pytest.approx(summary["corridor_ratio"], rel=1e-9)
    assert history["steps"]["3"]["ratio"] != history["steps"]["0"]["ratio"]

    # resume=true: the history is kept, nothing is measured until the next scheduled step.
    again = YardstickProbe(psi, phi, env, path, every=3, total_steps=9, options=opts)
    assert list(json.loads(path.read_text())["steps"]) == ["0", "3", "6", "7"]
    again(8)
    again(9)
    assert list(json.loads(path.read_text())["steps"]) == ["0", "3", "6", "7", "9"]
    with pytest.raises(ValueError, match="yardstick_every"):
        YardstickProbe(psi, phi, env, tmp_path / "other.json", every=0, total_steps=9, options=opts)


def test_cached_reference_is_read_back_only_for_the_same_psi_states_and_settings(tmp_path, monkeypatch):
    from torchrl_simmetric.analysis import probe
    from torchrl_simmetric.analysis.probe import REFERENCE_FILE, cached_reference, yardstick_states

    solves = []
    real = probe.yardstick_reference
    monkeypatch.setattr(probe, "yardstick_reference", lambda *a, **k: solves.append(k) or real(*a, **k))
    size = 7
    psi, phi = small_encoder(size, 0), small_encoder(size, 1)
    env = {"grid_size": size, "num_obstacles": 4, "min_goal_dist": 4, "max_steps": 30}
    obstacles, agent, goal = yardstick_states(env, 2, 3)
    solve = {"max_distance": 5, "cells_per_distance": 2, "seed": 3, "gamma": 0.75, "action_reduction": "mean"}
    path = tmp_path / REFERENCE_FILE

    def fresh(encoder, **overrides):  # the whole yardstick, no file
        raw = fidelity_yardstick(encoder, phi, obstacles, agent, goal, **{**solve, **overrides})
        return summarise_yardstick(raw["exact_rel"], raw["phi_rel"], raw["psi_rel"])

    def cached(encoder, **overrides):
        raw = yardstick_of(cached_reference(path, encoder, obstacles, agent, goal, **{**solve, **overrides}), phi)
        return summarise_yardstick(raw["exact_rel"], raw["phi_rel"], raw["psi_rel"])

    assert cached(psi) == fresh(psi) and path.exists() and len(solves) == 1
    assert cached(psi) == fresh(psi) and len(solves) == 1  # read back, not solved again
    other = small_encoder(size, 2)  # another psi: solved afresh (and the file now holds it)
    assert cached(other) == fresh(other) and len(solves) == 2
    assert cached(other, cells_per_distance=1) == fresh(other, cells_per_distance=1) and len(solves) == 3
    moved = (obstacles, agent.flip(0), goal)  # other states
    raw = yardstick_of(cached_reference(path, other, *moved, **solve), phi)
    assert len(solves) == 4 and raw["exact_rel"].shape == (2, 5)
